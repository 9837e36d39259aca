"""One shading definition for numpy (the renderer) and JAX (training, with gradients)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from nerfhub.offline.render.pixels import block_mean_directions
from nerfhub.offline.render.reference import SceneRenderer
from nerfhub.offline.render.shading import gather_block_features, shade_pixels, to_blocks
from nerfhub.offline.scene.mlp import MLPWeights, weights_as_dict
from tests.offline.scenes import head_on_camera, quad, quadrant_atlas


def pixel_inputs(renderer: SceneRenderer) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    cam = head_on_camera()
    texel = renderer.fragments(cam).texel
    blocks = to_blocks(np, texel, 2).reshape(-1, 4)
    hit = np.flatnonzero((blocks >= 0).any(axis=1))
    dirs = block_mean_directions(cam, hit, blocks[hit], 2)
    return hit, blocks[hit], dirs


def test_jax_and_numpy_shading_agree_with_the_renderer() -> None:
    mlp = MLPWeights.random(32, seed=7)
    renderer = SceneRenderer(quad(half=0.9), quadrant_atlas(), mlp)
    hit, blocks, dirs = pixel_inputs(renderer)
    ref = renderer.render(head_on_camera()).rgb.reshape(-1, 3)[hit]

    def run(xp, atlas, params):  # type: ignore[no-untyped-def]
        feats, cov = gather_block_features(xp, atlas, xp.asarray(blocks))
        return shade_pixels(xp, feats, xp.asarray(dirs), cov, params)

    np.testing.assert_allclose(run(np, renderer.atlas_flat, mlp), ref, atol=1e-6)
    out = run(
        jnp, jnp.asarray(renderer.atlas_flat), jax.tree.map(jnp.asarray, weights_as_dict(mlp))
    )
    np.testing.assert_allclose(np.asarray(out), ref, atol=1e-5)


def test_gradients_flow_into_used_texels_and_the_mlp_only() -> None:
    mlp = MLPWeights.random(16, seed=8)
    renderer = SceneRenderer(quad(half=0.5), quadrant_atlas(), mlp)  # covers texels partly
    _, blocks, dirs = pixel_inputs(renderer)
    atlas = jnp.asarray(np.vstack([renderer.atlas_flat, np.full((1, 8), 0.5, np.float32)]))
    params = jax.tree.map(jnp.asarray, weights_as_dict(mlp))

    def loss(atlas, params):  # type: ignore[no-untyped-def]
        feats, cov = gather_block_features(jnp, atlas, jnp.asarray(blocks))
        rgb = shade_pixels(jnp, feats, jnp.asarray(dirs), cov, params)
        return jnp.mean((rgb - 0.25) ** 2)

    g_atlas, g_params = jax.jit(jax.grad(loss, argnums=(0, 1)))(atlas, params)
    used = np.unique(blocks[blocks >= 0])
    assert np.all(np.isfinite(np.asarray(g_atlas)))
    assert np.abs(np.asarray(g_atlas)[used]).sum() > 0
    assert np.all(np.asarray(g_atlas)[-1] == 0)  # the extra texel is never sampled
    for k, g in g_params.items():
        assert np.all(np.isfinite(np.asarray(g))), k
    assert np.abs(np.asarray(g_params["w2"])).sum() > 0
