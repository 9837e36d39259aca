"""The demo's paths and scene name (offline/publish/demo.py); its build is
tests/cli/commands/test_demo.py's."""

from __future__ import annotations

from pathlib import Path

import pytest

from nerfhub.offline.publish.demo import Demo, demo_scene_name


@pytest.mark.parametrize(
    ("folder", "name"),
    [("lego", "lego"), ("Fern Scene", "fern-scene"), ("__x__", "x"), ("___", "scene")],
)
def test_a_dataset_folder_gives_a_scene_name(tmp_path: Path, folder: str, name: str) -> None:
    assert demo_scene_name(tmp_path / folder) == name
    assert demo_scene_name(None) == "builtin"


def test_the_demo_lives_in_its_home(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    demo = Demo.at(tmp_path)
    assert (demo.name, demo.store, demo.scene_dir) == (
        "builtin",
        tmp_path / "store",
        tmp_path / "scenes" / "builtin",
    )
    data = tmp_path / "lego"
    assert Demo.at(tmp_path, data).scene_dir == data
    monkeypatch.setenv("NERFHUB_HOME", str(tmp_path / "home"))
    assert Demo.at(None).store == tmp_path / "home" / "store"


def test_a_name_too_long_is_cut(tmp_path: Path) -> None:
    assert demo_scene_name(tmp_path / ("a" * 80)) == "a" * 48
