"""The typed results of ``nerfhub bench e2e`` read back what they write: a run's report,
and the stored report of a full run (``benchmarks/results/e2e/``) byte for byte, so that
a later run's JSON and Markdown are comparable with it."""

from __future__ import annotations

import json
from pathlib import Path

from nerfhub.offline.evaluate.e2e.loads import LoadRecord, Scores
from nerfhub.offline.evaluate.e2e.report import report_md
from nerfhub.offline.evaluate.e2e.results import E2EReport
from tests.offline.evaluate.e2e.helpers import record, report_of, scene_run

STORED = Path(__file__).resolve().parents[4] / "benchmarks" / "results" / "e2e"


def test_a_report_round_trips_through_json() -> None:
    report = report_of(scene_run())
    doc = json.loads(json.dumps(report.to_json()))
    again = E2EReport.from_json(doc)
    assert again == report
    assert again.to_json() == doc
    scene = doc["scenes"][0]
    assert list(scene["loads"][0]) == [
        "query",
        "variant",
        "width",
        "rule",
        "bytes",
        "wire_bytes",
        "latency_ms",
        "parts",
        "blobs",
        "network_ms",
        "fps_events",
        "fps",
        "console_errors",
        "psnr_ref_db",
        "ssim_ref",
        "network",
        "rep",
        "kind",
    ]
    assert scene["networks"]["10"] == [10.0, 80.0]
    assert doc["headline"]["s"]["10"]["network"] == {"mbps": 10.0, "rtt_ms": 80.0}
    assert scene["points"][0]["nerfhub"]["fps"] == {
        "median": 13.0,
        "min": 12.0,
        "max": 14.0,
        "n": 2,
    }


def test_ground_truth_scores_are_keys_only_where_there_is_ground_truth() -> None:
    plain = record("10", "pinned", "baseline", 16, None)
    scored = LoadRecord(plain.load, Scores(30.0, 0.95, 25.0, 0.9), "10", 1, "pinned")
    assert "psnr_gt_db" not in plain.to_json()
    doc = scored.to_json()
    assert (doc["psnr_gt_db"], doc["ssim_gt"], doc["rep"]) == (25.0, 0.9, 1)
    assert LoadRecord.from_json(doc) == scored


def test_the_stored_full_run_reads_back_byte_for_byte() -> None:
    text = (STORED / "e2e.json").read_text()
    report = E2EReport.from_json(json.loads(text))
    assert json.dumps(report.to_json(), indent=1) == text
    assert report_md(report) == (STORED / "e2e.md").read_text()
