"""Device classes: the packaged LUT files are package data (found through
``importlib.resources``, whatever the working directory), and a LUT's fps between its
widths is log-log interpolated."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from nerfhub.errors import InputError
from nerfhub.offline.evaluate.e2e.devices import (
    MEASURED_DEVICE,
    device_classes,
    load_device,
    packaged_device_files,
)


def test_the_packaged_luts_are_found_as_package_data(tmp_path: Path) -> None:
    here = Path.cwd()
    os.chdir(tmp_path)  # no repository-relative path
    try:
        files = packaged_device_files()
        devices = device_classes()
    finally:
        os.chdir(here)
    assert [f.name for f in files] == ["laptop-gpu.json", "phone.json"]
    assert [d.id for d in devices] == [MEASURED_DEVICE, "sim-laptop-gpu", "sim-phone"]
    measured, *simulated = devices
    assert not measured.simulated
    for d in simulated:
        assert d.simulated
        assert d.source
        assert set(d.tables) == {"synthetic", "forward"}
        assert d.fps("synthetic", 16) > d.fps("synthetic", 64)


def test_a_luts_fps_is_interpolated_between_widths(tmp_path: Path) -> None:
    path = tmp_path / "d.json"
    path.write_text(
        json.dumps({"id": "d", "source": "test", "fps": {"synthetic": {"16": 40, "64": 10}}})
    )
    dev = load_device(path)
    assert dev.label == "d"
    assert dev.fps("synthetic", 16) == 40.0
    assert dev.fps("synthetic", 32) == pytest.approx(20.0)  # (16/W)^1 between the two
    assert dev.fps("synthetic", 128) == pytest.approx(5.0)  # extrapolated along the last step
    with pytest.raises(InputError, match="no LUT for scene type 'forward'"):
        dev.fps("forward", 16)
    assert device_classes([path])[1] == dev


def test_a_bad_lut_file_is_an_input_error(tmp_path: Path) -> None:
    for name, text in (
        ("bad.json", "{"),
        ("nofps.json", json.dumps({"id": "x", "source": "s"})),
        ("one.json", json.dumps({"id": "x", "source": "s", "fps": {"synthetic": {"16": 1}}})),
    ):
        (tmp_path / name).write_text(text)
        with pytest.raises(InputError, match=name):
            load_device(tmp_path / name)
