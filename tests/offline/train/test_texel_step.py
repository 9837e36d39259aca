"""The compiled step of texel training: the loss, 8-bit straight-through features, the reorder."""

from __future__ import annotations

import numpy as np
import pytest

from nerfhub.offline.render.shading import gather_block_features, shade_pixels
from nerfhub.offline.scene.atlas import FeatureAtlas
from nerfhub.offline.scene.mlp import MLPWeights, reorder_hidden, weights_as_dict
from nerfhub.offline.train.texel_step import (
    batch_loss,
    hidden_permutations,
    permute_hidden,
    quantize_ste,
)
from tests.offline.render.test_pixels import toy_scene


def test_batch_loss_is_the_reference_shading() -> None:
    import jax.numpy as jnp

    scene = toy_scene()
    pixels = scene.pixels()
    rng = np.random.default_rng(1)
    logits = rng.standard_normal((scene.n_texels, 8)).astype(np.float32)
    mlp = MLPWeights.random(64, seed=2)
    sub = pixels.subset(np.arange(0, pixels.n_pixels, 7))
    table = 1.0 / (1.0 + np.exp(-logits))
    for width in (16, 64):
        feats, cov = gather_block_features(np, table, sub.texel_blocks)
        rgb = shade_pixels(np, feats, sub.directions, cov, mlp.sliced(width))
        expected = np.mean((rgb - sub.target) ** 2)
        params = {"logits": jnp.asarray(logits), "mlp": weights_as_dict(mlp)}
        got = batch_loss(params, sub.texel_blocks, sub.directions, sub.target, 0.0, width)
        assert float(got) == pytest.approx(float(expected), rel=1e-5)


def test_straight_through_quantization_matches_the_atlas_bytes() -> None:
    rng = np.random.default_rng(4)
    f = rng.random((50, 8)).astype(np.float32)
    f[:5, 0] = 0.0  # feature 0 of an opaque texel never quantizes to 0
    atlas = FeatureAtlas.from_float(f[None], np.ones((1, 50), bool))
    q = np.asarray(quantize_ste(f, 1.0))
    np.testing.assert_allclose(q, atlas.as_float()[0], atol=1e-7)
    np.testing.assert_array_equal(np.asarray(quantize_ste(f, 0.0)), f)


def test_reorder_permutation_is_mlp_reorder_hidden() -> None:
    mlp = MLPWeights.random(64, seed=9)
    p1, p2 = hidden_permutations(mlp)
    ours = permute_hidden(weights_as_dict(mlp), p1, p2)
    for k, v in weights_as_dict(reorder_hidden(mlp)).items():
        np.testing.assert_array_equal(ours[k], v)
