"""Smoothness LUT: report validation, median tables, the outlier rule, locking, the seed."""

from __future__ import annotations

import json
import multiprocessing
import threading
from pathlib import Path
from typing import Any

import pytest

from nerfhub.cache.lut import (
    LUTCorrupt,
    LUTError,
    LUTReport,
    LUTStore,
    seed_fps,
    seed_table,
    validate_report,
)
from nerfhub.errors import InputError


def body(**overrides: Any) -> dict[str, Any]:
    out: dict[str, Any] = {
        "device_class": "pixel-7",
        "scene_type": "synthetic",
        "fps": {"16": 90.0, "32": 60.0, "64": 30.0},
        "duration_s": 12.5,
        "canvas": [800, 800],
        "user_agent": "Chrome 126 Android",
    }
    out.update(overrides)
    return {k: v for k, v in out.items() if v is not None}


def report(fps16: float = 90.0, *, device: str = "pixel-7", scene: str = "synthetic") -> LUTReport:
    return validate_report(
        body(fps={"16": fps16, "32": fps16 / 2}, device_class=device, scene_type=scene)
    )


def add_reports(root: str, count: int, start: Any) -> None:
    """Add ``count`` reports (run in several processes at once)."""
    store = LUTStore(root)
    start.wait()
    for _ in range(count):
        store.add(report())


@pytest.fixture
def store(tmp_path: Path) -> LUTStore:
    return LUTStore(tmp_path, clock=lambda: 1_700_000_000.0)


def test_a_valid_report_is_read_with_integer_widths() -> None:
    r = validate_report(body())
    assert r.fps == {16: 90.0, 32: 60.0, 64: 30.0}
    assert (r.device_class, r.scene_type, r.canvas) == ("pixel-7", "synthetic", (800, 800))


@pytest.mark.parametrize(
    ("overrides", "path"),
    [
        ({"fps": {"16": -1}}, "fps.16"),
        ({"fps": {"16": 1000.5}}, "fps.16"),
        ({"fps": {"16": float("nan")}}, "fps.16"),
        ({"fps": {"16": True}}, "fps.16"),
        ({"fps": {"0": 30}}, "fps.0"),
        ({"fps": {"1025": 30}}, "fps.1025"),
        ({"fps": {"016": 30}}, "fps.016"),
        ({"fps": {"sixteen": 30}}, "fps.sixteen"),
        ({"fps": {str(w): 30 for w in range(1, 18)}}, "fps"),
        ({"fps": {}}, "fps"),
        ({"fps": [30, 20]}, "fps"),
        ({"user_agent": "x" * 201}, "user_agent"),
        ({"user_agent": "bad\nlabel"}, "user_agent"),
        ({"scene_type": "indoor"}, "scene_type"),
        ({"scene_type": None}, "scene_type"),
        ({"canvas": [0, 800]}, "canvas[0]"),
        ({"canvas": [800]}, "canvas"),
        ({"duration_s": 0}, "duration_s"),
        ({"device_class": "Pixel 7"}, "device_class"),
        ({"device_class": "../etc"}, "device_class"),
        ({"extra": 1}, "extra"),
    ],
)
def test_bad_reports_name_the_json_path(overrides: dict[str, Any], path: str) -> None:
    with pytest.raises(LUTError) as info:
        validate_report(body(**overrides))
    assert info.value.path == path
    assert str(info.value).startswith(f"{path}: ")


def test_a_report_that_is_not_an_object_is_refused() -> None:
    with pytest.raises(LUTError, match="expected a JSON object"):
        validate_report([1, 2])


def test_lut_errors_are_400s() -> None:
    with pytest.raises(InputError) as info:
        validate_report(body(fps={"16": 0}))
    assert info.value.http_status == 400


def test_the_urls_device_class_may_stand_for_the_bodys() -> None:
    assert validate_report(body(device_class=None), device_class="ipad").device_class == "ipad"


def test_a_body_for_another_device_class_is_refused() -> None:
    with pytest.raises(LUTError, match="differs from the URL's 'ipad'"):
        validate_report(body(), device_class="ipad")


def test_the_table_is_the_per_width_median(store: LUTStore) -> None:
    for fps in (80.0, 100.0, 90.0):
        store.add(report(fps))
    assert store.table("pixel-7") == {"synthetic": {16: 90.0, 32: 45.0}}


def test_scene_types_have_separate_tables(store: LUTStore) -> None:
    store.add(report(90.0))
    store.add(report(40.0, scene="forward"))
    assert store.table("pixel-7") == {
        "synthetic": {16: 90.0, 32: 45.0},
        "forward": {16: 40.0, 32: 20.0},
    }


