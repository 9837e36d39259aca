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
"""

from __future__ import annotations

import functools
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
from nerfhub.offline.train.checkpoint import Checkpointer, TrainingDiverged
from nerfhub.offline.train.space import SceneSpace

F32 = NDArray[np.float32]
#: the visual hull's grid when ``hull_box`` fits the field's box to it
HULL_BOX_RESOLUTION = 96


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


# -- rays ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class RaySet:
    """All training rays in space coordinates, with targets (host memory, float32)."""

    origins: F32  # (N, 3) space coords
    dirs: F32  # (N, 3) space coords (not unit)
    t0: F32  # (N,)
    t1: F32  # (N,)
    target: F32  # (N, 3)
    alpha: F32 | None = None  # (N,) the masks' alpha, when the opacity is trained to them

    @classmethod
    def build(
        cls,
        space: SceneSpace,
        cameras: list[Camera],
        images: list[F32],
        alphas: list[F32] | None = None,
    ) -> RaySet:
        os_, ds, t0s, t1s, rgbs = [], [], [], [], []
        for cam, img in zip(cameras, images, strict=True):
            d = cam.pixel_directions().reshape(-1, 3)
            o = np.broadcast_to(cam.origin, d.shape)
            o_s, d_s, t0, t1 = space.rays_to_space(o, d)
            os_.append(o_s.astype(np.float32))
            ds.append(d_s.astype(np.float32))
            t0s.append(t0.astype(np.float32))
            t1s.append(t1.astype(np.float32))
            rgbs.append(np.asarray(img, np.float32).reshape(-1, 3))
        alpha = None
        if alphas is not None:
            alpha = np.concatenate([np.asarray(a, np.float32).reshape(-1) for a in alphas])
        cat = [np.concatenate(a) for a in (os_, ds, t0s, t1s, rgbs)]
        return cls(cat[0], cat[1], cat[2], cat[3], cat[4], alpha)

    def __len__(self) -> int:
        return int(self.origins.shape[0])


def visual_hull(
    space: SceneSpace, res: int, cameras: list[Camera], alphas: list[F32], dilate: int = 1
) -> NDArray[np.bool_]:
    """Grid nodes whose projection is inside every mask it falls in (synthetic scenes)."""
    from scipy.ndimage import binary_dilation, maximum_filter

    g = np.linspace(0.0, 1.0, res)
    unit = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    world = space.to_world(space.from_unit(unit))
    inside = np.ones(len(world), bool)
    for cam, alpha in zip(cameras, alphas, strict=True):
        a = maximum_filter(np.asarray(alpha) > 0.0, size=3)  # tolerate a pixel of error
        p = (world - cam.origin) @ cam.c2w[:3, :3]
        z = -p[:, 2]
        ok = z > 1e-6
        x = np.where(ok, cam.cx + cam.fx * p[:, 0] / np.where(ok, z, 1), -1)
        y = np.where(ok, cam.cy - cam.fy * p[:, 1] / np.where(ok, z, 1), -1)
        col, row = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
        seen = ok & (col >= 0) & (col < cam.width) & (row >= 0) & (row < cam.height)
        hit = np.zeros(len(world), bool)
        hit[seen] = a[row[seen], col[seen]]
        inside &= hit | ~seen
    occ = inside.reshape(res, res, res)
    return binary_dilation(occ, iterations=dilate) if dilate else occ


def hull_box(
    space: SceneSpace,
    cameras: list[Camera],
    alphas: list[F32],
    res: int = HULL_BOX_RESOLUTION,
) -> SceneSpace:
    """The smallest cube inside ``space`` (a box) that holds the masks' visual hull.

    The grid's nodes then sample the object instead of the empty margin of the dataset's
    nominal bounds, as DVGO and Plenoxels fit their fine grid to the coarse geometry's box:
    lego fills only 1.5 × 2.5 × 1.7 of NeRF-synthetic's [-1.5, 1.5]³, so the same 160 nodes
    a side are 0.0157 apart instead of 0.0189 (a pixel of a 200×200 view is ~0.0145 there).
    The cube is centred on the hull's bounding box (carved at ``res``³, dilated by two nodes,
    plus one node of margin) and shifted or clipped to stay inside ``space``; a hull that
    is empty (masks that miss each other) keeps ``space``."""
    if space.kind != "box":
        raise InputError("hull_box fits a box space (synthetic scenes)")
    hull = visual_hull(space, res, cameras, alphas, dilate=2)
    if not hull.any():
        return space
    lo_space, hi_space = np.asarray(space.lo), np.asarray(space.hi)
    nz = [np.flatnonzero(hull.any(axis=tuple(a for a in range(3) if a != ax))) for ax in range(3)]
    lo = space.from_unit(np.array([(n[0] - 1) / (res - 1) for n in nz]))
    hi = space.from_unit(np.array([(n[-1] + 1) / (res - 1) for n in nz]))
    side = float((hi - lo).max())
    centre = (lo + hi) / 2.0
    lo_c = np.clip(centre - side / 2.0, lo_space, np.maximum(hi_space - side, lo_space))
    hi_c = np.minimum(lo_c + side, hi_space)
    return space.with_bounds(lo_c, hi_c)


# -- the differentiable part (JAX) --------------------------------------------------------
def _trilinear(grid: Any, pts: Any, res: int, lookup: Any = None) -> Any:
    """Interpolate ``grid`` (res³, C) at unit points (M, 3); node-centred (docs/formats.md).

    With ``lookup`` (res³,) ``grid`` holds only some nodes' rows: node n is row lookup[n]."""
    import jax.numpy as jnp

    x = jnp.clip(pts, 0.0, 1.0) * (res - 1)
    i0 = jnp.clip(jnp.floor(x).astype(jnp.int32), 0, res - 2)
    f = x - i0
    out = 0.0
    for dx in (0, 1):
        wx = f[:, 0] if dx else 1.0 - f[:, 0]
        for dy in (0, 1):
            wy = f[:, 1] if dy else 1.0 - f[:, 1]
            for dz in (0, 1):
                wz = f[:, 2] if dz else 1.0 - f[:, 2]
                idx = ((i0[:, 0] + dx) * res + (i0[:, 1] + dy)) * res + (i0[:, 2] + dz)
                row = idx if lookup is None else lookup[idx]
                out = out + grid[row] * (wx * wy * wz)[:, None]
    return out


