"""The 8-channel feature atlas: two RGBA8 images with binary alpha folded into feature 0.

MobileNeRF's encoding (docs/facts.md): features are quantized as ``round(sigmoid(f)·255)``; opacity
is binary and folded into feature 0 as ``feat0 = clip(feat0, 1, 255)·alpha``, so a texel is
transparent exactly when its feature 0 is 0. ``feat0`` holds features 0-3, ``feat1``
features 4-7. Texel ``(row r, col c)`` covers UV ``[c/W, (c+1)/W) × (1-(r+1)/H, 1-r/H]``:
row 0 is the top of the image and ``v = 1`` (the convention of three.js' ``flipY``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from nerfhub.errors import InputError

U8 = NDArray[np.uint8]


@dataclass(frozen=True)
class FeatureAtlas:
    """Two (H, W, 4) uint8 textures; ``feat0[..., 0] == 0`` marks transparent texels."""

    feat0: U8
    feat1: U8

    def __post_init__(self) -> None:
        for name in ("feat0", "feat1"):
            a = np.asarray(getattr(self, name))
            if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] != 4:
                raise InputError(
                    f"{name} must be an (H, W, 4) uint8 image, got {a.dtype} {a.shape}"
                )
            a = np.ascontiguousarray(a)
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        if self.feat0.shape != self.feat1.shape:
            raise InputError(
                f"feat0 {self.feat0.shape} and feat1 {self.feat1.shape} differ in size"
            )

    @property
    def height(self) -> int:
        return int(self.feat0.shape[0])

    @property
    def width(self) -> int:
        return int(self.feat0.shape[1])

    @property
    def alpha(self) -> NDArray[np.bool_]:
        """Binary opacity per texel, (H, W)."""
        return self.feat0[..., 0] > 0

    def as_float(self) -> NDArray[np.float32]:
        """All 8 features in [0, 1], (H, W, 8) — what the shader reads from the textures."""
        return np.concatenate([self.feat0, self.feat1], axis=-1).astype(np.float32) / 255.0

    @classmethod
    def from_float(cls, features: NDArray[np.floating], alpha: NDArray[np.bool_]) -> FeatureAtlas:
        """Quantize features in [0, 1] (after the sigmoid) and fold in the binary alpha."""
        f = np.asarray(features, dtype=np.float64)
        if f.ndim != 3 or f.shape[2] != 8:
            raise InputError(f"features must be (H, W, 8), got {f.shape}")
        if np.asarray(alpha).shape != f.shape[:2]:
            raise InputError(f"alpha {np.asarray(alpha).shape} does not match features {f.shape}")
        q = np.round(np.clip(f, 0.0, 1.0) * 255.0).astype(np.uint8)
        opaque = np.asarray(alpha, dtype=bool)
        q[..., 0] = np.where(opaque, np.clip(q[..., 0], 1, 255), 0)
        return cls(feat0=q[..., :4].copy(), feat1=q[..., 4:].copy())


def bit_mask(bits: int) -> int:
    """The byte mask keeping the top ``bits`` bits (``(0xFF << (8−d)) & 0xFF``, docs/facts.md)."""
    if not 1 <= bits <= 8:
        raise InputError(f"bit depth must be 1..8, got {bits}")
    return (0xFF << (8 - bits)) & 0xFF


def truncate_bits(atlas: FeatureAtlas, bits: int) -> FeatureAtlas:
    """Keep the top ``bits`` bits of every feature byte (paper §3.1.2, Fig. 6).

    Opacity survives truncation: an opaque texel whose feature 0 would truncate to 0 gets
    the smallest non-zero level ``2^(8−bits)`` instead, so the binary alpha is unchanged.
    (Plain truncation, as in the authors' prototype, would punch holes where feature 0 is
    small.)
    """
    mask = np.uint8(bit_mask(bits))
    f0 = atlas.feat0 & mask
    f1 = atlas.feat1 & mask
    lowest = np.uint8(1 << (8 - bits))
    f0[..., 0] = np.where(atlas.alpha & (f0[..., 0] == 0), lowest, f0[..., 0])
    return FeatureAtlas(feat0=f0, feat1=f1)
