"""The built-in procedural scene: layout, coverage, anti-aliasing, shading, atomic writes."""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import pytest
from PIL import Image

from nerfhub.errors import InputError
from nerfhub.offline.data.builtin import (
    CAMERA_ANGLE_X,
    LIGHT_DIRECTION,
    MISS,
    OBJECT_IDS,
    SCENE_OBJECTS,
    BuiltinSceneConfig,
    OrientedBox,
    Sphere,
    builtin_camera,
    builtin_cameras,
    radiance,
    render_view,
    shade,
    subpixel_directions,
    trace_rays,
    write_builtin_scene,
)
from nerfhub.offline.data.camera import look_at

SMALL = BuiltinSceneConfig(size=16, n_train=3, n_val=1, n_test=1, supersample=2)
ShapeT = TypeVar("ShapeT")


def _shape(name: str, kind: type[ShapeT]) -> ShapeT:
    shape = SCENE_OBJECTS[OBJECT_IDS[name]].shape
    assert isinstance(shape, kind)
    return shape


def _tree_digest(root: Path) -> dict[str, str]:
    return {
        p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def small_scene(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_builtin_scene(tmp_path_factory.mktemp("builtin") / "scene", SMALL)


def _rot_z(v: np.ndarray, degrees: float) -> np.ndarray:
    a = math.radians(degrees)
    c, s = math.cos(a), math.sin(a)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])