def composite(
    sigma_delta: Any,
    rgb: Any,
    ray: Any,
    start: Any,
    n_rays: int,
    hard: float = 0.0,
    with_opacity: bool = False,
) -> Any:
    """Volume rendering of flat samples sorted by ray over a white background.

    ``sigma_delta`` (M,) optical depth of each sample, ``rgb`` (M, 3), ``ray`` (M,) the ray
    slot, ``start`` (M,) 1 at each ray's first sample; returns (n_rays, 3). Transmittance is
    a segmented exclusive scan. ``hard`` > 0 binarizes every sample's opacity at that
    threshold with a straight-through estimator (forward 0 or 1, backward the identity):
    MobileNeRF's binarized training, a ray then shows the colour of its first opaque sample.
    ``with_opacity``: also return each ray's accumulated opacity, (n_rays,).
    """
    import jax
    import jax.numpy as jnp

    soft = 1.0 - jnp.exp(-sigma_delta)
    if hard > 0.0:
        alpha = soft + jax.lax.stop_gradient((soft > hard).astype(soft.dtype) - soft)

        def product(a: Any, b: Any) -> Any:  # segmented inclusive product of (1 - alpha)
            return jnp.where(b[1] > 0, b[0], a[0] * b[0]), jnp.maximum(a[1], b[1])

        inclusive, _ = jax.lax.associative_scan(product, (1.0 - alpha, start))
        trans = jnp.where(start > 0, 1.0, jnp.roll(inclusive, 1))  # exclusive product
        w = alpha * trans
    else:

        def total(a: Any, b: Any) -> Any:  # segmented inclusive sum of optical depth
            return b[0] + (1.0 - b[1]) * a[0], jnp.maximum(a[1], b[1])

        inclusive, _ = jax.lax.associative_scan(total, (sigma_delta, start))
        w = soft * jnp.exp(-(inclusive - sigma_delta))
    colour = jax.ops.segment_sum(w[:, None] * rgb, ray, num_segments=n_rays)
    acc = jax.ops.segment_sum(w, ray, num_segments=n_rays)
    out = colour + (1.0 - acc)[:, None]
    return (out, acc) if with_opacity else out


