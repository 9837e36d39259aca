"""Precomputed training pixels: what the fixed rasterization feeds the shader, per pixel.

Training the atlas features and the colour MLP (paper §3.1, §4) happens *through* the
reference renderer's image formation (docs/formats.md, "The reference renderer"): the
geometry and the binary alpha are fixed at this stage, so pass 1 (rasterization) is the same
for every training step. We run it once per training view and keep, for each output pixel,
the texel index of each of its ``s × s`` G-buffer samples and its filtered view direction;
pass 2 (``offline/render/shading.py``) is then a differentiable function of the features and the
MLP alone.

Only pixels with at least one covered sample are kept. A pixel with no coverage renders pure
white whatever the parameters are (``rgb = … · 0 + 1``), so it carries no gradient; its error
against the ground truth is fixed by the geometry and is reported as ``background_error``
(the surface stage can't reduce it).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from nerfhub.errors import InputError
from nerfhub.offline.data.camera import Camera
from nerfhub.offline.render.metrics import PSNR_CEILING_DB
from nerfhub.offline.render.raster import rasterize
from nerfhub.offline.render.shading import gather_block_features, shade_pixels, to_blocks
from nerfhub.offline.scene.mesh import Mesh
from nerfhub.offline.scene.mlp import N_FEATURES, MLPWeights

#: Pixels shaded per chunk by ``render_pixels`` (bounds its temporary memory).
RENDER_CHUNK = 1 << 18


@dataclass(frozen=True)
class PixelSet:
    """Training pixels of a set of views, each as the shader sees it.

    Fields (P pixels, S = supersample² samples per pixel):

    * ``texel_blocks`` int32 (P, S): texel index of each sample (order of
      ``shading.to_blocks``), −1 where nothing was drawn;
    * ``directions`` float32 (P, 3): the filtered view direction, the mean over the samples
      of the unit view direction times coverage (empty samples count 0), exactly what the
      reference renderer feeds the MLP;
    * ``target`` float32 (P, 3): ground-truth RGB composited on white;
    * ``view`` int32 (P,): index of the source view; ``pixel`` int32 (P,): the pixel's flat
      index ``row · W + col`` in that view;
    * ``n_background``: pixels of the source views dropped for having no coverage;
      ``background_error``: their MSE against white (0 when none) — error the surface stage
      cannot change. A ``subset`` keeps the source views' values.
    """

    texel_blocks: NDArray[np.int32]
    directions: NDArray[np.float32]
    target: NDArray[np.float32]
    view: NDArray[np.int32]
    pixel: NDArray[np.int32]
    n_background: int = 0
    background_error: float = 0.0

    def __post_init__(self) -> None:
        blocks = np.ascontiguousarray(self.texel_blocks, dtype=np.int32)
        if blocks.ndim != 2 or blocks.shape[1] < 1:
            raise InputError(f"texel_blocks must be (P, S), got shape {blocks.shape}")
        p = blocks.shape[0]
        arrays = {
            "texel_blocks": blocks,
            "directions": np.ascontiguousarray(self.directions, dtype=np.float32),
            "target": np.ascontiguousarray(self.target, dtype=np.float32),
            "view": np.ascontiguousarray(self.view, dtype=np.int32),
            "pixel": np.ascontiguousarray(self.pixel, dtype=np.int32),
        }
        shapes = {"directions": (p, 3), "target": (p, 3), "view": (p,), "pixel": (p,)}
        for name, shape in shapes.items():
            if arrays[name].shape != shape:
                raise InputError(f"PixelSet {name} has shape {arrays[name].shape}, want {shape}")
        for name, a in arrays.items():
            a.setflags(write=False)
            object.__setattr__(self, name, a)

    @property
    def n_pixels(self) -> int:
        return int(self.texel_blocks.shape[0])

    @property
    def samples_per_pixel(self) -> int:
        return int(self.texel_blocks.shape[1])

    def subset(self, indices: NDArray[np.integer] | slice) -> PixelSet:
        """The pixels at ``indices`` (any numpy index: ints, a bool mask or a slice)."""
        return PixelSet(
            texel_blocks=self.texel_blocks[indices],
            directions=self.directions[indices],
            target=self.target[indices],
            view=self.view[indices],
            pixel=self.pixel[indices],
            n_background=self.n_background,
            background_error=self.background_error,
        )


def block_mean_directions(
    camera: Camera,
    pixel_indices: NDArray[np.integer],
    texel_blocks: NDArray[np.integer],
    supersample: int,
) -> NDArray[np.float32]:
    """Mean unit view direction over each pixel's covered samples, empty samples as 0.

    Args:
        camera: the output (canvas-resolution) camera.
        pixel_indices: (N,) flat pixel indices ``row · W + col``.
        texel_blocks: (N, S) texel per sample (−1 empty), S = supersample².
        supersample: samples per pixel side.

    The sample ``(sy, sx)`` of pixel ``(row, col)`` is the G-buffer centre
    ``((col·s + sx + 0.5)/s, (row·s + sy + 0.5)/s)`` in canvas pixels; directions are
    computed in float64, rounded to float32, then averaged. The reference renderer calls
    this very function, so training and rendering see identical bits.
    """
    s = int(supersample)
    row, col = np.divmod(np.asarray(pixel_indices), camera.width)
    sub = np.arange(s, dtype=np.float64)
    sy, sx = np.meshgrid(sub, sub, indexing="ij")  # sample order matches to_blocks
    xs = (col[:, None] * s + sx.reshape(1, -1) + 0.5) / s
    ys = (row[:, None] * s + sy.reshape(1, -1) + 0.5) / s
    dirs = camera.directions_at(xs, ys).astype(np.float32)  # (N, s*s, 3)
    covered = (np.asarray(texel_blocks) >= 0)[..., None]
    return (dirs * covered).mean(axis=1)


def build_pixel_set(
    mesh: Mesh,
    alpha: NDArray[np.bool_],
    cameras: Sequence[Camera],
    images: Sequence[NDArray[np.floating]],
    supersample: int = 2,
    keep_background: bool = False,
) -> PixelSet:
    """Rasterize every view once and keep what pass 2 needs of each pixel.

    Args:
        mesh: the fixed geometry with its UVs.
        alpha: (H_atlas, W_atlas) binary opacity of the atlas (transparent texels are
            discarded by the rasterizer and never appear in ``texel_blocks``).
        cameras: one camera per view at the output resolution.
        images: (H, W, 3) ground truth per view, composited on white, in [0, 1].
        supersample: G-buffer samples per pixel side (the viewer's is 2).
        keep_background: also keep pixels without coverage (their ``texel_blocks`` are all
            −1; they render white and carry no gradient). They are then not counted in
            ``n_background`` / ``background_error``.
    """
    if supersample < 1:
        raise InputError(f"supersample must be >= 1, got {supersample}")
    if len(cameras) != len(images):
        raise InputError(f"{len(cameras)} cameras but {len(images)} images")
    alpha = np.asarray(alpha)
    if alpha.ndim != 2:
        raise InputError(f"alpha must be an (H, W) mask, got shape {alpha.shape}")
    s = int(supersample)
    parts: list[tuple[NDArray, ...]] = []
    bg_sq, bg_n = 0.0, 0
    for v, (cam, image) in enumerate(zip(cameras, images, strict=True)):
        img = np.asarray(image, dtype=np.float32)
        if img.shape != (cam.height, cam.width, 3):
            raise InputError(
                f"view {v}: image shape {img.shape} does not match the camera "
                f"({cam.height}, {cam.width}, 3)"
            )
        if not np.all(np.isfinite(img)):
            raise InputError(f"view {v}: image contains NaN or infinite values")
        frags = rasterize(mesh, cam.scaled(s), alpha)
        blocks = to_blocks(np, frags.texel, s).reshape(cam.height * cam.width, s * s)
        flat = img.reshape(-1, 3)
        hit = (blocks >= 0).any(axis=1)
        if not keep_background:
            miss = flat[~hit].astype(np.float64)
            bg_sq += float(((miss - 1.0) ** 2).sum())
            bg_n += int(miss.shape[0])
            keep = np.flatnonzero(hit)
        else:
            keep = np.arange(blocks.shape[0])
        kept = blocks[keep]
        parts.append(
            (
                kept,
                block_mean_directions(cam, keep, kept, s),
                flat[keep],
                np.full(keep.shape[0], v, np.int32),
                keep.astype(np.int32),
            )
        )
    if parts:
        cols = [np.concatenate(c) for c in zip(*parts, strict=True)]
    else:
        cols = [np.zeros((0, s * s), np.int32), np.zeros((0, 3)), np.zeros((0, 3))]
        cols += [np.zeros(0, np.int32), np.zeros(0, np.int32)]
    return PixelSet(
        texel_blocks=cols[0],
        directions=cols[1],
        target=cols[2],
        view=cols[3],
        pixel=cols[4],
        n_background=bg_n,
        background_error=bg_sq / (3 * bg_n) if bg_n else 0.0,
    )


def render_pixels(
    pixels: PixelSet, features: NDArray[np.floating], mlp: MLPWeights
) -> NDArray[np.float32]:
    """The reference renderer's colour of every pixel of the set, (P, 3) float32.

    ``features`` (T, 8) in [0, 1] is the flat atlas (``FeatureAtlas.as_float`` reshaped,
    or a float training state). Identical to ``SceneRenderer.render`` on those pixels.
    """
    table = np.asarray(features, dtype=np.float32)
    if table.ndim != 2 or table.shape[1] != N_FEATURES:
        raise InputError(f"features must be (T, {N_FEATURES}), got shape {table.shape}")
    if pixels.n_pixels:
        check_texel_range(pixels, table.shape[0])
    out = np.ones((pixels.n_pixels, 3), np.float32)
    for a in range(0, pixels.n_pixels, RENDER_CHUNK):
        blocks = pixels.texel_blocks[a : a + RENDER_CHUNK]
        feats, cov = gather_block_features(np, table, blocks)
        dirs = pixels.directions[a : a + RENDER_CHUNK]
        out[a : a + RENDER_CHUNK] = shade_pixels(np, feats, dirs, cov.astype(np.float32), mlp)
    return out


def check_texel_range(pixels: PixelSet, n_texels: int) -> None:
    """Typed errors for a pixel set that can't train an atlas of ``n_texels`` texels."""
    if n_texels < 1:
        raise InputError(f"n_texels must be >= 1, got {n_texels}")
    if pixels.n_pixels == 0:
        raise InputError("the pixel set is empty: no training view sees the surface")
    top = int(pixels.texel_blocks.max())
    if top >= n_texels:
        raise InputError(f"pixels reference texel {top}, but the atlas has {n_texels}")


def pixel_psnr(prediction: NDArray[np.floating], target: NDArray[np.floating]) -> float:
    """PSNR (dB, data range 1) over all pixels of a set together, capped like metrics.psnr."""
    err = float(np.mean((np.asarray(prediction, np.float64) - np.asarray(target)) ** 2))
    return psnr_from_mse(err)


def psnr_from_mse(mse: float) -> float:
    """``−10 log10(mse)`` with the ``metrics.PSNR_CEILING_DB`` cap (NaN stays NaN)."""
    if mse != mse:  # NaN
        return float("nan")
    return float(-10.0 * np.log10(max(mse, 10.0 ** (-PSNR_CEILING_DB / 10.0))))