def _one_ray(eye: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    d = (target - eye) / np.linalg.norm(target - eye)
    return eye[None, :].astype(np.float64), d[None, :]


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


# -- cameras ----------------------------------------------------------------------------


def test_cameras_on_upper_sphere_looking_at_origin() -> None:
    cfg = BuiltinSceneConfig()
    cams = builtin_cameras(cfg)
    assert {k: len(v) for k, v in cams.items()} == {"train": 40, "val": 8, "test": 8}
    eyes = {split: np.array([c.origin for c in cs]) for split, cs in cams.items()}
    for split, cs in cams.items():
        e = eyes[split]
        np.testing.assert_allclose(np.linalg.norm(e, axis=1), 4.0)
        elev = np.degrees(np.arcsin(e[:, 2] / 4.0))
        assert elev.min() >= 10.0 - 1e-9
        assert elev.max() <= 60.0 + 1e-9
        for c in cs:
            forward = -c.c2w[:3, 2]
            np.testing.assert_allclose(forward, -c.origin / 4.0, atol=1e-12)
            assert c.width == c.height == 100
            assert c.fx == pytest.approx(50.0 / math.tan(0.5 * CAMERA_ANGLE_X))
            assert (c.cx, c.cy) == (50.0, 50.0)
    all_eyes = np.concatenate(list(eyes.values()))
    gaps = np.linalg.norm(all_eyes[:, None] - all_eyes[None], axis=-1)
    assert gaps[~np.eye(len(all_eyes), dtype=bool)].min() > 0.1  # distinct, across splits too
    again = builtin_cameras(cfg)
    for split in cams:
        for a, b in zip(cams[split], again[split], strict=True):
            np.testing.assert_array_equal(a.c2w, b.c2w)


def test_subpixel_grid_matches_camera_convention() -> None:
    cam = builtin_cameras(SMALL)["train"][0]
    np.testing.assert_allclose(subpixel_directions(cam, 1, 0, 16), cam.pixel_directions())
    sub = subpixel_directions(cam, 3, 0, 16).reshape(16, 3, 16, 3, 3)
    centre = sub[:, 1, :, 1]  # the middle subpixel of an odd grid is the pixel centre
    np.testing.assert_allclose(centre, cam.pixel_directions(), atol=1e-12)


# -- coverage and anti-aliasing -----------------------------------------------------------


def test_alpha_empty_corners_full_centre_fractional_edges() -> None:
    for cams in builtin_cameras(SMALL).values():
        for cam in cams:
            rgba = render_view(cam, SMALL)
            assert rgba.dtype == np.float32
            assert rgba.shape == (16, 16, 4)
            a = rgba[..., 3]
            assert a[0, 0] == a[0, -1] == a[-1, 0] == a[-1, -1] == 0.0
            assert np.all(a[7:9, 7:9] == 1.0)
            frac = (a > 0) & (a < 1)
            assert frac.any()
            np.testing.assert_allclose(a * 4, np.round(a * 4), atol=1e-6)  # 2x2 subsamples
            assert np.all(rgba[a == 0][:, :3] == 0.0)
            assert rgba.min() >= 0.0
            assert rgba.max() <= 1.0


def test_straight_colour_is_premultiplied_average_over_alpha() -> None:
    cam = builtin_cameras(SMALL)["train"][1]
    rgba = render_view(cam, SMALL)
    dirs = subpixel_directions(cam, 2, 0, 16).reshape(-1, 3)
    rgb, alpha = radiance(np.broadcast_to(cam.origin, dirs.shape).copy(), dirs)
    pre = (rgb * alpha[:, None]).reshape(16, 2, 16, 2, 3).mean(axis=(1, 3))
    cov = alpha.reshape(16, 2, 16, 2).mean(axis=(1, 3))
    np.testing.assert_allclose(rgba[..., 3], cov, atol=1e-7)
    edge = (cov > 0) & (cov < 1)
    np.testing.assert_allclose(rgba[edge][:, :3], pre[edge] / cov[edge][:, None], atol=1e-6)


# -- visibility, thin objects and shading ----------------------------------------------------


def test_nearest_hit_wins() -> None:
    # A ray through the pole's axis on its way to the sphere's centre stops at the pole.
    eye, centre = np.array([-2.0, 2.0, 0.0]), np.array([0.0, 0.0, -0.05])
    hits = trace_rays(*_one_ray(eye, centre))
    assert hits.object_ids[0] == OBJECT_IDS["pole"]
    # Straight down onto the sphere from above: the sphere's top, not the ground below.
    hits = trace_rays(*_one_ray(np.array([0.0, 0.0, 3.0]), centre))
    assert hits.object_ids[0] == OBJECT_IDS["sphere"]
    assert hits.t[0] == pytest.approx(3.0 - 0.4)
    np.testing.assert_allclose(hits.normals[0], [0.0, 0.0, 1.0], atol=1e-12)
    # The sphere (an earlier object) in front of the cube (a later one) hides it.
    cube_centre = np.asarray(_shape("cube", OrientedBox).center)
    away = (centre - cube_centre) / np.linalg.norm(centre - cube_centre)
    eye = centre + 3.0 * away
    hits = trace_rays(*_one_ray(eye, cube_centre))
    assert hits.object_ids[0] == OBJECT_IDS["sphere"]
    assert hits.t[0] == pytest.approx(3.0 - 0.45)
    # ...and from the far side the cube hides the sphere.
    eye = cube_centre - 3.0 * away
    assert trace_rays(*_one_ray(eye, centre)).object_ids[0] == OBJECT_IDS["cube"]
    # Away from the scene: nothing.
    hits = trace_rays(*_one_ray(np.array([0.0, 0.0, 3.0]), np.array([0.0, 0.0, 9.0])))
    assert hits.object_ids[0] == MISS
    assert hits.t[0] == np.inf


def test_thin_objects_visible() -> None:
    cfg = BuiltinSceneConfig()
    seen = {"pole": 0, "flag": 0}
    widths = []
    for cam in builtin_cameras(cfg)["train"][:6]:
        dirs = cam.pixel_directions().reshape(-1, 3)
        ids = trace_rays(np.broadcast_to(cam.origin, dirs.shape).copy(), dirs).object_ids
        ids = ids.reshape(100, 100)
        for name in seen:
            seen[name] += int(np.sum(ids == OBJECT_IDS[name]))
        pole_rows = (ids == OBJECT_IDS["pole"]).sum(axis=1)
        widths.append(pole_rows.max())
    assert seen["pole"] > 0
    assert seen["flag"] > 0
    assert max(widths) <= 4  # thin: a few pixels across at 100x100


def test_specular_highlight_is_view_dependent() -> None:
    sphere = _shape("sphere", Sphere)
    centre = np.asarray(sphere.center)
    p = centre + sphere.radius * LIGHT_DIRECTION  # normal = light: peak of the highlight
    eye_a = p + 3.0 * LIGHT_DIRECTION  # mirror direction: n·h = 1
    eye_b = p + 3.0 * _rot_z(LIGHT_DIRECTION, 100.0)  # still front-facing, far off the lobe
    colours = []
    cfg = BuiltinSceneConfig(size=17, n_train=1, n_val=1, n_test=1, supersample=1)
    for eye in (eye_a, eye_b):
        origins, dirs = _one_ray(eye, p)
        hits = trace_rays(origins, dirs)
        assert hits.object_ids[0] == OBJECT_IDS["sphere"]
        assert hits.t[0] == pytest.approx(3.0, abs=1e-9)  # p is what this camera sees
        direct = shade(p[None], hits.normals, hits.object_ids, dirs)[0]
        # An odd-sized camera looking at p sees it through its centre pixel.
        img = render_view(builtin_camera(look_at(eye, p), 17), cfg)
        np.testing.assert_allclose(img[8, 8, :3], direct, atol=1e-6)
        assert img[8, 8, 3] == 1.0
        colours.append(direct)
    diff = colours[0] - colours[1]
    # Same point, same albedo and diffuse: the difference is the white specular lobe alone.
    np.testing.assert_allclose(diff, diff.mean(), atol=1e-9)
    assert 0.3 < diff.mean() <= 0.35


def test_diffuse_surfaces_are_view_independent() -> None:
    cube = _shape("cube", OrientedBox)
    p = np.asarray(cube.center) + cube.rotation @ np.array([0.06, 0.11, 0.25])  # top face
    base = np.array([0.3, 0.2, 0.9]) / np.linalg.norm([0.3, 0.2, 0.9])
    colours = []
    for angle in (0.0, 120.0, 240.0):
        origins, dirs = _one_ray(p + 3.0 * _rot_z(base, angle), p)
        rgb, alpha = radiance(origins, dirs)
        assert alpha[0] == 1.0
        colours.append(rgb[0])
    np.testing.assert_allclose(colours[1], colours[0], atol=1e-9)
    np.testing.assert_allclose(colours[2], colours[0], atol=1e-9)


# -- configuration ----------------------------------------------------------------------


def test_default_config() -> None:
    cfg = BuiltinSceneConfig()
    assert (cfg.size, cfg.n_train, cfg.n_val, cfg.n_test, cfg.supersample, cfg.radius) == (
        100,
        40,
        8,
        8,
        3,
        4.0,
    )


@pytest.mark.parametrize(
    "kwargs",
    [
        {"size": 7},
        {"size": 2049},
        {"size": 16.0},
        {"size": True},
        {"n_train": 0},
        {"n_val": 1001},
        {"n_test": -1},
        {"supersample": 0},
        {"supersample": 9},
        {"radius": float("nan")},
        {"radius": 1.0},
        {"radius": "4"},
    ],
)
def test_config_validation(kwargs: dict[str, Any]) -> None:
    with pytest.raises(InputError):
        BuiltinSceneConfig(**kwargs)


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