@functools.lru_cache(maxsize=8)
def _make_step(
    res: int,
    shift: float,
    tv_weight: float,
    hard: float = 0.0,
    entropy_weight: float = 0.0,
    mask_weight: float = 0.0,
) -> Callable[..., Any]:
    """The jitted sparse Adam step for one grid size (cached: a resumed or repeated run in
    the same process does not recompile). The learning rate is an argument, so the optimizer
    state holds no schedule and checkpoints stay plain arrays.

    The step trains only the *active* nodes (``ActiveSet``): ``vals`` (K, 4) with their Adam
    moments, ``lookup`` maps every grid node to its row. A dense Adam update of the whole
    grid costs more than rendering a step's samples (benchmarks/bench_field.py); a sample
    only ever touches active nodes, so the result differs from dense Adam only in that an
    untouched node keeps its value instead of coasting on its momentum (lazy Adam, as
    sparse-voxel fields train: DVGO, Plenoxels).

    ``hard``: the binarization threshold of ``composite`` (0 = continuous opacity);
    ``entropy_weight``: of the samples' mean opacity entropy; ``mask_weight``: of the rays'
    opacity error against the batch's ``alpha`` (``FieldConfig``)."""
    import jax
    import jax.numpy as jnp
    import optax

    tv_norm = float((res - 1) * res * res)  # the dense TV's mean over each axis' pairs

    def render(vals: Any, lookup: Any, batch: dict[str, Any], n_rays: int) -> Any:
        """The continuous render, the binarized one when ``hard`` (else None), the
        samples' mean opacity entropy (0 without ``entropy_weight``) and the rays'
        accumulated opacity."""
        raw = _trilinear(vals, batch["pts"], res, lookup)
        sigma_delta = jax.nn.softplus(raw[:, 0] + shift) * batch["delta"]
        rgb = jax.nn.sigmoid(raw[:, 1:])
        ray, start = batch["ray"], batch["start"]
        soft, opacity = composite(sigma_delta, rgb, ray, start, n_rays, with_opacity=True)
        entropy: Any = 0.0
        if entropy_weight > 0.0:
            a = jnp.clip(1.0 - jnp.exp(-sigma_delta), 1e-6, 1.0 - 1e-6)
            h = -(a * jnp.log(a) + (1.0 - a) * jnp.log(1.0 - a))
            real = (batch["delta"] > 0).astype(h.dtype)  # padding samples have delta 0
            entropy = jnp.sum(h * real) / jnp.maximum(jnp.sum(real), 1.0)
        if hard <= 0.0:
            return soft, None, entropy, opacity
        return soft, composite(sigma_delta, rgb, ray, start, n_rays, hard), entropy, opacity

    def tv(vals: Any, act: dict[str, Any]) -> Any:
        """Σ of squared neighbour differences of the raw density over every pair with an
        active end (the inactive end's value is a constant), normalised as the dense mean;
        every pair of the grid when the set is the whole grid (``act`` has no ``tv_a``)."""
        if "tv_a" not in act:
            d = vals[:, 0].reshape(res, res, res)
            return sum(jnp.sum(jnp.diff(d, axis=a) ** 2) for a in range(3)) / tv_norm
        d = jnp.concatenate([vals[:, 0], act["fixed"]])
        return jnp.sum((d[act["tv_a"]] - d[act["tv_b"]]) ** 2) / tv_norm

    def loss_fn(vals: Any, batch: dict[str, Any], act: dict[str, Any]) -> Any:
        n_rays = batch["target"].shape[0]
        soft, binary, entropy, opacity = render(vals, act.get("lookup"), batch, n_rays)
        n_kept = jnp.maximum(batch["ray_mask"].sum(), 1.0)

        def mse_of(rgb: Any) -> Any:
            err = ((rgb - batch["target"]) ** 2).mean(-1) * batch["ray_mask"]
            return err.sum() / n_kept

        mse = mse_of(soft)
        # tv_weight 0 leaves the TV term out of the graph (a 0 × TV would still cost its
        # gathers and scatters, a large part of a sparse step)
        reg = tv_weight * tv(vals, act) if tv_weight > 0 else 0.0
        reg = reg + entropy_weight * entropy
        if mask_weight > 0.0:
            miss = (opacity - batch["alpha"]) ** 2 * batch["ray_mask"]
            reg = reg + mask_weight * miss.sum() / n_kept
        if binary is None:
            return mse + reg, mse
        # binarized phase: the hard render's loss, plus the continuous one that keeps the
        # density's gradients alive where the straight-through estimator saturates (an
        # opaque sample's soft opacity is ~1 and passes almost no gradient); the reported
        # loss is the hard render's, what the mesh will show
        hard_mse = mse_of(binary)
        return hard_mse + mse + reg, hard_mse

    adam = optax.scale_by_adam()

    @jax.jit
    def step(vals: Any, opt_state: Any, batch: dict[str, Any], act: dict[str, Any], lr: Any) -> Any:
        (_, mse), grads = jax.value_and_grad(loss_fn, has_aux=True)(vals, batch, act)
        updates, opt_state = adam.update(grads, opt_state, vals)
        return vals - lr * updates, opt_state, mse

    return step


