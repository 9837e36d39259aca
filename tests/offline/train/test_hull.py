"""The training masks' visual hull and the box fitted to it."""

from __future__ import annotations

import numpy as np
import pytest

from nerfhub.errors import InputError
from nerfhub.offline.data.camera import Camera, look_at
from nerfhub.offline.train.hull import hull_box
from nerfhub.offline.train.space import SceneSpace


def _ball_views(centre: np.ndarray, radius: float, n: int = 12) -> tuple[list, list]:  # type: ignore[type-arg]
    """Cameras around the origin and the exact masks of a ball seen from each."""
    cams, masks = [], []
    for k in range(n):
        a, e = 2 * np.pi * k / n, 0.3 + 0.5 * (k % 3) / 2
        eye = 4.0 * np.array([np.cos(a) * np.cos(e), np.sin(a) * np.cos(e), np.sin(e)])
        cam = Camera(64, 64, 60.0, 60.0, 32.0, 32.0, look_at(eye, np.zeros(3)))
        d = cam.pixel_directions().reshape(-1, 3)
        d = d / np.linalg.norm(d, axis=1, keepdims=True)
        oc = cam.origin - centre  # ray–sphere test: the ray's closest approach to the centre
        t = -(d @ oc)
        closest = np.linalg.norm(oc[None, :] + t[:, None] * d, axis=1)
        masks.append((closest < radius).reshape(64, 64).astype(np.float32))
        cams.append(cam)
    return cams, masks


def test_the_hull_box_is_the_smallest_cube_holding_the_visual_hull() -> None:
    centre, radius = np.array([0.3, -0.2, 0.1]), 0.5
    cams, masks = _ball_views(centre, radius)
    space = SceneSpace.box()
    box = hull_box(space, cams, masks, res=48)
    lo, hi = np.asarray(box.lo), np.asarray(box.hi)
    side = hi - lo
    np.testing.assert_allclose(side, side[0])  # a cube: the grid's voxels stay cubic
    # holds the ball, with at most the hull's looseness, its dilation and a node of margin
    assert np.all(lo <= centre - radius)
    assert np.all(hi >= centre + radius)
    assert side[0] < 2 * radius + 0.8
    np.testing.assert_allclose((lo + hi) / 2, centre, atol=0.15)


def test_the_hull_box_stays_inside_the_space() -> None:
    cams, masks = _ball_views(np.array([1.2, 0.0, 0.0]), 0.5)  # pokes out of the bounds
    box = hull_box(SceneSpace.box(), cams, masks, res=48)
    assert np.all(np.asarray(box.lo) >= -1.5 - 1e-9)
    assert np.all(np.asarray(box.hi) <= 1.5 + 1e-9)
    assert box.hi[0] == pytest.approx(1.5)


def test_the_hull_box_keeps_the_space_when_the_masks_see_nothing() -> None:
    cams, masks = _ball_views(np.zeros(3), 0.5)
    empty = [np.zeros_like(m) for m in masks]
    assert hull_box(SceneSpace.box(), cams, empty, res=24) == SceneSpace.box()
    with pytest.raises(InputError, match="box space"):
        hull_box(SceneSpace.ndc(100.0, 100.0, 64.0, 64.0), cams, masks)
