"""The quality of an encoded variant, as profiling measures it (paper §3.3.2).

Quality is the PSNR of the variant's reference render against the *highest-quality render*
— the widest MLP, 8-bit features, the lossless (unquantized) mesh — on a handful of views
sampled from the training cameras (the paper's view sampling: 10 views are enough, Fig. 13).
PSNR and SSIM against the ground-truth images are recorded too when they are given.

What decides the decoded pixels is only ``(width, BD, QP, QT)``: PNG is lossless whatever
CF/CS/PNG-CL, and Draco's level does not change the decoded mesh (both proven in
``tests/offline/encode/test_encoders.py``). The evaluator exploits the structure further: pass 1
(rasterization, the costly part) depends on the mesh alone — ``(QP, QT)`` — and not on the
width or the bit depth (truncation keeps the binary opacity, ``atlas.truncate_bits``), so
the G-buffers of one ``(QP, QT)`` are computed once and shaded for every ``(width, BD)``.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

import numpy as np
from numpy.typing import NDArray

from nerfhub.errors import InputError
from nerfhub.offline.data.camera import Camera
from nerfhub.offline.render.metrics import psnr, ssim
from nerfhub.offline.render.pixels import block_mean_directions
from nerfhub.offline.render.raster import rasterize
from nerfhub.offline.render.reference import SUPERSAMPLE, SceneRenderer
from nerfhub.offline.render.shading import gather_block_features, shade_pixels, to_blocks
from nerfhub.offline.scene.mesh import Mesh
from nerfhub.offline.scene.representation import Representation

F32 = NDArray[np.float32]
T = TypeVar("T")
#: the paper's view sample (§3.3.2, Fig. 13)
DEFAULT_VIEWS = 10


@dataclass(frozen=True)
class QualityScore:
    """A variant's quality: vs the reference render, and vs ground truth when known.

    ``ssim`` is None when only the PSNRs were computed (``QualityEvaluator.score`` with
    ``with_ssim=False``: the search ranks by PSNR alone, SSIM is filled in for the variants
    that are kept)."""

    psnr_db: float
    ssim: float | None
    psnr_gt_db: float | None = None
    ssim_gt: float | None = None

    def to_json(self) -> dict[str, float | None]:
        return {
            "psnr_db": self.psnr_db,
            "ssim": self.ssim,
            "psnr_gt_db": self.psnr_gt_db,
            "ssim_gt": self.ssim_gt,
        }

    @classmethod
    def from_json(cls, obj: dict[str, float | None]) -> QualityScore:
        def opt(key: str) -> float | None:
            v = obj.get(key)
            return None if v is None else float(v)

        return cls(
            float(obj["psnr_db"] or 0.0),
            opt("ssim"),
            opt("psnr_gt_db"),
            opt("ssim_gt"),
        )


def sample_views(frames: Sequence[Camera], n: int = DEFAULT_VIEWS, seed: int = 0) -> list[int]:
    """``n`` distinct view indices drawn (seeded) from ``frames``, ascending (paper §3.3.2)."""
    if n < 1:
        raise InputError(f"profiling needs at least one view, got {n}")
    if not frames:
        raise InputError("the representation has no training cameras to profile with")
    n = min(n, len(frames))
    rng = np.random.default_rng([seed, 3])
    return sorted(int(i) for i in rng.choice(len(frames), size=n, replace=False))


def reference_images(rep: Representation, cameras: Sequence[Camera]) -> list[F32]:
    """The highest-quality renders: widest MLP, 8 bits, the lossless mesh (paper §3.3.2)."""
    renderer = SceneRenderer.for_variant(rep, width=rep.widths[-1], bits=8)
    return [renderer.render(cam).rgb for cam in cameras]


@dataclass(frozen=True)
class _GBuffer:
    """Pass 1 of one view: covered output pixels, their sample texels, mean directions."""

    hit: NDArray[np.int64]  # (P,) flat indices of output pixels with coverage
    blocks: NDArray[np.int32]  # (P, s²) texel of each G-buffer sample, -1 = empty
    dirs: F32  # (P, 3) the mean view direction of the covered samples


class QualityEvaluator:
    """Scores variants of ``rep`` on fixed cameras against fixed reference images.

    ``rep`` may be another model than the one the references were rendered from (the
    baseline is scored against the model's highest-quality render). G-buffers are kept for
    the ``cache_meshes`` most recently used ``(QP, QT)``; evaluate in ``(QP, QT)`` order to
    rasterize each mesh once.
    """

    def __init__(
        self,
        rep: Representation,
        cameras: Sequence[Camera],
        references: Sequence[F32],
        ground_truth: Sequence[F32] | None = None,
        *,
        cache_meshes: int = 8,
        gbuffer_dir: Path | None = None,
        threads: int = 2,
    ) -> None:
        if len(cameras) != len(references) or not cameras:
            raise InputError(
                f"{len(cameras)} cameras but {len(references)} reference images (need equal, > 0)"
            )
        if ground_truth is not None and len(ground_truth) != len(cameras):
            raise InputError(f"{len(ground_truth)} ground-truth images for {len(cameras)} cameras")
        self.rep = rep
        self.cameras = list(cameras)
        self.references = list(references)
        self.ground_truth = None if ground_truth is None else list(ground_truth)
        self._alpha = rep.atlas.alpha
        self._atlases: dict[int, F32] = {}
        self._gbuffers: OrderedDict[tuple[int, int] | None, list[_GBuffer]] = OrderedDict()
        self._cache_meshes = max(1, cache_meshes)
        self._gbuffer_dir = gbuffer_dir
        self._threads = max(1, threads)
        self.rasterizations = 0  # meshes rasterized so far (for tests and reports)

    # -- pass 1, cached per mesh ------------------------------------------------------------
    def _mesh(self, geometry: tuple[int, int] | None) -> tuple[Mesh, NDArray[np.int64] | None]:
        """The mesh a client decodes at ``(QP, QT)`` and, for implicit texels of patches
        larger than one texel, the trained texel each of its atlas's texels holds
        (``layout.client_geometry``; None: it samples the trained atlas itself)."""
        if geometry is None:
            return self.rep.mesh, None
        qp, qt = geometry
        if qt == 0 and self.rep.patch > 1:
            from nerfhub.offline.encode.layout import client_geometry

            atlas = self.rep.atlas
            return client_geometry(self.rep.mesh, atlas.width, atlas.height, self.rep.patch, qp)
        from nerfhub.offline.encode.encoders import quantized_mesh

        return quantized_mesh(self.rep.mesh, qp, qt), None

    def gbuffers(self, geometry: tuple[int, int] | None) -> list[_GBuffer]:
        """Pass 1 of every view for the mesh decoded at ``(QP, QT)`` (None: lossless)."""
        cached = self._gbuffers.get(geometry)
        if cached is not None:
            self._gbuffers.move_to_end(geometry)
            return cached
        out = self._load(geometry)
        if out is None:
            out = self._rasterize(*self._mesh(geometry))
            self._save(geometry, out)
        self._keep(geometry, out)
        return out

    def prepare(self, geometries: Sequence[tuple[int, int] | None], threads: int = 2) -> int:
        """Pass 1 of the ``geometries`` neither held nor on disk, their meshes decoded
        ``threads`` at a time (Draco's encode and decode release the GIL; the
        rasterizations stay one at a time, each already on numba's threads). The last
        ``cache_meshes`` stay in memory, every one on disk when there is a G-buffer folder.
        Returns how many were rasterized."""
        todo = [
            g
            for g in dict.fromkeys(geometries)
            if g not in self._gbuffers and not ((p := self._path(g)) is not None and p.exists())
        ]
        if len(todo) <= 1 or threads <= 1:
            for g in todo:
                self.gbuffers(g)
            return len(todo)
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=threads) as pool:
            for a in range(0, len(todo), threads):  # a few meshes in memory at a time
                chunk = todo[a : a + threads]
                for g, (mesh, sources) in zip(
                    chunk, list(pool.map(self._mesh, chunk)), strict=True
                ):
                    out = self._rasterize(mesh, sources)
                    self._save(g, out)
                    self._keep(g, out)
        return len(todo)

    def _keep(self, geometry: tuple[int, int] | None, gbuffers: list[_GBuffer]) -> None:
        self._gbuffers[geometry] = gbuffers
        self._gbuffers.move_to_end(geometry)
        while len(self._gbuffers) > self._cache_meshes:
            self._gbuffers.popitem(last=False)

    def _rasterize(self, mesh: Mesh, sources: NDArray[np.int64] | None = None) -> list[_GBuffer]:
        """Pass 1 of every view; with ``sources`` the mesh samples an atlas whose texel t
        is the trained texel ``sources[t]``, and the G-buffers name the trained texels."""
        s = SUPERSAMPLE
        alpha = self._alpha
        if sources is not None:
            flat = self._alpha.reshape(-1)
            alpha = np.where(sources >= 0, flat[np.maximum(sources, 0)], False).reshape(
                self._alpha.shape
            )
        out = []
        for cam in self.cameras:
            frags = rasterize(mesh, cam.scaled(s), alpha)
            texel = frags.texel
            if sources is not None:
                texel = np.where(texel >= 0, sources[np.maximum(texel, 0)], -1).astype(np.int32)
            blocks = to_blocks(np, texel, s).reshape(cam.height * cam.width, s * s)
            hit = np.flatnonzero((blocks >= 0).any(axis=1))
            b = blocks[hit].astype(np.int32)
            out.append(_GBuffer(hit, b, block_mean_directions(cam, hit, b, s)))
        self.rasterizations += 1
        return out

    # G-buffers on disk: the parallel width workers share pass 1, which depends on the
    # mesh alone (the folder is per representation and view sample, see offline/profile/memo.py)
    def _path(self, geometry: tuple[int, int] | None) -> Path | None:
        if self._gbuffer_dir is None:
            return None
        name = "lossless" if geometry is None else f"qp{geometry[0]}-qt{geometry[1]}"
        return self._gbuffer_dir / f"gbuffer-{name}.npz"

    def _load(self, geometry: tuple[int, int] | None) -> list[_GBuffer] | None:
        path = self._path(geometry)
        if path is None or not path.exists():
            return None
        try:
            with np.load(path) as z:
                return [
                    _GBuffer(z[f"hit{i}"], z[f"blocks{i}"], z[f"dirs{i}"])
                    for i in range(len(self.cameras))
                ]
        except (OSError, KeyError, ValueError):
            return None  # unreadable: rasterize again

    def _save(self, geometry: tuple[int, int] | None, gbuffers: list[_GBuffer]) -> None:
        path = self._path(geometry)
        if path is None:
            return
        import io

        from nerfhub.atomic import atomic_write_bytes

        arrays: dict[str, np.ndarray] = {}
        for i, g in enumerate(gbuffers):
            arrays[f"hit{i}"], arrays[f"blocks{i}"], arrays[f"dirs{i}"] = g.hit, g.blocks, g.dirs
        buf = io.BytesIO()
        np.savez(buf, allow_pickle=False, **arrays)
        atomic_write_bytes(path, buf.getvalue())

    # -- pass 2 --------------------------------------------------------------------------
    def _atlas(self, bits: int) -> F32:
        flat = self._atlases.get(bits)
        if flat is None:
            flat = self.rep.atlas_at(bits).as_float().reshape(-1, 8)
            self._atlases[bits] = flat
        return flat

    def _shader(
        self, width: int, bits: int, geometry: tuple[int, int] | None
    ) -> Callable[[int], F32]:
        """``view → image``: pass 2 of one view (its G-buffers fetched here, once)."""
        mlp = self.rep.mlp.for_variant(width, bits)
        atlas = self._atlas(bits)
        gbuffers = self.gbuffers(geometry)

        def shade(i: int) -> F32:
            cam, g = self.cameras[i], gbuffers[i]
            feats, cov = gather_block_features(np, atlas, g.blocks)
            rgb = np.ones((cam.height * cam.width, 3), np.float32)
            rgb[g.hit] = shade_pixels(np, feats, g.dirs, cov.astype(np.float32), mlp)
            return rgb.reshape(cam.height, cam.width, 3)

        return shade

    def _per_view(self, fn: Callable[[int], T]) -> list[T]:
        """``fn`` of every view index, ``threads`` views at a time, in view order. Pass 2
        is numpy gathers, reductions and one-thread BLAS products, which release the GIL,
        so views in threads give the same PSNRs to the bit in less time."""
        views = range(len(self.cameras))
        if self._threads <= 1 or len(views) <= 1:
            return [fn(i) for i in views]
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=min(self._threads, len(views))) as pool:
            return list(pool.map(fn, views))

    def images(self, width: int, bits: int, geometry: tuple[int, int] | None) -> list[F32]:
        """The variant's renders of every view (what ``nerfhub render`` would write)."""
        return self._per_view(self._shader(width, bits, geometry))

    def score(
        self,
        width: int,
        bits: int,
        geometry: tuple[int, int] | None,
        *,
        with_ssim: bool = True,
    ) -> QualityScore:
        """Mean PSNR/SSIM over the views vs the references (and vs ground truth).

        ``with_ssim=False`` leaves both SSIMs None: SSIM's five Gaussian-filtered maps per
        image pair are most of a quality score's time, and NSGA-II ranks by PSNR only
        (paper §3.3.2)."""
        shade = self._shader(width, bits, geometry)
        gt = self.ground_truth

        def metrics(i: int) -> tuple[float, float | None, float | None, float | None]:
            img, ref = shade(i), self.references[i]
            return (
                psnr(img, ref),
                ssim(img, ref) if with_ssim else None,
                None if gt is None else psnr(img, gt[i]),
                ssim(img, gt[i]) if with_ssim and gt is not None else None,
            )

        rows = self._per_view(metrics)

        def mean(j: int) -> float | None:
            values = [r[j] for r in rows]
            return None if None in values else float(np.mean([float(v or 0.0) for v in values]))

        return QualityScore(float(np.mean([r[0] for r in rows])), mean(1), mean(2), mean(3))