#: from this fraction of active nodes the whole grid is trained (dense Adam, dense TV): the
#: sparse form's indirections (a row lookup per corner, index pairs for TV) then cost more
#: than the nodes they skip — fern, a forward-facing scene filling its NDC box, keeps ~90 %
#: active, lego a small fraction (docs/training.md § Stages)
DENSE_FROM = 0.5
#: grids of fewer nodes always train densely: their dense step is cheap, while each refresh
#: of a sparse set may change its padded sizes and recompile the step, which costs more
#: than a small grid's dense steps save
DENSE_BELOW_NODES = 100**3


class ActiveSet:
    """The nodes one stretch of training can touch, and the host's dense copy of the grid.

    A kept sample lies in an occupied cell (its nearest node is occupied), so the eight
    corners it interpolates are within one node of an occupied one: the occupancy dilated
    by one node is every node the loss reaches (plus, through the TV term, the pairs with
    one end in it). Between two occupancy refreshes the step trains those rows only
    (``_make_step``); ``sync`` writes them back into the dense grid and Adam moments, which
    are what checkpoints hold. Row counts are padded to ``_bucket`` sizes (few jit shapes);
    the last row is a spare that every node outside the set maps to. When the set covers
    ``DENSE_FROM`` of the grid or more, it is the whole grid, in node order, with no
    lookup (``act`` empty): plain dense training; so is a grid of fewer than
    ``DENSE_BELOW_NODES`` nodes.
    """

    def __init__(
        self,
        grid: NDArray[np.float32],
        mu: NDArray[np.float32],
        nu: NDArray[np.float32],
        count: int,
        occ: NDArray[np.bool_],
    ) -> None:
        import jax.numpy as jnp
        from scipy.ndimage import maximum_filter

        self.grid, self.mu, self.nu, self.count = grid, mu, nu, count
        res = occ.shape[0]
        active = maximum_filter(occ, size=3)
        flat = active.reshape(-1)
        if flat.mean() >= DENSE_FROM or res**3 < DENSE_BELOW_NODES:  # the whole grid, densely
            self.slots = np.arange(res**3)
            self.size = res**3
            self.act = {}
            return
        self.slots = np.flatnonzero(flat)
        k = len(self.slots)
        size = _bucket(k + 1, 4096)
        lookup = np.full(res**3, size - 1, np.int32)
        lookup[self.slots] = np.arange(k, dtype=np.int32)
        # TV pairs (n, n + axis step) with an active end; inactive ends index ``fixed``
        node = np.arange(res**3, dtype=np.int64).reshape(res, res, res)
        pa, pb = [], []
        for ax in range(3):
            lo = tuple(slice(0, -1) if a == ax else slice(None) for a in range(3))
            hi = tuple(slice(1, None) if a == ax else slice(None) for a in range(3))
            both = active[lo] | active[hi]
            pa.append(node[lo][both])
            pb.append(node[hi][both])
        a, b = np.concatenate(pa), np.concatenate(pb)
        ends = np.concatenate([a, b])
        outside = np.unique(ends[~flat[ends]])
        n_fixed = _bucket(len(outside) + 1, 4096)
        fixed = np.zeros(n_fixed, np.float32)
        fixed[: len(outside)] = grid[outside, 0]

        def ext(n: NDArray[np.int64]) -> NDArray[np.int32]:
            return np.where(flat[n], lookup[n], size + np.searchsorted(outside, n)).astype(np.int32)

        n_pairs = _bucket(len(a) + 1, 4096)
        tv_a = np.full(n_pairs, size - 1, np.int32)  # padding pairs: spare row with itself
        tv_b = tv_a.copy()
        tv_a[: len(a)], tv_b[: len(b)] = ext(a), ext(b)
        self.size = size
        # on the device once: a step would otherwise copy ~40 MB of indices in each time
        self.act = {
            k: jnp.asarray(v)
            for k, v in (("lookup", lookup), ("tv_a", tv_a), ("tv_b", tv_b), ("fixed", fixed))
        }

    def device_state(self) -> tuple[Any, Any]:
        """The active rows and their Adam state, as the step takes them."""
        import jax.numpy as jnp
        import optax

        def rows(a: NDArray[np.float32]) -> Any:
            out = np.zeros((self.size, a.shape[1]), np.float32)
            out[: len(self.slots)] = a[self.slots]
            return jnp.asarray(out)

        state = optax.ScaleByAdamState(
            count=jnp.asarray(self.count, jnp.int32), mu=rows(self.mu), nu=rows(self.nu)
        )
        return rows(self.grid), state

    def sync(self, vals: Any, opt_state: Any) -> None:
        """Write the trained rows back into the dense grid and moments (host)."""
        k = len(self.slots)
        self.grid[self.slots] = np.asarray(vals)[:k]
        self.mu[self.slots] = np.asarray(opt_state.mu)[:k]
        self.nu[self.slots] = np.asarray(opt_state.nu)[:k]
        self.count = int(opt_state.count)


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


