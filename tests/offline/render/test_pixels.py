"""Training pixels reproduce the reference renderer's image formation exactly."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from nerfhub.errors import InputError
from nerfhub.offline.data.camera import Camera, look_at
from nerfhub.offline.render.pixels import (
    PixelSet,
    block_mean_directions,
    build_pixel_set,
    pixel_psnr,
    render_pixels,
)
from nerfhub.offline.render.reference import SceneRenderer
from nerfhub.offline.render.shading import to_blocks
from nerfhub.offline.scene.atlas import FeatureAtlas
from nerfhub.offline.scene.mesh import Mesh
from nerfhub.offline.scene.mlp import MLPWeights
from tests.offline.scenes import merge, quad

SIZE = 24
ATLAS = 8  # 8×8 texels on the plane
EYES = ((0.0, 0.0, 3.0), (1.2, 0.3, 2.6), (-0.8, -1.0, 2.5), (0.3, 1.1, 2.7))


@dataclass(frozen=True)
class ToyScene:
    """A textured plane (two transparent texels) seen by 4 cameras; the targets are the
    reference renderer's images of a known atlas + width-16 MLP, so they are reachable."""

    mesh: Mesh
    atlas: FeatureAtlas
    mlp: MLPWeights
    cameras: tuple[Camera, ...]
    images: tuple[np.ndarray, ...]

    @property
    def alpha_flat(self) -> np.ndarray:
        return self.atlas.alpha.reshape(-1)

    @property
    def n_texels(self) -> int:
        return ATLAS * ATLAS

    def pixels(self) -> PixelSet:
        return build_pixel_set(self.mesh, self.atlas.alpha, self.cameras, self.images)


def toy_scene(seed: int = 0, size: int = SIZE) -> ToyScene:
    rng = np.random.default_rng(seed)
    mesh = quad()
    alpha = np.ones((ATLAS, ATLAS), bool)
    alpha[0, 0] = alpha[3, 5] = False
    atlas = FeatureAtlas.from_float(rng.random((ATLAS, ATLAS, 8)), alpha)
    mlp = MLPWeights.random(16, seed=seed + 1)
    up = np.array([0.0, 1.0, 0.0])
    cams = tuple(
        Camera(size, size, size, size, size / 2, size / 2, look_at(np.array(e), np.zeros(3), up))
        for e in EYES
    )
    renderer = SceneRenderer(mesh, atlas, mlp)
    images = tuple(renderer.render(c).rgb for c in cams)
    return ToyScene(mesh, atlas, mlp, cams, images)


def _reference(scene: ToyScene, pixels: PixelSet, renderer: SceneRenderer) -> np.ndarray:
    out = []
    for v, cam in enumerate(scene.cameras):
        sel = pixels.pixel[pixels.view == v]
        out.append(renderer.render(cam).rgb.reshape(-1, 3)[sel])
    return np.concatenate(out)


def test_render_pixels_reproduces_the_scene_renderer_on_covered_pixels() -> None:
    scene = toy_scene()
    pixels = scene.pixels()
    other = MLPWeights.random(32, seed=7)  # not the MLP that made the targets
    renderer = SceneRenderer(scene.mesh, scene.atlas, other)
    pred = render_pixels(pixels, scene.atlas.as_float().reshape(-1, 8), other)
    np.testing.assert_allclose(pred, _reference(scene, pixels, renderer), atol=1e-5, rtol=0)
    # the targets are the renderer's images of the true model: reproduced exactly
    truth = render_pixels(pixels, scene.atlas.as_float().reshape(-1, 8), scene.mlp)
    assert pixel_psnr(truth, pixels.target) >= 99.0


def test_only_covered_pixels_are_kept_and_the_dropped_ones_are_white() -> None:
    scene = toy_scene()
    pixels = scene.pixels()
    assert np.all((pixels.texel_blocks >= 0).any(axis=1))
    assert pixels.n_pixels + pixels.n_background == len(scene.cameras) * SIZE * SIZE
    renderer = SceneRenderer(scene.mesh, scene.atlas, scene.mlp)
    for v, cam in enumerate(scene.cameras):
        out = renderer.render(cam)
        dropped = np.ones(SIZE * SIZE, bool)
        dropped[pixels.pixel[pixels.view == v]] = False
        assert np.all(out.rgb.reshape(-1, 3)[dropped] == 1.0)
        assert np.all(out.coverage.reshape(-1)[~dropped] > 0)
    # transparent texels are discarded by the rasterizer, never sampled
    used = np.unique(pixels.texel_blocks[pixels.texel_blocks >= 0])
    assert not np.any(~scene.alpha_flat[used])


