"""Writing the built-in scene: layout, deterministic bytes, atomic writes, loading back."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from nerfhub.errors import InputError
from nerfhub.offline.data.builtin import write_builtin_scene
from nerfhub.offline.data.builtin_render import render_view
from nerfhub.offline.data.builtin_scene import (
    CAMERA_ANGLE_X,
    SCENE_OBJECTS,
    BuiltinSceneConfig,
    builtin_cameras,
)

SMALL = BuiltinSceneConfig(size=16, n_train=3, n_val=1, n_test=1, supersample=2)


def _tree_digest(root: Path) -> dict[str, str]:
    return {
        p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def small_scene(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_builtin_scene(tmp_path_factory.mktemp("builtin") / "scene", SMALL)


# -- layout -----------------------------------------------------------------------------


def test_files_and_json_structure(small_scene: Path) -> None:
    names = sorted(p.relative_to(small_scene).as_posix() for p in small_scene.rglob("*"))
    assert names == [
        "builtin.json",
        "test",
        "test/r_0.png",
        "train",
        "train/r_0.png",
        "train/r_1.png",
        "train/r_2.png",
        "transforms_test.json",
        "transforms_train.json",
        "transforms_val.json",
        "val",
        "val/r_0.png",
    ]
    cams = builtin_cameras(SMALL)
    for split, n in (("train", 3), ("val", 1), ("test", 1)):
        meta = json.loads((small_scene / f"transforms_{split}.json").read_text())
        assert set(meta) == {"camera_angle_x", "frames"}
        assert meta["camera_angle_x"] == CAMERA_ANGLE_X
        assert len(meta["frames"]) == n
        for i, frame in enumerate(meta["frames"]):
            assert set(frame) == {"file_path", "rotation", "transform_matrix"}
            assert frame["file_path"] == f"./{split}/r_{i}"
            assert frame["rotation"] == 0.0
            np.testing.assert_array_equal(np.array(frame["transform_matrix"]), cams[split][i].c2w)
            with Image.open(small_scene / f"{frame['file_path']}.png") as im:
                assert im.format == "PNG"
                assert im.mode == "RGBA"
                assert im.size == (16, 16)
    info = json.loads((small_scene / "builtin.json").read_text())
    assert info["generator"] == "nerfhub builtin"
    assert info["config"] == {
        "size": 16,
        "n_train": 3,
        "n_val": 1,
        "n_test": 1,
        "supersample": 2,
        "radius": 4.0,
    }
    assert [o["name"] for o in info["objects"]] == [o.name for o in SCENE_OBJECTS]
    assert all(o["description"] for o in info["objects"])


def test_png_holds_quantized_render(small_scene: Path) -> None:
    cam = builtin_cameras(SMALL)["val"][0]
    expected = np.rint(np.clip(render_view(cam, SMALL), 0, 1) * 255).astype(np.uint8)
    with Image.open(small_scene / "val" / "r_0.png") as im:
        np.testing.assert_array_equal(np.asarray(im), expected)


def test_progress_reports_every_view(tmp_path: Path) -> None:
    calls: list[tuple[int, int]] = []
    write_builtin_scene(tmp_path / "s", SMALL, progress=lambda d, t: calls.append((d, t)))
    assert calls == [(i, 5) for i in range(6)]


def test_deterministic_bytes(tmp_path: Path, small_scene: Path) -> None:
    again = write_builtin_scene(tmp_path / "again", SMALL)
    assert _tree_digest(again) == _tree_digest(small_scene)


# -- atomic writes ----------------------------------------------------------------------


@pytest.mark.parametrize("exc", [RuntimeError, KeyboardInterrupt])
def test_failure_mid_write_leaves_nothing(tmp_path: Path, exc: type[BaseException]) -> None:
    def progress(done: int, total: int) -> None:
        if done == 2:
            raise exc("stop")

    with pytest.raises(exc):
        write_builtin_scene(tmp_path / "scene", SMALL, progress=progress)
    assert list(tmp_path.iterdir()) == []


def test_existing_non_empty_out_dir_is_refused(tmp_path: Path) -> None:
    out = tmp_path / "scene"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    with pytest.raises(InputError):
        write_builtin_scene(out, SMALL)
    assert [p.name for p in out.iterdir()] == ["keep.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene"]


def test_existing_empty_out_dir_is_filled(tmp_path: Path) -> None:
    out = tmp_path / "scene"
    out.mkdir()
    assert write_builtin_scene(out, SMALL) == out
    assert (out / "transforms_train.json").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene"]


# -- the dataset loader reads it back ---------------------------------------------------------


def test_loads_as_blender_dataset(small_scene: Path) -> None:
    from nerfhub.offline.data.load import load_dataset

    ds = load_dataset(small_scene)
    assert ds.format == "blender"
    assert ds.scene_type == "synthetic"
    cams = builtin_cameras(SMALL)
    for split, expected in cams.items():
        loaded = ds.split(split)
        assert len(loaded) == len(expected)
        assert loaded.images is not None
        assert loaded.alpha is not None
        for i, (frame, cam) in enumerate(zip(loaded.frames, expected, strict=True)):
            np.testing.assert_array_equal(frame.camera.c2w, cam.c2w)
            assert frame.camera.fx == pytest.approx(cam.fx)
            assert (frame.camera.cx, frame.camera.cy) == (cam.cx, cam.cy)
            rgba = render_view(cam, SMALL)
            on_white = rgba[..., :3] * rgba[..., 3:] + (1.0 - rgba[..., 3:])
            np.testing.assert_allclose(loaded.alpha[i], rgba[..., 3], atol=0.6 / 255)
            np.testing.assert_allclose(loaded.images[i], on_white, atol=1.2 / 255)
    assert ds.near < 4.0 - 1.3
    assert ds.far > 4.0 + 1.3
