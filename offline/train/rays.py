"""The field's training rays and the samples it renders of them (host side, NumPy).

``RaySet`` holds every training ray in the scene space's coordinates with its target
colour (and mask alpha, when the opacity is trained to the masks). ``pack_samples`` turns
a batch of rays into the flat, ray-sorted samples ``offline/train/volume.py`` composites:
only samples in occupied cells of an occupancy grid are kept (empty space renders
nothing, so sampling it costs without teaching), jittered along each ray by a seeded
generator so a batch is a pure function of ``(seed, step)``. Shapes are padded to a few
bucket sizes (``bucket``) so the jitted step compiles few times.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from nerfhub.offline.data.camera import Camera
from nerfhub.offline.train.space import SceneSpace

F32 = NDArray[np.float32]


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


def bucket(n: int, floor: int = 4096) -> int:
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
    # arrays are most of the host's work per step, which must keep up with the device step
    # it runs beside (float64 or (rays × samples × 3) arrays would not)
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
    nb, mb = len(idx) + 1, bucket(max(m, 1), 4096)  # fixed ray slots: one spare for padding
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