def test_background_error_is_the_mse_of_the_dropped_pixels_against_white() -> None:
    scene = toy_scene()
    rng = np.random.default_rng(3)
    images = [
        np.clip(im - 0.2 * rng.random(im.shape), 0, 1).astype(np.float32) for im in scene.images
    ]
    pixels = build_pixel_set(scene.mesh, scene.atlas.alpha, scene.cameras, images)
    errs = []
    for v, im in enumerate(images):
        dropped = np.ones(SIZE * SIZE, bool)
        dropped[pixels.pixel[pixels.view == v]] = False
        errs.append((im.reshape(-1, 3)[dropped].astype(np.float64) - 1.0) ** 2)
    expected = np.concatenate(errs).mean()
    assert pixels.background_error == pytest.approx(expected, rel=1e-9)
    assert pixels.background_error > 0
    np.testing.assert_array_equal(
        pixels.target,
        np.concatenate(
            [im.reshape(-1, 3)[pixels.pixel[pixels.view == v]] for v, im in enumerate(images)]
        ),
    )


def test_keep_background_keeps_every_pixel_and_they_render_white() -> None:
    scene = toy_scene()
    pixels = build_pixel_set(
        scene.mesh, scene.atlas.alpha, scene.cameras, scene.images, keep_background=True
    )
    assert pixels.n_pixels == len(scene.cameras) * SIZE * SIZE
    assert pixels.n_background == 0
    assert pixels.background_error == 0.0
    empty = ~(pixels.texel_blocks >= 0).any(axis=1)
    assert empty.any()
    pred = render_pixels(pixels, scene.atlas.as_float().reshape(-1, 8), scene.mlp)
    assert np.all(pred[empty] == 1.0)
    assert np.all(pixels.directions[empty] == 0.0)


@pytest.mark.parametrize("supersample", [1, 2, 3])
def test_block_mean_directions_average_the_supersampled_rays(supersample: int) -> None:
    scene = toy_scene()
    # a second, nearer quad over part of the first: more silhouettes, partial coverage
    mesh = merge(scene.mesh, quad(z=0.4, half=0.3, shift=(0.2, -0.1)))
    renderer = SceneRenderer(mesh, scene.atlas, scene.mlp, supersample=supersample)
    n_partial = 0
    for cam in scene.cameras:
        texel = renderer.fragments(cam).texel
        blocks = to_blocks(np, texel, supersample).reshape(cam.height * cam.width, -1)
        hit = np.flatnonzero((blocks >= 0).any(axis=1))
        ours = block_mean_directions(cam, hit, blocks[hit], supersample)
        # independently: the G-buffer camera's per-sample rays, zeroed where empty, averaged
        rays = cam.scaled(supersample).pixel_directions() * (texel >= 0)[..., None]
        theirs = to_blocks(np, rays, supersample).reshape(cam.height * cam.width, -1, 3)
        assert ours.dtype == np.float32
        np.testing.assert_allclose(ours, theirs[hit].mean(axis=1), atol=1e-6)
        n_partial += int((blocks[hit] < 0).any(axis=1).sum())
    if supersample > 1:  # the silhouettes: directions averaged with empty samples
        assert n_partial > 0


def test_supersample_3_pixel_set_matches_the_renderer() -> None:
    scene = toy_scene()
    pixels = build_pixel_set(
        scene.mesh, scene.atlas.alpha, scene.cameras, scene.images, supersample=3
    )
    assert pixels.samples_per_pixel == 9
    renderer = SceneRenderer(scene.mesh, scene.atlas, scene.mlp, supersample=3)
    pred = render_pixels(pixels, scene.atlas.as_float().reshape(-1, 8), scene.mlp)
    np.testing.assert_allclose(pred, _reference(scene, pixels, renderer), atol=1e-5, rtol=0)


def test_subset_selects_rows_and_keeps_background_stats() -> None:
    pixels = toy_scene().pixels()
    idx = np.array([5, 0, 17])
    sub = pixels.subset(idx)
    assert sub.n_pixels == 3
    np.testing.assert_array_equal(sub.texel_blocks, pixels.texel_blocks[idx])
    np.testing.assert_array_equal(sub.directions, pixels.directions[idx])
    np.testing.assert_array_equal(sub.target, pixels.target[idx])
    np.testing.assert_array_equal(sub.view, pixels.view[idx])
    assert sub.n_background == pixels.n_background
    assert pixels.subset(pixels.view == 2).n_pixels == int((pixels.view == 2).sum())


def test_bad_inputs_raise_typed_errors() -> None:
    scene = toy_scene()
    with pytest.raises(InputError, match="cameras but"):
        build_pixel_set(scene.mesh, scene.atlas.alpha, scene.cameras, scene.images[:2])
    with pytest.raises(InputError, match="does not match the camera"):
        build_pixel_set(scene.mesh, scene.atlas.alpha, scene.cameras[:1], [np.ones((5, 5, 3))])
    bad = [np.full_like(scene.images[0], np.nan)]
    with pytest.raises(InputError, match="NaN"):
        build_pixel_set(scene.mesh, scene.atlas.alpha, scene.cameras[:1], bad)
    pixels = scene.pixels()
    with pytest.raises(InputError, match="reference texel"):
        render_pixels(pixels, np.zeros((3, 8)), scene.mlp)
    with pytest.raises(InputError, match="shape"):
        PixelSet(
            pixels.texel_blocks, pixels.directions[:3], pixels.target, pixels.view, pixels.pixel
        )
