"""A trained field's volume render of camera views."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from nerfhub.errors import InputError
from nerfhub.offline.data.camera import Camera, look_at
from nerfhub.offline.train.field import FieldResult
from nerfhub.offline.train.field_views import render_field_views
from nerfhub.offline.train.space import SceneSpace


def _ball_field(space: SceneSpace, res: int, radius: float, rgb: tuple[float, float, float]) -> Any:
    u = np.linspace(0.0, 1.0, res)
    p = space.from_unit(np.stack(np.meshgrid(u, u, u, indexing="ij"), -1))
    inside = np.linalg.norm(p, axis=-1) < radius
    density = np.where(inside, 500.0, 0.0).astype(np.float32)
    color = np.broadcast_to(np.asarray(rgb, np.float32), (res, res, res, 3)).copy()
    return FieldResult(density, color, space)


def test_the_field_renders_its_views_as_trained() -> None:
    space = SceneSpace.box(1.0)
    ball = _ball_field(space, 24, 0.5, (0.9, 0.1, 0.1))
    eye = np.array([0.0, -3.0, 0.0])
    c = Camera(40, 30, 40.0, 40.0, 20.0, 15.0, look_at(eye, np.zeros(3)))
    seen: list[tuple[int, int]] = []
    (img,) = render_field_views(  # several batches, the last one short
        ball, [c], batch=256, progress=lambda i, n, info: seen.append((i, n))
    )
    assert seen == [(1, 1)]
    assert img.shape == (30, 40, 3)
    np.testing.assert_allclose(img[15, 20], (0.9, 0.1, 0.1), atol=0.02)  # the ball, opaque
    np.testing.assert_array_equal(img[0, 0], (1.0, 1.0, 1.0))  # no occupied cell: white
    np.testing.assert_array_equal(img[29, 39], (1.0, 1.0, 1.0))
    # the ball's silhouette: radius 0.5 at distance 3 subtends ~6.8 px of 40 px focal
    red = (img[..., 1] < 0.5).sum()
    assert np.pi * 6.0**2 < red < np.pi * 7.6**2
    (coarse,) = render_field_views(ball, [c], step_voxels=1.0)
    np.testing.assert_allclose(coarse[15, 20], img[15, 20], atol=0.02)
    empty = _ball_field(space, 8, 0.0, (0.0, 0.0, 0.0))
    (white,) = render_field_views(empty, [c])
    np.testing.assert_array_equal(white, 1.0)
    with pytest.raises(InputError, match="step_voxels"):
        render_field_views(ball, [c], step_voxels=0.0)