# -- sampling (host side) -----------------------------------------------------------------
def _bucket(n: int, floor: int = 4096) -> int:
    """Round ``n`` up to 2^k or 1.5·2^k (``floor`` a power of two): few distinct shapes for
    jit, at most 50 % padding."""
    b = floor
    while b < n:
        b = b * 3 // 2 if b & (b - 1) == 0 else b * 4 // 3
    return b


def _clip_to_occupied(
    o: F32, d: F32, t0: F32, t1: F32, occ: NDArray[np.bool_], space: SceneSpace
) -> tuple[F32, F32]:
    """Narrow each ray's ``[t0, t1]`` to the bounding box of the occupied cells."""
    res = occ.shape[0]
    nz = [np.flatnonzero(occ.any(axis=tuple(a for a in range(3) if a != ax))) for ax in range(3)]
    if any(len(n) == 0 for n in nz):
        return t0, t0
    lo_u = np.array([(n[0] - 0.5) / (res - 1) for n in nz])
    hi_u = np.array([(n[-1] + 0.5) / (res - 1) for n in nz])
    lo, hi = space.from_unit(lo_u), space.from_unit(hi_u)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / np.where(np.abs(d) < 1e-12, 1e-12, d)
        ta, tb = (lo - o) * inv, (hi - o) * inv
    a = np.maximum(np.minimum(ta, tb).max(axis=-1), t0)
    b = np.minimum(np.maximum(ta, tb).min(axis=-1), t1)
    return a.astype(np.float32), b.astype(np.float32)


