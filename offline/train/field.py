"""Stage 1 of training: a dense-grid radiance field that gives the scene's geometry.

Our CPU-feasible stand-in for MobileNeRF's continuous-opacity stage (paper §4; docs/
training.md says why): a density grid and an RGB grid (DVGO-style, post-activation
trilinear interpolation: ``σ = softplus(interp(raw) + shift)``), volume-rendered over a
white background and fitted to the training images with Adam. Only its geometry is kept:
marching cubes turns the density into the mesh (``offline/train/surface.py``), and the RGB grid
seeds the texel features.

Speed on a CPU comes from not sampling empty space: samples are packed per ray to the
occupied cells of an occupancy grid (the training masks' visual hull for synthetic scenes
at the start, then the field's own density), coarse-to-fine (a coarse grid first, then
trilinear upsampling to the final resolution).

This module holds the stage's settings (``FieldConfig``), its result (``FieldResult``) and
its loop (``train_field``: phases, occupancy refreshes, checkpoints). The parts it runs
live beside it: the rays and their packed samples (``rays.py``), the masks' visual hull
(``hull.py``), the differentiable render and Adam step (``volume.py``), the active set of
lazy Adam (``active_set.py``); a trained field's render of views is ``field_views.py``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from nerfhub.errors import InputError
from nerfhub.offline.data.camera import Camera
from nerfhub.offline.train.active_set import ActiveSet
from nerfhub.offline.train.checkpoint import Checkpointer, TrainingDiverged
from nerfhub.offline.train.hull import hull_at
from nerfhub.offline.train.rays import RaySet, pack_samples
from nerfhub.offline.train.space import SceneSpace
from nerfhub.offline.train.volume import make_step

F32 = NDArray[np.float32]


@dataclass(frozen=True)
class FieldConfig:
    """Stage-1 grid field. Every field is overridable from the CLI (``--field.NAME``)."""

    #: grid nodes per side in the coarse phase
    coarse_resolution: int = 48
    #: grid nodes per side in the fine phase (the density marching cubes runs on)
    resolution: int = 128
    #: optimizer steps of each phase
    coarse_steps: int = 300
    fine_steps: int = 1500
    #: rays per step
    batch_rays: int = 4096
    #: sample spacing along rays, in voxels of the current grid
    step_voxels: float = 0.5
    lr: float = 0.1
    #: final learning rate as a fraction of ``lr`` (exponential decay per phase)
    lr_final: float = 0.1
    #: softplus shift: initial density is softplus(shift), i.e. nearly empty
    density_shift: float = -6.0
    #: total-variation weight on the density grid (smooth, floater-free geometry)
    tv_weight: float = 1e-5
    #: a cell is occupied when its alpha over one sample step exceeds this
    occupancy_alpha: float = 1e-3
    #: refresh the occupancy grid every this many steps
    occupancy_every: int = 100
    seed: int = 0
    checkpoint_every: int = 200
    #: weight of the mean binary entropy of every sample's opacity at the fine resolution
    #: (the fine and binarized phases; 0 = off): pushes the density towards empty or
    #: opaque cells, a surface rather than the semi-transparent shells a volume-rendered
    #: grid settles into, before marching cubes
    opacity_entropy_weight: float = 0.0
    #: weight of the squared error between each ray's accumulated opacity and its target
    #: (``train_field``'s ``opacity``: a synthetic scene's mask alpha, 1 for a photograph),
    #: every phase; 0 = off. Composited over white, a light surface can be explained by a
    #: darker, half-transparent one, which a mesh with binary alpha cannot show
    mask_weight: float = 0.0
    #: steps of the binarized phase after the fine one (MobileNeRF's stage 2, our way): the
    #: opacity of every sample is thresholded with a straight-through estimator, so the field
    #: must explain the images with hard surfaces — the ones the mesh will have — and its
    #: colour grid learns the colour *at* the surface that seeds the texels (0 = off)
    binary_steps: int = 0
    #: the per-voxel opacity the binarized phase thresholds at (and the mesh's iso level)
    binary_alpha: float = 0.5

    def validate(self) -> FieldConfig:
        if not 8 <= self.coarse_resolution <= self.resolution <= 1024:
            raise InputError("field resolutions need 8 <= coarse_resolution <= resolution <= 1024")
        for name in ("batch_rays", "checkpoint_every", "occupancy_every"):
            if getattr(self, name) < 1:
                raise InputError(f"field.{name} must be >= 1")
        if self.coarse_steps < 0 or self.fine_steps < 0 or self.binary_steps < 0:
            raise InputError("field step counts must be >= 0")
        if self.opacity_entropy_weight < 0:
            raise InputError(
                f"field.opacity_entropy_weight must be >= 0, got {self.opacity_entropy_weight}"
            )
        if self.tv_weight < 0:
            raise InputError(f"field.tv_weight must be >= 0, got {self.tv_weight}")
        if self.mask_weight < 0:
            raise InputError(f"field.mask_weight must be >= 0, got {self.mask_weight}")
        if not 0.0 < self.binary_alpha < 1.0:
            raise InputError(f"field.binary_alpha must be in (0, 1), got {self.binary_alpha}")
        if not 0 < self.step_voxels <= 4 or self.lr <= 0:
            raise InputError("field.step_voxels must be in (0, 4] and field.lr > 0")
        return self


@dataclass(frozen=True)
class FieldResult:
    density: F32  # (R, R, R) σ at the grid nodes, in 1 / space units
    color: F32  # (R, R, R, 3) RGB in [0, 1]
    space: SceneSpace
    history: list[dict[str, Any]] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def resolution(self) -> int:
        return int(self.density.shape[0])

    @property
    def voxel(self) -> float:
        """Node spacing in space units (the largest side)."""
        return float(max(h - lo for lo, h in zip(self.space.lo, self.space.hi, strict=True))) / (
            self.resolution - 1
        )

    def log_density(self) -> F32:
        """The grid the field interpolates, (R, R, R): softplus⁻¹(σ · voxel), its density
        before the activation (the shift included), monotone in σ.

        Training interpolates this grid and applies softplus after (post-activation, as
        DVGO), so a surface in a cell sits where *this* crosses the level: between nodes
        of s = -10 and s = 5, opacity 0.5 per voxel (s = 0) lies 2/3 of the way, where
        σ itself, interpolated linearly, crosses it at 1/7 — half a voxel off. Marching
        cubes and every render of the field use this grid: interpolating σ and RGB
        themselves renders a different, worse field than the one trained."""
        x = np.maximum(self.density.astype(np.float64) * self.voxel, 1e-30)
        return (x + np.log(-np.expm1(-x))).astype(np.float32)  # softplus⁻¹, overflow-free

    def color_logits(self) -> F32:
        """The colour grid before its sigmoid, (R, R, R, 3): what training interpolates."""
        c = np.clip(self.color.astype(np.float64), 1e-6, 1.0 - 1e-6)
        return np.log(c / (1.0 - c)).astype(np.float32)

    def surface_level(self, alpha: float = 0.5) -> float:
        """The ``log_density`` at which one voxel of material is ``alpha`` opaque (the iso
        level): softplus(s) = −ln(1 − α) gives s = logit(α)."""
        if not 0.0 < alpha < 1.0:
            raise InputError(f"surface opacity must be in (0, 1), got {alpha}")
        return math.log(alpha / (1.0 - alpha))


def train_field(
    space: SceneSpace,
    cameras: list[Camera],
    images: list[F32],
    config: FieldConfig,
    *,
    alphas: list[F32] | None = None,
    opacity: list[F32] | None = None,
    progress: Callable[[int, int, dict[str, Any]], None] | None = None,
    checkpointer: Checkpointer | None = None,
) -> FieldResult:
    """Fit the grid field to posed images (paper §4 stage "continuous training", our way).

    ``alphas`` (synthetic scenes' masks) seed the occupancy with the visual hull;
    ``opacity`` (per image, (H, W)) is what each ray's accumulated opacity is trained
    towards with ``config.mask_weight``: the masks of a synthetic scene, all ones for a
    photograph (something opaque is behind every pixel); None leaves opacity to the colours.
    """
    config.validate()
    t_start = time.perf_counter()
    with_masks = opacity is not None and config.mask_weight > 0.0
    rays = RaySet.build(space, cameras, images, opacity if with_masks else None)
    if not np.any(rays.t1 > rays.t0):
        raise InputError("no training ray crosses the scene bounds: check the poses and bounds")
    # the sample opacity equal to a per-voxel opacity of binary_alpha (samples are
    # step_voxels apart): the threshold of the binarized phase
    hard = 1.0 - (1.0 - config.binary_alpha) ** config.step_voxels
    phases = [
        (config.coarse_resolution, config.coarse_steps, 0.0),
        (config.resolution, config.fine_steps, 0.0),
        (config.resolution, config.binary_steps, hard),
    ]
    total = config.coarse_steps + config.fine_steps + config.binary_steps
    extent = float(max(h - lo for lo, h in zip(space.lo, space.hi, strict=True)))

    saved = checkpointer.load() if checkpointer is not None else None
    done = 0
    grid_np: NDArray[np.float32] | None = None
    occ: NDArray[np.bool_] | None = None
    opt_leaves: list[np.ndarray] | None = None
    history: list[dict[str, Any]] = []
    if saved is not None:
        done, st, _ = saved
        grid_np, occ, opt_leaves, history = st["grid"], st["occ"], st["opt"], list(st["history"])

    first = 0
    for res, steps, hard_alpha in phases:
        last = first + steps
        if done >= last:  # finished before the checkpoint we resumed from
            first = last
            continue
        step_len = config.step_voxels * extent / (res - 1)
        if grid_np is None:
            grid_np = np.zeros((res**3, 4), np.float32)
        elif grid_np.shape[0] != res**3:  # coarse -> fine: fresh optimizer and occupancy
            grid_np = _refine(
                grid_np, round(grid_np.shape[0] ** (1 / 3)), res, config.density_shift
            )
            opt_leaves, occ = None, None
        if opt_leaves is not None:  # Adam's (count, mu, nu), dense, as checkpoints hold them
            count, mu, nu = int(opt_leaves[0]), opt_leaves[1].copy(), opt_leaves[2].copy()
        else:
            count, mu, nu = 0, np.zeros_like(grid_np), np.zeros_like(grid_np)
        grid_np = np.array(grid_np, np.float32)  # writable: the active rows sync into it
        # the opacity entropy acts on the fine grid only (fine and binarized phases)
        entropy = config.opacity_entropy_weight if res == config.resolution else 0.0
        train_step = make_step(
            res,
            config.density_shift,
            config.tv_weight,
            hard_alpha,
            entropy,
            config.mask_weight if with_masks else 0.0,
        )
        hull = None if alphas is None else hull_at(space, res, cameras, alphas)
        if occ is None:
            occ = _occupancy(grid_np, res, config, hull)
        active = ActiveSet(grid_np, mu, nu, count, occ)
        vals, opt_state = active.device_state()

        def make_batch(i: int, occ: NDArray[np.bool_], step_len: float = step_len) -> Any:
            rng = np.random.default_rng([config.seed, i])
            idx = rng.integers(0, len(rays), config.batch_rays)
            return pack_samples(rays, idx, occ, space, step_len, rng, config.step_voxels)

        def refresh(i: int, first: int = first) -> bool:
            return (i - first) % config.occupancy_every == 0 and i > first

        # the host packs step i+1's samples while the device runs step i (never across an
        # occupancy refresh, so every batch is the one a serial run would draw)
        with ThreadPoolExecutor(max_workers=1) as pool:
            pending: tuple[int, Future[Any]] | None = None
            for i in range(max(done, first), last):
                if refresh(i):
                    active.sync(vals, opt_state)
                    occ = _occupancy(grid_np, res, config, hull)
                    active = ActiveSet(grid_np, active.mu, active.nu, active.count, occ)
                    vals, opt_state = active.device_state()
                if pending is not None and pending[0] == i:
                    batch = pending[1].result()
                else:
                    batch = make_batch(i, occ)
                nxt = i + 1
                pending = (
                    (nxt, pool.submit(make_batch, nxt, occ))
                    if nxt < last and not refresh(nxt)
                    else None
                )
                lr = config.lr * config.lr_final ** ((i - first) / max(steps, 1))
                vals, opt_state, mse = train_step(
                    vals, opt_state, batch, active.act, np.float32(lr)
                )
                mse_f = float(mse)
                if not math.isfinite(mse_f):
                    raise TrainingDiverged(
                        f"field training diverged at step {i + 1} (loss {mse_f}); the last good "
                        f"checkpoint is kept",
                        i + 1,
                    )
                info = {
                    "step": i + 1,
                    "res": res,
                    "loss": mse_f,
                    "psnr": -10 * math.log10(max(mse_f, 1e-10)),
                    "samples": int(batch["delta"].shape[0]),
                    "active": len(active.slots),
                }
                if (i + 1) % 50 == 0 or i + 1 == last:
                    history.append(info)
                if progress is not None:
                    progress(i + 1, total, info)
                if checkpointer is not None and (
                    (i + 1) % config.checkpoint_every == 0 or i + 1 == last
                ):
                    active.sync(vals, opt_state)
                    checkpointer.save(
                        i + 1,
                        {
                            "grid": grid_np,
                            "occ": occ,
                            "opt": [np.asarray(active.count, np.int32), active.mu, active.nu],
                            "history": history,
                        },
                    )
        active.sync(vals, opt_state)
        opt_leaves = [np.asarray(active.count, np.int32), active.mu, active.nu]
        done = first = last

    if grid_np is None:
        raise InputError("field training ran no phase (both step counts are 0?)")
    res = config.resolution
    if grid_np.shape[0] != res**3:
        grid_np = _upsample(grid_np, round(grid_np.shape[0] ** (1 / 3)), res)
    voxel = extent / (res - 1)
    density = _sigma_grid(grid_np, res, config.density_shift) / np.float32(voxel)
    color = (1.0 / (1.0 + np.exp(-grid_np[:, 1:]))).reshape(res, res, res, 3).astype(np.float32)
    return FieldResult(density, color, space, history, time.perf_counter() - t_start)


def _upsample(grid: NDArray[np.float32], res_from: int, res_to: int) -> NDArray[np.float32]:
    from scipy.ndimage import map_coordinates

    g = np.linspace(0.0, res_from - 1.0, res_to)
    coords = np.stack(np.meshgrid(g, g, g, indexing="ij"))
    chans = [
        map_coordinates(grid[:, c].reshape((res_from,) * 3), coords, order=1, mode="nearest")
        for c in range(grid.shape[1])
    ]
    return np.stack([c.reshape(-1) for c in chans], 1).astype(np.float32)


def _refine(
    grid: NDArray[np.float32], res_from: int, res_to: int, shift: float
) -> NDArray[np.float32]:
    """Trilinear upsampling, with per-voxel density rescaled to the smaller voxels."""
    fine = _upsample(grid, res_from, res_to)
    ratio = (res_from - 1) / (res_to - 1)
    sigma = np.logaddexp(0.0, fine[:, 0].astype(np.float64) + shift) * ratio
    fine[:, 0] = (np.log(np.expm1(np.maximum(sigma, 1e-12))) - shift).astype(np.float32)
    return fine


def _sigma_grid(grid: NDArray[np.float32], res: int, shift: float) -> NDArray[np.float32]:
    raw = grid[:, 0].reshape(res, res, res).astype(np.float64) + shift
    return np.logaddexp(0.0, raw).astype(np.float32)


def _occupancy(
    grid: NDArray[np.float32],
    res: int,
    config: FieldConfig,
    hull: NDArray[np.bool_] | None,
) -> NDArray[np.bool_]:
    """Cells that may hold matter: the density's (dilated), within the masks' hull."""
    from scipy.ndimage import maximum_filter

    sigma = _sigma_grid(grid, res, config.density_shift)
    occ = (1.0 - np.exp(-sigma * config.step_voxels)) > config.occupancy_alpha
    if not occ.any():  # untrained grid: everything may hold matter (or the masks' hull)
        occ = np.ones_like(occ)
    occ = maximum_filter(occ, size=3)
    if hull is not None:
        occ &= hull
    return occ
