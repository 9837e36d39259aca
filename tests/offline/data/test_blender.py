"""offline/data/blender.py: the NeRF-synthetic layout, on tiny generated datasets."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from nerfhub.offline.data.blender import load_blender
from nerfhub.offline.data.dataset import DatasetError
from nerfhub.offline.data.downscale import area_downscale
from nerfhub.offline.data.load import load_dataset


def composited(pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    rgba = pixels.astype(np.float64) / 255.0
    a = rgba[..., 3]
    return rgba[..., :3] * a[..., None] + (1.0 - a[..., None]), a


def test_loads_all_splits(make_blender) -> None:
    fx = make_blender(frames=3)
    ds = load_blender(fx.root)
    assert ds.format == "blender"
    assert ds.scene_type == "synthetic"
    assert (ds.near, ds.far) == (2.0, 6.0)
    assert list(ds.splits) == ["train", "val", "test"]
    assert ds.downscale == 1
    assert ds.extras["source_size"] == [8, 6]
    for name in ("train", "val", "test"):
        split = ds.split(name)
        assert len(split) == 3
        assert split.images is not None
        assert split.alpha is not None
        assert split.images.shape == (3, 6, 8, 3)
        assert split.images.dtype == np.float32
        assert split.alpha.shape == (3, 6, 8)
        assert split.alpha.dtype == np.float32
        for i, frame in enumerate(split.frames):
            assert frame.split == name
            assert frame.index == i
            assert frame.image_name == f"{name}/r_{i}.png"
            np.testing.assert_array_equal(frame.camera.c2w, fx.poses[name][i])
            rgb, a = composited(fx.images[name][i])
            np.testing.assert_allclose(split.images[i], rgb, atol=1e-6)
            np.testing.assert_allclose(split.alpha[i], a, atol=1e-7)


def test_intrinsics(make_blender) -> None:
    fx = make_blender(size=(8, 6), angle=0.8)
    cam = load_blender(fx.root, load_images=False).frames()[0].camera
    focal = 0.5 * 8 / math.tan(0.4)
    assert (cam.width, cam.height) == (8, 6)
    assert cam.fx == pytest.approx(focal)
    assert cam.fy == pytest.approx(focal)
    assert (cam.cx, cam.cy) == (4.0, 3.0)


def test_half_transparent_red_pixel(make_blender, save_png) -> None:
    fx = make_blender(splits=("train",), frames=1)
    px = np.zeros((6, 8, 4), np.uint8)
    px[..., 3] = 255
    px[2, 3] = [255, 0, 0, 128]
    save_png(fx.root / "train" / "r_0.png", px)
    split = load_blender(fx.root).split("train")
    assert split.images is not None
    assert split.alpha is not None
    a = 128 / 255
    np.testing.assert_allclose(split.images[0, 2, 3], [1.0, 1 - a, 1 - a], atol=1e-6)
    np.testing.assert_allclose(split.alpha[0, 2, 3], a, atol=1e-7)
    np.testing.assert_allclose(split.images[0, 0, 0], [0.0, 0.0, 0.0])


def test_file_path_with_extension(make_blender) -> None:
    fx = make_blender(with_extension=True)
    ds = load_blender(fx.root, load_images=False)
    assert ds.frames("val")[1].image_name == "val/r_1.png"


def test_without_images_and_via_load_dataset(make_blender) -> None:
    fx = make_blender()
    ds = load_dataset(fx.root, load_images=False)
    assert ds.format == "blender"
    assert all(s.images is None and s.alpha is None for s in ds.splits.values())
    assert len(ds.frames()) == 6


def test_only_present_splits(make_blender) -> None:
    fx = make_blender(splits=("train", "test"))
    ds = load_blender(fx.root, load_images=False)
    assert list(ds.splits) == ["train", "test"]
    only = load_blender(fx.root, splits=("test",), load_images=False)
    assert list(only.splits) == ["test"]
    with pytest.raises(DatasetError, match=r"transforms_val\.json.*'val' was asked for"):
        load_blender(fx.root, splits=("val",))
    with pytest.raises(DatasetError, match="unknown split 'dev'"):
        load_blender(fx.root, splits=("dev",))
    with pytest.raises(DatasetError, match="no splits requested"):
        load_blender(fx.root, splits=())


def test_only_referenced_files_read(make_blender) -> None:
    fx = make_blender()
    (fx.root / "test" / "r_0_depth_0001.png").write_bytes(b"not a png")
    (fx.root / "test" / "r_0_normal_0001.png").write_bytes(b"\x89PNG broken")
    ds = load_blender(fx.root)
    assert len(ds.split("test")) == 2


def test_downscale_images_and_cameras(make_blender) -> None:
    fx = make_blender(size=(8, 6))
    full = load_blender(fx.root)
    half = load_blender(fx.root, downscale=2)
    assert half.downscale == 2
    s_full, s_half = full.split("train"), half.split("train")
    assert s_half.images is not None
    assert s_half.images.shape == (2, 3, 4, 3)
    assert s_half.alpha is not None
    assert s_full.images is not None
    assert s_full.alpha is not None
    # a hand computation of the top-left output pixel: mean of the composited 2x2 block
    rgb, a = composited(fx.images["train"][0])
    np.testing.assert_allclose(s_half.images[0, 0, 0], rgb[:2, :2].mean(axis=(0, 1)), atol=1e-6)
    np.testing.assert_allclose(s_half.alpha[0, 0, 0], a[:2, :2].mean(), atol=1e-6)
    np.testing.assert_allclose(s_half.images[1], area_downscale(s_full.images[1], 2), atol=1e-6)
    c_full, c_half = s_full.frames[0].camera, s_half.frames[0].camera
    assert (c_half.width, c_half.height) == (4, 3)
    assert c_half.fx == pytest.approx(c_full.fx / 2)
    assert c_half.cx == pytest.approx(2.0)
    assert c_half.cy == pytest.approx(1.5)
    np.testing.assert_array_equal(c_half.c2w, c_full.c2w)


def test_downscale_with_remainder(make_blender) -> None:
    fx = make_blender(size=(9, 7), splits=("train",))
    ds = load_dataset(fx.root, downscale=2)
    split = ds.split("train")
    assert split.images is not None
    assert split.images.shape == (2, 3, 4, 3)
    cam = split.frames[0].camera
    assert (cam.width, cam.height) == (4, 3)
    assert cam.cx == pytest.approx(4.5 / 2)  # the source centre, not width / 2
    assert cam.cy == pytest.approx(3.5 / 2)
    rgb, _ = composited(fx.images["train"][0])
    np.testing.assert_allclose(split.images[0, 2, 3], rgb[4:6, 6:8].mean(axis=(0, 1)), atol=1e-6)
    with pytest.raises(DatasetError, match="cannot downscale a 9x7 image by 8"):
        load_blender(fx.root, downscale=8)


# -- bad inputs -------------------------------------------------------------------------------
Edit = Callable[[dict[str, Any]], Any]


def _set(key: str, value: Any) -> Edit:
    def edit(meta: dict[str, Any]) -> dict[str, Any]:
        meta[key] = value
        return meta

    return edit


def _del(key: str) -> Edit:
    def edit(meta: dict[str, Any]) -> dict[str, Any]:
        del meta[key]
        return meta

    return edit


def _frame(key: str, value: Any = None, *, delete: bool = False) -> Edit:
    def edit(meta: dict[str, Any]) -> dict[str, Any]:
        if delete:
            del meta["frames"][1][key]
        else:
            meta["frames"][1][key] = value
        return meta

    return edit


def _nan_pose(meta: dict[str, Any]) -> dict[str, Any]:
    meta["frames"][1]["transform_matrix"][0][3] = float("nan")
    return meta


@pytest.mark.parametrize(
    ("edit", "problem"),
    [
        (lambda m: [m], "expected a JSON object"),
        (_del("camera_angle_x"), "missing key 'camera_angle_x'"),
        (_set("camera_angle_x", 0.0), "'camera_angle_x' must be a field of view"),
        (_set("camera_angle_x", -0.5), "'camera_angle_x' must be a field of view"),
        (_set("camera_angle_x", "wide"), "'camera_angle_x' must be a number"),
        (_del("frames"), "missing key 'frames'"),
        (_set("frames", {}), "'frames' must be a list"),
        (_set("frames", []), "'frames' is empty"),
        (_frame("file_path", delete=True), "frame 1: missing key 'file_path'"),
        (_frame("transform_matrix", delete=True), "frame 1: missing key 'transform_matrix'"),
        (_frame("file_path", 7), "frame 1: 'file_path' must be a non-empty string"),
        (_frame("file_path", "../elsewhere/r_0"), "frame 1: 'file_path' .* outside"),
        (_frame("transform_matrix", np.eye(4)[:3].tolist()), r"must be 4x4, got shape \(3, 4\)"),
        (_frame("transform_matrix", [[1, 2], [3]]), "not a numeric matrix"),
        (_frame("transform_matrix", [*np.eye(4).tolist()[:3], [0, 0, 1, 1]]), "last row"),
        (_nan_pose, "frame 1: 'transform_matrix' contains NaN or infinite values"),
    ],
)
def test_bad_transforms(make_blender, edit: Edit, problem: str) -> None:
    fx = make_blender()
    fx.write_json("val", edit(fx.read_json("val")))
    with pytest.raises(DatasetError, match=problem) as err:
        load_blender(fx.root, load_images=False)
    assert err.value.path == fx.json_path("val")
    assert "transforms_val.json" in str(err.value)


def test_malformed_json(make_blender) -> None:
    fx = make_blender()
    fx.json_path("train").write_text('{"camera_angle_x": 0.7, "frames": [')
    with pytest.raises(DatasetError, match=r"transforms_train\.json: malformed JSON"):
        load_blender(fx.root)


def test_missing_image(make_blender) -> None:
    fx = make_blender()
    (fx.root / "test" / "r_1.png").unlink()
    with pytest.raises(DatasetError, match="image not found") as err:
        load_blender(fx.root, load_images=False)
    msg = str(err.value)
    assert "test/r_1.png" in msg
    assert "transforms_test.json frame 1" in msg


@pytest.mark.parametrize("load_images", [False, True])
def test_mixed_resolutions(make_blender, save_png, load_images: bool) -> None:
    fx = make_blender()
    save_png(fx.root / "val" / "r_1.png", np.zeros((5, 8, 4), np.uint8))
    with pytest.raises(DatasetError) as err:
        load_blender(fx.root, load_images=load_images)
    msg = str(err.value)
    assert "val/r_1.png" in msg
    assert "8x5" in msg
    assert "train/r_0.png is 8x6" in msg
    assert err.value.path == fx.root / "val" / "r_1.png"


@pytest.mark.parametrize("load_images", [False, True])
def test_unreadable_png(make_blender, load_images: bool) -> None:
    fx = make_blender()
    data = (fx.root / "test" / "r_0.png").read_bytes()
    (fx.root / "test" / "r_0.png").write_bytes(data[: len(data) // 2])
    with pytest.raises(DatasetError, match="corrupt or truncated") as err:
        load_blender(fx.root, load_images=load_images)
    assert err.value.path == fx.root / "test" / "r_0.png"


def test_not_a_blender_folder(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="no transforms"):
        load_blender(tmp_path)
    with pytest.raises(DatasetError, match="not a folder"):
        load_blender(tmp_path / "missing")