def pack_samples(
    rays: RaySet,
    idx: NDArray[np.int64],
    occ: NDArray[np.bool_],
    space: SceneSpace,
    step: float,
    rng: np.random.Generator,
    step_voxels: float = 0.5,
    with_index: bool = False,
) -> dict[str, NDArray[Any]]:
    """The samples of rays ``idx`` that fall in occupied cells, flat and sorted by ray.

    Rays with no occupied sample render pure white whatever the grid holds (zero gradient),
    so they are dropped. Shapes are padded to buckets; padding has ``delta = 0``.
    ``step`` is the sample spacing in space units; ``delta`` is reported in voxels
    (``step_voxels``): the grid stores density per voxel, as DVGO does, so that opacity is
    reachable in a few Adam steps whatever the resolution.
    Returns ``pts`` (M, 3) unit coords, ``delta`` (M,), ``ray`` (M,) ray slot, ``start``
    (M,) 1 at each ray's first sample, ``target`` (B', 3) and ``ray_mask`` (B',), and
    ``alpha`` (B',) the rays' mask values when ``rays`` carries them; with ``with_index``,
    ``index`` (B',) the kept rays' positions in ``idx`` (for whoever writes their colours
    back into an image).
    """
    o, d = rays.origins[idx], rays.dirs[idx]
    t0, t1 = _clip_to_occupied(o, d, rays.t0[idx], rays.t1[idx], occ, space)
    dn = np.linalg.norm(d, axis=1)
    span = np.maximum(t1 - t0, 0.0)
    n_max = max(1, int(np.ceil(float((span * dn).max()) / step)) if len(idx) else 1)
    k = np.arange(n_max, dtype=np.float32)
    dt = (step / np.maximum(dn, 1e-9))[:, None]  # parameter step giving `step` space units
    t = t0[:, None] + (k[None, :] + rng.random((len(idx), 1), dtype=np.float32)) * dt
    valid = t < t1[:, None]
    # the rays in unit coordinates, float32, one axis at a time: the (rays × samples)
    # arrays are most of the host's work per step (this ran beside the device step and
    # took as long as it, in float64 and (rays × samples × 3) arrays)
    lo = np.asarray(space.lo, np.float64)
    extent = np.asarray(space.hi, np.float64) - lo
    o_u = ((o - lo) / extent).astype(np.float32)
    d_u = (d / extent).astype(np.float32)
    res = occ.shape[0]
    scale = np.float32(res - 1)
    cell = np.zeros(t.shape, np.int32)
    for ax in range(3):
        u = o_u[:, ax, None] + t * d_u[:, ax, None]
        c = np.rint(u * scale)
        np.clip(c, 0, res - 1, out=c)
        cell *= res
        cell += c.astype(np.int32)
    valid &= occ.reshape(-1)[cell]
    keep = np.flatnonzero(valid.any(axis=1))
    (n_rays,) = keep.shape
    ray_slot, sample = np.nonzero(valid[keep])  # row-major: sorted by ray, then by depth
    m = len(ray_slot)
    nb, mb = len(idx) + 1, _bucket(max(m, 1), 4096)  # fixed ray slots: one spare for padding
    out_pts = np.zeros((mb, 3), np.float32)
    rows, ts = keep[ray_slot], t[keep[ray_slot], sample]
    out_pts[:m] = o_u[rows] + ts[:, None] * d_u[rows]  # the very float32 values binned above
    delta = np.zeros(mb, np.float32)
    delta[:m] = step_voxels
    ray = np.full(mb, nb - 1, np.int32)
    ray[:m] = ray_slot
    start = np.zeros(mb, np.float32)
    start[:m] = np.r_[1.0, (np.diff(ray_slot) != 0).astype(np.float32)] if m else 0.0
    start[m:] = 1.0
    target = np.ones((nb, 3), np.float32)
    target[:n_rays] = rays.target[idx[keep]]
    ray_mask = np.zeros(nb, np.float32)
    ray_mask[:n_rays] = 1.0
    out: dict[str, NDArray[Any]] = {
        "pts": out_pts,
        "delta": delta,
        "ray": ray,
        "start": start,
        "target": target,
        "ray_mask": ray_mask,
    }
    if rays.alpha is not None:
        alpha = np.zeros(nb, np.float32)
        alpha[:n_rays] = rays.alpha[idx[keep]]
        out["alpha"] = alpha
    if with_index:
        out["index"] = keep
    return out