def test_an_unknown_device_class_has_no_table(store: LUTStore) -> None:
    assert store.table("never-seen") == {}


def test_only_the_last_reports_are_kept(tmp_path: Path) -> None:
    store = LUTStore(tmp_path, keep=2)
    for fps in (10.0, 12.0, 14.0):
        store.add(report(fps))
    assert store.summary("pixel-7")["synthetic"].reports == 2
    assert store.table("pixel-7")["synthetic"][16] == 13.0


def test_outliers_are_rejected_once_three_samples_exist(store: LUTStore) -> None:
    for fps in (90.0, 95.0, 85.0):
        assert store.add(report(fps)).accepted
    update = store.add(report(20.0))
    assert not update.accepted
    assert "width 16 at 20 fps" in update.reason
    assert (update.table.reports, update.table.rejected) == (3, 1)
    assert store.table("pixel-7")["synthetic"][16] == 90.0


def test_the_first_reports_are_never_outliers(store: LUTStore) -> None:
    assert store.add(report(90.0)).accepted
    assert store.add(report(5.0)).accepted


def test_within_three_times_the_median_is_accepted(store: LUTStore) -> None:
    for fps in (90.0, 90.0, 90.0):
        store.add(report(fps))
    assert store.add(report(31.0)).accepted


def test_the_summary_counts_samples_and_times_the_update(store: LUTStore) -> None:
    store.add(report(90.0))
    store.add(validate_report(body(fps={"16": 70.0})))
    s = store.summary("pixel-7")["synthetic"]
    assert (dict(s.samples), s.reports, s.rejected) == ({16: 2, 32: 1}, 2, 0)
    assert s.updated == "2023-11-14T22:13:20.000+00:00"


def test_the_file_is_per_device_class_and_survives_a_restart(tmp_path: Path) -> None:
    LUTStore(tmp_path).add(report(90.0))
    doc = json.loads((tmp_path / "lut" / "pixel-7.json").read_text())
    assert doc["device_class"] == "pixel-7"
    assert LUTStore(tmp_path).table("pixel-7") == {"synthetic": {16: 90.0, 32: 45.0}}
    assert LUTStore(tmp_path).device_classes() == ["pixel-7"]


def test_a_cached_table_follows_another_writer(tmp_path: Path) -> None:
    reader, writer = LUTStore(tmp_path), LUTStore(tmp_path)
    writer.add(report(90.0))
    assert reader.table("pixel-7")["synthetic"][16] == 90.0
    writer.add(report(100.0))
    assert reader.table("pixel-7")["synthetic"][16] == 95.0


def test_a_path_trick_never_reaches_the_filesystem(store: LUTStore) -> None:
    with pytest.raises(LUTError, match="not a device class"):
        store.table("../catalogs/lego")


def test_a_damaged_file_is_reported(tmp_path: Path) -> None:
    (tmp_path / "lut").mkdir()
    (tmp_path / "lut" / "pixel-7.json").write_text('{"schema": 1, "device_class": "pixel-7"}')
    with pytest.raises(LUTCorrupt, match=r"lut/pixel-7\.json is damaged") as info:
        LUTStore(tmp_path).table("pixel-7")
    assert info.value.http_status == 500


def test_threads_adding_at_once_lose_no_report(store: LUTStore) -> None:
    def writer() -> None:
        for _ in range(5):
            LUTStore(store.root).add(report())

    threads = [threading.Thread(target=writer) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert store.summary("pixel-7")["synthetic"].reports == 20


def test_processes_adding_at_once_lose_no_report(store: LUTStore) -> None:
    ctx = multiprocessing.get_context("spawn")
    start = ctx.Barrier(2)
    procs = [ctx.Process(target=add_reports, args=(str(store.root), 10, start)) for _ in range(2)]
    for p in procs:
        p.start()
    for p in procs:
        p.join()
        assert p.exitcode == 0
    assert store.summary("pixel-7")["synthetic"].reports == 20


def test_the_seed_fits_the_slowest_measured_device() -> None:
    # docs/facts.md § Headless Chromium and SwiftShader: the four rates of the slow device.
    assert seed_table([16, 32, 48, 64]) == pytest.approx(
        {16: 28.0, 32: 10.6, 48: 6.0, 64: 4.0}, abs=0.1
    )


def test_the_seed_falls_with_width() -> None:
    assert seed_fps(8) > seed_fps(16) > seed_fps(17) > seed_fps(1024) > 0
