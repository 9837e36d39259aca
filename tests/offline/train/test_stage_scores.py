"""The mesh in the field's colours (``stage_scores.bake_render``): nearest texels, coverage."""

from __future__ import annotations

import numpy as np

from nerfhub.offline.data.camera import Camera, look_at
from nerfhub.offline.train.stage_scores import bake_render
from nerfhub.offline.train.surface import texel_atlas


def test_bake_render_shows_each_texels_colour_over_white() -> None:
    verts = np.array([[-1, -1, 0], [1, -1, 0], [-1, 1, 0], [1, 1, 0]], np.float32)
    surface = texel_atlas(verts, np.array([[0, 1, 2], [1, 3, 2]]), patch=1)
    logits = np.zeros((surface.n_texels, 8))
    logits[0, :3] = [10.0, -10.0, -10.0]  # triangle 0 red, triangle 1 black
    logits[1, :3] = -10.0
    cam = Camera(
        32, 32, 8, 8, 16, 16, look_at(np.array([0, 0, 4.0]), np.zeros(3), np.array([0, 1.0, 0]))
    )
    img = bake_render(surface, logits, cam)
    assert img.shape == (32, 32, 3)
    np.testing.assert_allclose(img[0, 0], 1.0)  # nothing there: white
    centre = img[12:20, 12:20].reshape(-1, 3)
    red = np.isclose(centre, [1.0, 0.0, 0.0], atol=1e-3).all(axis=1)
    black = np.isclose(centre, 0.0, atol=1e-3).all(axis=1)
    assert red.any()  # both triangles, in their own texels' colours
    assert black.any()
    drawn = img[(img < 0.999).any(axis=2)]  # red, black, their mix on the diagonal
    np.testing.assert_allclose(drawn[:, 1], drawn[:, 2], atol=1e-6)
    assert (drawn[:, 0] >= drawn[:, 1] - 1e-6).all()
