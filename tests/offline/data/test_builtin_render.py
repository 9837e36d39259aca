"""Tracing and shading the built-in scene: coverage, anti-aliasing, visibility, shading."""

from __future__ import annotations

import math
from typing import TypeVar

import numpy as np
import pytest

from nerfhub.offline.data.builtin_render import (
    MISS,
    radiance,
    render_view,
    shade,
    subpixel_directions,
    trace_rays,
)
from nerfhub.offline.data.builtin_scene import (
    LIGHT_DIRECTION,
    OBJECT_IDS,
    SCENE_OBJECTS,
    BuiltinSceneConfig,
    builtin_camera,
    builtin_cameras,
)
from nerfhub.offline.data.camera import look_at
from nerfhub.offline.data.shapes import OrientedBox, Sphere
from tests.offline.data.test_builtin import SMALL

ShapeT = TypeVar("ShapeT")


def _shape(name: str, kind: type[ShapeT]) -> ShapeT:
    shape = SCENE_OBJECTS[OBJECT_IDS[name]].shape
    assert isinstance(shape, kind)
    return shape


def _rot_z(v: np.ndarray, degrees: float) -> np.ndarray:
    a = math.radians(degrees)
    c, s = math.cos(a), math.sin(a)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])


def _one_ray(eye: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    d = (target - eye) / np.linalg.norm(target - eye)
    return eye[None, :].astype(np.float64), d[None, :]


# -- subpixel rays ---------------------------------------------------------------------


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
