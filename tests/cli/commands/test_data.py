"""``nerfhub data info`` and ``nerfhub data builtin`` (cli/commands/data.py)."""

from __future__ import annotations

import json
from pathlib import Path

from tests.cli.conftest import nerfhub


def test_data_info_reports_the_builtin_scene(builtin_dir: Path) -> None:
    res = nerfhub("data", "info", builtin_dir, "--json")
    assert res.returncode == 0, res.stderr
    info = json.loads(res.stdout)
    assert info["format"] == "blender"
    assert info["scene_type"] == "synthetic"
    assert info["splits"] == {"train": 3, "val": 1, "test": 2}
    assert info["resolution"] == [24, 24]
    text = nerfhub("data", "info", builtin_dir)
    assert text.returncode == 0
    assert "blender" in text.stdout


def test_data_info_on_a_missing_folder_names_it(tmp_path: Path) -> None:
    res = nerfhub("data", "info", tmp_path / "nowhere")
    assert res.returncode == 2
    assert "nowhere" in res.stderr
    assert "Traceback" not in res.stderr


def test_builtin_writes_the_views_asked_for(builtin_dir: Path) -> None:
    assert sorted(p.relative_to(builtin_dir).as_posix() for p in builtin_dir.rglob("*.png")) == [
        "test/r_0.png",
        "test/r_1.png",
        "train/r_0.png",
        "train/r_1.png",
        "train/r_2.png",
        "val/r_0.png",
    ]


def test_builtin_refuses_a_non_empty_out(builtin_dir: Path) -> None:
    before = sorted(p.name for p in builtin_dir.iterdir())
    res = nerfhub("data", "builtin", "--out", builtin_dir, "--size", "16")
    assert res.returncode == 2
    assert "not empty" in res.stderr
    assert sorted(p.name for p in builtin_dir.iterdir()) == before
