"""``nerfhub bench e2e`` as a command: ``--quick`` end to end (its own server and Chromium
on the small trained store, then the structure of e2e.json, positive latencies and bytes,
the headline, the plots and the report), and a store without the scene stopping it before
any load."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest


@pytest.mark.browser
@pytest.mark.slow
@pytest.mark.timeout(600)
def test_quick_mode_runs_end_to_end(viewer_store: Path, tmp_path: Path) -> None:
    out = tmp_path / "e2e"
    cmd = [sys.executable, "-m", "nerfhub", "bench", "e2e", "--quick"]
    cmd += ["--store", str(viewer_store), "--scene", "small", "--out", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=540, check=False)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    doc = json.loads((out / "e2e.json").read_text())
    assert doc["quick"] is True
    assert doc["reps"] == 1
    devices = {d["id"]: d for d in doc["devices"]}
    assert devices["this-browser"]["simulated"] is False
    assert any(d["simulated"] and d["source"] for d in devices.values())

    (scene,) = doc["scenes"]
    assert scene["name"] == "small"
    assert list(scene["networks"]) == ["550"]
    kinds = {ld["kind"] for ld in scene["loads"]}
    assert kinds == {"negotiated", "pinned"}
    for ld in scene["loads"]:
        assert ld["latency_ms"] > 0
        assert ld["bytes"] > 0
        # Chromium asks for gzip; the MLP's JSON comes back coded, the binary blobs not
        assert 0 < ld["wire_bytes"] < ld["bytes"], ld
        assert ld["network_ms"] is not None
        assert ld["network_ms"] > 0
        assert set(ld["parts"]) == {"manifest_ms", "download_ms", "decode_ms", "render_ms"}
        assert sum(ld["parts"].values()) == pytest.approx(ld["latency_ms"], abs=1.0)
        measured = ld["network"] == scene["sweep_network"] and (
            ld["kind"] == "pinned"
            or any(
                k.startswith("this-browser/") and n["variant"] == ld["variant"]
                for k, n in scene["negotiation"].items()
                if k != "this-browser/tol-2"  # the tolerance sweep reports no fps
            )
        )
        # the 5 s fps window runs where this browser's class needs it, on the sweep network;
        # a simulated class's fps is its LUT's
        assert (ld["fps"] is not None and ld["fps"] > 0) if measured else ld["fps"] is None
        assert ld["psnr_ref_db"] > 10
        assert 0 < ld["ssim_ref"] <= 1
        assert not ld["console_errors"], ld["console_errors"]
    contexts = {p["context"] for p in scene["points"]}
    assert contexts == {"default", "tol-2"}
    for p in scene["points"]:
        assert p["fps_network"] == (None if p["simulated"] else "550"), p
        for tag in ("nerfhub", "baseline"):
            assert p[tag]["latency_ms"]["median"] > 0, p
            assert p[tag]["bytes"]["median"] > 0, p
    # a simulated device takes its render time from its LUT
    sim = next(p for p in scene["points"] if p["simulated"])
    lut = sim["nerfhub"]["render_ms"]["median"]
    assert lut == pytest.approx(1000.0 / sim["nerfhub"]["fps"]["median"])

    head = doc["headline"]["small"]["550"]
    assert set(head) >= {
        "latency_reduction",
        "psnr_drop_db",
        "ssim_drop",
        "fps",
        "baseline_fps",
        "device",
        "size_reduction",
    }
    assert scene["headline_network"] == scene["sweep_network"] == "550"
    checks = {t["check"].split(" (")[0].split(",")[0] for t in scene["targets"]}
    assert any(c.startswith("latency reduction at 550") for c in checks), checks
    assert any(c.startswith("PSNR drop") for c in checks), checks
    assert any(c.startswith("Fig. 18") for c in checks), checks
    for t in scene["targets"]:
        assert t["ok"] in (True, False, None)
        assert t["measured"]
    parts = scene["analysis"]["parts"]
    assert parts["baseline"]["download_ms"] > 0
    assert 0 < scene["analysis"]["baseline_download_share"] < 1
    assert head["latency_reduction"] is not None
    assert head["fps"] > 0
    assert head["baseline_fps"] > 0
    figs = {p.split("-fig")[1].split("-")[0] for p in scene["plots"]}
    assert figs >= {"14", "15", "16", "17", "18", "19"}, scene["plots"]
    for plot in scene["plots"]:
        assert (out / plot).stat().st_size > 1000
    md = (out / "e2e.md").read_text()
    assert "Headline" in md
    assert "## Targets" in md
    assert "simulated" in md
    assert "nerfhub bench e2e --quick" in md


def test_a_store_without_the_scene_stops_before_any_load(tmp_path: Path) -> None:
    (tmp_path / "store" / "catalogs").mkdir(parents=True)
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "nerfhub",
            "bench",
            "e2e",
            "--out",
            str(tmp_path / "out"),
            "--store",
            str(tmp_path / "store"),
            "--scene",
            "lego",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "no published scene 'lego'" in proc.stderr
    assert "nerfhub build" in proc.stderr
    assert not (tmp_path / "out").exists()  # nothing written
