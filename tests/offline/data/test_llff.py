"""offline/data/llff.py: the LLFF forward-facing layout, on tiny generated datasets."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from nerfhub.offline.data.dataset import DatasetError
from nerfhub.offline.data.downscale import area_downscale
from nerfhub.offline.data.llff import (
    average_pose,
    holdout_indices,
    llff_to_opengl,
    load_llff,
    normalize_llff,
)
from nerfhub.offline.data.load import load_dataset

# An OpenGL camera with identity rotation, written in LLFF's [down, right, back] columns.
LLFF_OF_GL_IDENTITY = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def _rows(rotations_llff: list[np.ndarray], centres: np.ndarray, bounds: np.ndarray, hwf):
    rows = []
    for r, t, b in zip(rotations_llff, centres, bounds, strict=True):
        pose = np.concatenate([r, np.asarray(t)[:, None], np.asarray(hwf)[:, None]], axis=1)
        rows.append(np.concatenate([pose.reshape(-1), b]))
    return np.asarray(rows)


# -- pose maths -------------------------------------------------------------------------------
def test_axis_conversion_hand_made() -> None:
    # LLFF columns [down, right, back] of an OpenGL identity camera -> identity
    pose = np.concatenate([LLFF_OF_GL_IDENTITY, [[1.0], [2.0], [3.0]]], axis=1)[None]
    out = llff_to_opengl(pose)
    np.testing.assert_array_equal(out[0, :, :3], np.eye(3))
    np.testing.assert_array_equal(out[0, :, 3], [1.0, 2.0, 3.0])
    # LLFF identity: down = +x, right = +y, back = +z  ->  right = +y, up = -x, back = +z
    out = llff_to_opengl(np.eye(3, 4)[None])
    np.testing.assert_array_equal(out[0, :, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]])
    # the hwf column, when present, rides along unchanged
    with_hwf = np.concatenate([np.eye(3, 4), [[12.0], [16.0], [20.0]]], axis=1)[None]
    np.testing.assert_array_equal(llff_to_opengl(with_hwf)[0, :, 4], [12.0, 16.0, 20.0])


def test_average_pose_hand_computed() -> None:
    c2w = np.tile(np.eye(4), (2, 1, 1))
    c2w[0, :3, 3] = [1.0, 0.0, 0.0]
    c2w[1, :3, 3] = [3.0, 2.0, 0.0]
    avg = average_pose(c2w)
    np.testing.assert_allclose(avg[:3, :3], np.eye(3), atol=1e-12)
    np.testing.assert_allclose(avg[:3, 3], [2.0, 1.0, 0.0])


def test_normalize_scales_and_recenters() -> None:
    rng = np.random.default_rng(0)
    angles = rng.uniform(-0.2, 0.2, 5)
    poses = np.zeros((5, 3, 4))
    for i, a in enumerate(angles):
        c, s = np.cos(a), np.sin(a)
        poses[i, :, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
        poses[i, :, 3] = rng.normal(size=3) + np.array([5.0, -2.0, 1.0])
    bounds = rng.uniform(2.0, 10.0, (5, 2))
    bounds.sort(axis=1)
    c2w, scaled, scale = normalize_llff(poses, bounds)
    assert scale == pytest.approx(1.0 / (bounds.min() * 0.75))
    np.testing.assert_allclose(scaled, bounds * scale)
    np.testing.assert_allclose(average_pose(c2w), np.eye(4), atol=1e-12)
    # relative poses are kept (left-multiplying by one rigid transform)
    ref = np.tile(np.eye(4), (5, 1, 1))
    ref[:, :3, :4] = poses
    ref[:, :3, 3] *= scale
    rel_out = np.linalg.inv(c2w[0]) @ c2w[3]
    rel_ref = np.linalg.inv(ref[0]) @ ref[3]
    np.testing.assert_allclose(rel_out, rel_ref, atol=1e-12)


def test_holdout_every_eighth() -> None:
    train, test = holdout_indices(10)
    assert test == [0, 8]
    assert train == [1, 2, 3, 4, 5, 6, 7, 9]
    train, test = holdout_indices(17)
    assert test == [0, 8, 16]
    assert len(train) == 14


# -- loading ----------------------------------------------------------------------------------
def test_loads_default_folder_and_splits(make_llff) -> None:
    fx = make_llff()
    ds = load_llff(fx.root)
    assert ds.format == "llff"
    assert ds.scene_type == "forward"
    assert list(ds.splits) == ["train", "test"]
    assert [f.image_name for f in ds.frames("test")] == [
        "images_2/image000.png",
        "images_2/image008.png",
    ]
    assert [f.image_name for f in ds.frames("train")] == [
        f"images_2/image{i:03d}.png" for i in (1, 2, 3, 4, 5, 6, 7, 9)
    ]
    assert [f.index for f in ds.frames("train")] == list(range(8))
    test = ds.split("test")
    assert test.images is not None
    assert test.alpha is not None
    assert test.images.shape == (2, 6, 8, 3)
    assert test.alpha.shape == (2, 6, 8)
    np.testing.assert_allclose(test.images[1], fx.images["images_2"][8] / 255.0, atol=1e-7)
    assert np.all(test.alpha == 1.0)
    assert ds.extras == {
        "image_folders": {"images_2": [8, 6], "images_4": [4, 3]},
        "factor": 2,
        "source_size": [16, 12],
        "pose_scale": pytest.approx(1.0 / (2.0 * 0.75)),
        "holdout": 8,
    }


@pytest.mark.parametrize(("factor", "size", "focal"), [(None, (8, 6), 10.0), (4, (4, 3), 5.0)])
def test_intrinsics_follow_folder(make_llff, factor, size, focal) -> None:
    fx = make_llff()
    ds = load_llff(fx.root, factor=factor, load_images=False)
    cam = ds.frames()[0].camera
    assert (cam.width, cam.height) == size
    assert cam.fx == pytest.approx(focal)  # hwf focal 20 at 16x12, times h / 12
    assert cam.fy == pytest.approx(focal)
    assert (cam.cx, cam.cy) == (size[0] / 2, size[1] / 2)
    assert ds.extras["factor"] == (factor or 2)


def test_full_resolution_images_folder(make_llff) -> None:
    fx = make_llff(factors=(1, 4))
    ds = load_dataset(fx.root, load_images=False)
    assert ds.frames()[0].image_name.startswith("images/")
    assert ds.focal == pytest.approx(20.0)
    assert ds.extras["image_folders"] == {"images": [16, 12], "images_4": [4, 3]}
    assert load_dataset(fx.root, llff_factor=4, load_images=False).width == 4


def test_missing_factor_lists_folders(make_llff) -> None:
    fx = make_llff()
    with pytest.raises(DatasetError, match=r"no images_3/ .*present: images_2, images_4"):
        load_llff(fx.root, factor=3)
    with pytest.raises(DatasetError, match=r"no images/ folder for factor 1"):
        load_llff(fx.root, factor=1)


def test_poses_normalized_hand_computed(make_llff) -> None:
    """Identity rotations with centres averaging 0: recentering is a no-op, only the scale."""
    fx = make_llff()
    centres = np.array([[(i - 4.5) * 0.1, (i - 4.5) * 0.05, 0.0] for i in range(10)])
    bounds = np.array([[2.0 + 0.1 * i, 20.0 + i] for i in range(10)])
    rows = _rows([LLFF_OF_GL_IDENTITY] * 10, centres, bounds, [12.0, 16.0, 20.0])
    np.save(fx.root / "poses_bounds.npy", rows)
    ds = load_llff(fx.root, load_images=False)
    scale = 1.0 / (2.0 * 0.75)
    for frame in ds.frames():
        i = int(frame.image_name[-7:-4])
        expected = np.eye(4)
        expected[:3, 3] = centres[i] * scale
        np.testing.assert_allclose(frame.camera.c2w, expected, atol=1e-12)
    assert ds.near == pytest.approx(0.9 * 2.0 * scale)
    assert ds.far == pytest.approx(29.0 * scale)


def test_poses_general_recentered(make_llff) -> None:
    fx = make_llff()
    ds = load_llff(fx.root, load_images=False)
    by_image = {int(f.image_name[-7:-4]): f.camera.c2w for f in ds.frames()}
    c2w = np.stack([by_image[i] for i in range(10)])
    np.testing.assert_allclose(average_pose(c2w), np.eye(4), atol=1e-10)
    # same relative motion as the OpenGL poses the fixture was written from (scaled)
    scale = ds.extras["pose_scale"]
    gl = fx.c2w_gl.copy()
    gl[:, :3, 3] *= scale
    np.testing.assert_allclose(
        np.linalg.inv(c2w[2]) @ c2w[7], np.linalg.inv(gl[2]) @ gl[7], atol=1e-10
    )


def test_extra_downscale(make_llff) -> None:
    fx = make_llff()
    base = load_llff(fx.root, splits=("test",))
    ds = load_llff(fx.root, splits=("test",), downscale=2)
    assert list(ds.splits) == ["test"]
    assert ds.downscale == 2
    split = ds.split("test")
    assert split.images is not None
    assert base.split("test").images is not None
    assert split.images.shape == (2, 3, 4, 3)
    np.testing.assert_allclose(split.images, area_downscale(base.split("test").images, 2))
    block = fx.images["images_2"][0][:2, :2] / 255.0
    np.testing.assert_allclose(split.images[0, 0, 0], block.mean(axis=(0, 1)), atol=1e-6)
    cam = split.frames[0].camera
    assert (cam.width, cam.height, cam.fx, cam.cx, cam.cy) == (4, 3, 5.0, 2.0, 1.5)


def test_no_val_split(make_llff) -> None:
    fx = make_llff()
    with pytest.raises(DatasetError, match="no 'val' split"):
        load_llff(fx.root, splits=("val",))
    with pytest.raises(DatasetError, match="no splits requested"):
        load_llff(fx.root, splits=())


# -- bad inputs -------------------------------------------------------------------------------
def test_wrong_array_shape(make_llff) -> None:
    fx = make_llff()
    np.save(fx.root / "poses_bounds.npy", fx.poses_bounds[:, :15])
    with pytest.raises(DatasetError, match=r"poses_bounds\.npy: expected shape \(N, 17\)"):
        load_llff(fx.root)


def test_nan_pose(make_llff) -> None:
    fx = make_llff()
    arr = fx.poses_bounds.copy()
    arr[3, 7] = np.nan
    np.save(fx.root / "poses_bounds.npy", arr)
    with pytest.raises(DatasetError, match=r"poses_bounds\.npy: NaN or infinite values in rows 3"):
        load_llff(fx.root)


def test_garbage_npy(make_llff) -> None:
    fx = make_llff()
    (fx.root / "poses_bounds.npy").write_bytes(b"definitely not numpy")
    with pytest.raises(DatasetError, match=r"poses_bounds\.npy: not a readable \.npy array"):
        load_llff(fx.root)


@pytest.mark.parametrize(
    ("column", "value", "problem"),
    [
        (14, 0.0, "non-positive height/width/focal in rows 2"),
        (15, 50.0, "0 < near <= far, not in rows 2"),
        (15, -1.0, "0 < near <= far, not in rows 2"),
    ],
)
def test_bad_hwf_or_bounds(make_llff, column: int, value: float, problem: str) -> None:
    fx = make_llff()
    arr = fx.poses_bounds.copy()
    arr[2, column] = value
    np.save(fx.root / "poses_bounds.npy", arr)
    with pytest.raises(DatasetError, match=problem):
        load_llff(fx.root)


def test_aspect_mismatch(make_llff) -> None:
    fx = make_llff()
    arr = fx.poses_bounds.copy()
    arr[:, 9] = 30.0  # full width 30 instead of 16
    np.save(fx.root / "poses_bounds.npy", arr)
    with pytest.raises(DatasetError, match=r"images_2: images are 8x6, which is not the 30x12"):
        load_llff(fx.root)


def test_image_count_mismatch(make_llff) -> None:
    fx = make_llff()
    (fx.root / "images_2" / "image009.png").unlink()
    with pytest.raises(DatasetError, match=r"holds 9 images but poses_bounds\.npy has 10") as err:
        load_llff(fx.root)
    assert err.value.path == fx.root / "images_2"


@pytest.mark.parametrize("load_images", [False, True])
def test_mixed_resolution(make_llff, save_png, load_images: bool) -> None:
    fx = make_llff()
    save_png(fx.root / "images_2" / "image005.png", np.zeros((5, 8, 3), np.uint8))
    with pytest.raises(DatasetError, match=r"image is 8x5 but images_2/image000\.png is 8x6"):
        load_llff(fx.root, load_images=load_images)


@pytest.mark.parametrize("load_images", [False, True])
def test_unreadable_image(make_llff, load_images: bool) -> None:
    fx = make_llff()
    (fx.root / "images_2" / "image003.png").write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    with pytest.raises(DatasetError) as err:
        load_llff(fx.root, load_images=load_images)
    assert err.value.path == fx.root / "images_2" / "image003.png"


def test_no_image_folder(make_llff) -> None:
    fx = make_llff()
    shutil.rmtree(fx.root / "images_2")
    shutil.rmtree(fx.root / "images_4")
    with pytest.raises(DatasetError, match="no image folder"):
        load_llff(fx.root)


def test_degenerate_average_pose(make_llff) -> None:
    fx = make_llff(n=2)
    flipped = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # looks along +z
    rows = _rows(
        [LLFF_OF_GL_IDENTITY, flipped],
        np.zeros((2, 3)),
        np.array([[2.0, 10.0], [2.0, 10.0]]),
        [12.0, 16.0, 20.0],
    )
    np.save(fx.root / "poses_bounds.npy", rows)
    with pytest.raises(DatasetError, match=r"poses_bounds\.npy: cannot average the poses"):
        load_llff(fx.root)
