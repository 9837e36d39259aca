"""The reference renderer: a representation's pixels exactly as the browser viewer draws them.

As MobileNeRF's viewer draws (docs/facts.md § MobileNeRF's encoding): deferred,
nearest-sampled features, binary alpha discard, a 2× supersampled G-buffer averaged per
output pixel, the MLP evaluated once per output pixel at the chosen width, blended with a
white background by coverage. CPU, deterministic.

``SceneRenderer`` holds one variant's decoded parts (float atlas, alpha mask, MLP) so that
rendering many views costs only rasterization and shading.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from nerfhub.errors import InputError
from nerfhub.offline.data.camera import Camera
from nerfhub.offline.render.pixels import block_mean_directions
from nerfhub.offline.render.raster import Fragments, rasterize
from nerfhub.offline.render.shading import gather_block_features, shade_pixels, to_blocks
from nerfhub.offline.scene.atlas import FeatureAtlas
from nerfhub.offline.scene.mesh import Mesh
from nerfhub.offline.scene.mlp import MLPWeights
from nerfhub.offline.scene.representation import Representation

SUPERSAMPLE = 2  # the viewer's G-buffer is 2× the canvas on each side (MobileNeRF)


@dataclass(frozen=True)
class RenderResult:
    rgb: NDArray[np.float32]  # (H, W, 3) in [0, 1], white background
    coverage: NDArray[np.float32]  # (H, W) fraction of covered samples


class SceneRenderer:
    """Renders one variant (geometry, atlas at its bit depth, MLP at its width)."""

    def __init__(
        self, mesh: Mesh, atlas: FeatureAtlas, mlp: MLPWeights, *, supersample: int = SUPERSAMPLE
    ) -> None:
        if supersample < 1:
            raise InputError(f"supersample must be >= 1, got {supersample}")
        self.mesh = mesh
        self.mlp = mlp
        self.supersample = supersample
        self.atlas_flat = atlas.as_float().reshape(-1, 8)
        self.alpha = atlas.alpha

    @classmethod
    def for_variant(
        cls, rep: Representation, *, width: int | None = None, bits: int = 8
    ) -> SceneRenderer:
        """The renderer of ``rep`` at an MLP width (default: the widest) and bit depth."""
        width = rep.widths[-1] if width is None else width
        return cls(rep.mesh, rep.atlas_at(bits), rep.mlp.for_variant(width, bits))

    def fragments(self, camera: Camera) -> Fragments:
        """Pass 1: the visible texel of every G-buffer sample."""
        return rasterize(self.mesh, camera.scaled(self.supersample), self.alpha)

    def render(self, camera: Camera) -> RenderResult:
        s = self.supersample
        frags = self.fragments(camera)
        h, w = camera.height, camera.width
        blocks = to_blocks(np, frags.texel, s).reshape(h * w, s * s)
        hit = np.flatnonzero((blocks >= 0).any(axis=1))
        feats, cov = gather_block_features(np, self.atlas_flat, blocks[hit])
        dirs = block_mean_directions(camera, hit, blocks[hit], s)
        rgb = np.ones((h * w, 3), np.float32)
        rgb[hit] = shade_pixels(np, feats, dirs, cov.astype(np.float32), self.mlp)
        coverage = np.zeros(h * w, np.float32)
        coverage[hit] = cov
        return RenderResult(rgb=rgb.reshape(h, w, 3), coverage=coverage.reshape(h, w))


def render_view(
    rep: Representation, camera: Camera, *, width: int | None = None, bits: int = 8
) -> RenderResult:
    """One-shot convenience: render ``rep`` at (width, bits) from ``camera``."""
    return SceneRenderer.for_variant(rep, width=width, bits=bits).render(camera)
