"""The training masks' visual hull: where a synthetic scene's matter can be.

A grid node is inside the hull when every training mask that sees it covers its
projection (``visual_hull``). The field uses it twice: to seed the occupancy its samples
are packed to (``hull_at``, at the grid's resolution), and, with ``--set
synthetic_box=hull``, to fit the field's box to the object (``hull_box``). Only synthetic
scenes have masks; a forward-facing scene has no hull.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from nerfhub.errors import InputError
from nerfhub.offline.data.camera import Camera
from nerfhub.offline.train.space import SceneSpace

F32 = NDArray[np.float32]
#: the visual hull's grid when ``hull_box`` fits the field's box to it
HULL_BOX_RESOLUTION = 96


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
    an object that fills part of NeRF-synthetic's [-1.5, 1.5]³ gets the same nodes a side,
    closer together (docs/training.md § Stages has lego's spacing). The cube is centred on
    the hull's bounding box (carved at ``res``³, dilated by two nodes, plus one node of
    margin) and shifted or clipped to stay inside ``space``; a hull that is empty (masks
    that miss each other) keeps ``space``."""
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


def hull_at(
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
