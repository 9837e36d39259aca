"""Deferred shading of rasterized samples, written once for numpy and JAX.

MobileNeRF's viewer (docs/facts.md) renders in two passes: pass 1 writes, per sample of a 2×
supersampled G-buffer, the view direction with a coverage flag and the two feature
texels (zero where nothing was drawn); pass 2 reads that buffer with linear filtering at
each output pixel's centre — exactly the mean of its s×s samples — evaluates the MLP on
the averaged 8 features + averaged direction, and blends the result with the white
background by the averaged coverage::

    rgb = sigmoid(MLP([mean(f), mean(d)])) · cov + (1 − cov)

These functions take the array module ``xp`` (``numpy`` or ``jax.numpy``) so the reference
renderer and training share one definition; with JAX, gradients flow into the atlas
features and the MLP weights.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import ModuleType
from typing import Any

from nerfhub.offline.scene.mlp import MLPWeights, mlp_forward


def gather_block_features(xp: ModuleType, atlas_flat: Any, texel_blocks: Any) -> tuple[Any, Any]:
    """Mean features and coverage of each pixel's samples.

    Args:
        atlas_flat: (T, 8) texel features in [0, 1] (``FeatureAtlas.as_float`` flattened).
        texel_blocks: (N, S) int texel index per sample of each pixel, −1 where empty.

    Returns:
        features (N, 8): the sample mean with empty samples counted as 0 (linear filtering
        of a zero-cleared G-buffer); coverage (N,): the fraction of covered samples.
    """
    covered = texel_blocks >= 0
    safe = xp.where(covered, texel_blocks, 0)
    feats = atlas_flat[safe] * covered[..., None]
    return feats.mean(axis=-2), covered.mean(axis=-1)


def block_directions(xp: ModuleType, dir_blocks: Any, texel_blocks: Any) -> Any:
    """Mean view direction per pixel over its samples, empty samples counted as 0."""
    covered = (texel_blocks >= 0)[..., None]
    return (dir_blocks * covered).mean(axis=-2)


def shade_pixels(
    xp: ModuleType,
    features: Any,
    directions: Any,
    coverage: Any,
    params: MLPWeights | Mapping[str, Any],
    background: float = 1.0,
) -> Any:
    """MLP colour blended with the background by coverage, (N, 3)."""
    x = xp.concatenate([features, directions], axis=-1)
    rgb = mlp_forward(xp, params, x)
    cov = coverage[..., None]
    return rgb * cov + background * (1.0 - cov)


def to_blocks(xp: ModuleType, samples: Any, s: int) -> Any:
    """(H·s, W·s, ...) sample grid → (H, W, s·s, ...) blocks of each output pixel."""
    hs, ws = samples.shape[0], samples.shape[1]
    h, w = hs // s, ws // s
    rest = samples.shape[2:]
    blocks = samples.reshape((h, s, w, s, *rest))
    blocks = xp.moveaxis(blocks, 2, 1)  # (h, w, s, s, ...)
    return blocks.reshape((h, w, s * s, *rest))