def render_views(
    result: FieldResult,
    cameras: list[Camera],
    step_voxels: float = 0.5,
    batch: int = 4096,
    progress: Callable[[int, int, dict[str, Any]], None] | None = None,
) -> list[NDArray[np.float32]]:
    """The field's volume render of each camera's view, (H, W, 3) in [0, 1] over white.

    Rendered as training interpolates the grids (softplus and sigmoid after the trilinear
    interpolation) with samples ``step_voxels`` apart (jittered, seed 0) in the cells whose
    density reaches opacity 1e-3 (dilated by one node); a ray that meets none is white.
    ``progress(done, total, {})`` after each view."""
    import jax
    import jax.numpy as jnp
    from scipy.ndimage import maximum_filter

    space, res = result.space, result.resolution
    if not 0.0 < step_voxels <= 4.0:
        raise InputError(f"step_voxels must be in (0, 4], got {step_voxels}")
    step = step_voxels * result.voxel
    grid = jnp.asarray(
        np.concatenate(
            [result.log_density().reshape(-1, 1), result.color_logits().reshape(-1, 3)], axis=1
        )
    )
    occupied = maximum_filter((1.0 - np.exp(-result.density * step)) > 1e-3, size=3)
    rng = np.random.default_rng(0)

    @jax.jit
    def render(pts: Any, ray: Any, start: Any, slots: Any) -> Any:
        v = _trilinear(grid, pts, res)
        sigma_delta = jax.nn.softplus(v[:, 0]) * step_voxels  # the grid holds σ per voxel
        return composite(sigma_delta, jax.nn.sigmoid(v[:, 1:]), ray, start, slots.shape[0])

    views = []
    for cam in cameras:
        blank = np.ones((cam.height, cam.width, 3), np.float32)
        rays = RaySet.build(space, [cam], [blank])
        out = np.ones((len(rays), 3), np.float32)
        for a in range(0, len(rays), batch):
            idx = np.arange(a, min(a + batch, len(rays)))
            b = pack_samples(rays, idx, occupied, space, step, rng, step_voxels, with_index=True)
            kept = b["index"]
            # a fixed number of ray slots per call (one spare for padding): one compile
            rgb = np.asarray(render(b["pts"], b["ray"], b["start"], jnp.zeros(batch + 1)))
            out[idx[kept]] = np.clip(rgb[: len(kept)], 0.0, 1.0)
        views.append(out.reshape(cam.height, cam.width, 3))
        if progress is not None:
            progress(len(views), len(cameras), {})
    return views


# -- training -----------------------------------------------------------------------------
def _upsample(grid: NDArray[np.float32], res_from: int, res_to: int) -> NDArray[np.float32]:
    from scipy.ndimage import map_coordinates

    g = np.linspace(0.0, res_from - 1.0, res_to)
    coords = np.stack(np.meshgrid(g, g, g, indexing="ij"))
    chans = [
        map_coordinates(grid[:, c].reshape((res_from,) * 3), coords, order=1, mode="nearest")
        for c in range(grid.shape[1])
    ]
    return np.stack([c.reshape(-1) for c in chans], 1).astype(np.float32)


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
        train_step = _make_step(
            res,
            config.density_shift,
            config.tv_weight,
            hard_alpha,
            entropy,
            config.mask_weight if with_masks else 0.0,
        )
        hull = None if alphas is None else _hull_at(space, res, cameras, alphas)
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


def _hull_at(
    space: SceneSpace, res: int, cameras: list[Camera], alphas: list[F32]
) -> NDArray[np.bool_]:
    """The masks' visual hull at ``res``, carved at ≤ 64³ and upsampled (nearest, dilated)."""
    from scipy.ndimage import binary_dilation

    base = min(res, 64)
    hull = visual_hull(space, base, cameras, alphas, dilate=2)
    if base == res:
        return hull
    near = np.rint(np.linspace(0, base - 1, res)).astype(np.int64)
    up = hull[np.ix_(near, near, near)]
    return binary_dilation(up, iterations=max(1, res // base))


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
