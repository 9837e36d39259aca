"""Quality–size fronts and the paper's convergence indicators (paper §3.2.2 Eq. 6-8, §3.3.2).

Pure functions on ``(size_bytes, quality_db)`` points: smaller size and higher quality are
better. The hypervolume's reference point is ``(baseline size, 0 dB)`` as in the paper
(§3.3.2, "the x-axis and y-axis of the reference point to the size of baseline and zero").
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]


def as_points(size: Sequence[float] | F64, quality: Sequence[float] | F64) -> F64:
    pts = np.column_stack([np.asarray(size, np.float64), np.asarray(quality, np.float64)])
    return pts.reshape(-1, 2)


def pareto_mask(points: F64) -> NDArray[np.bool_]:
    """True for the points no other point dominates (≤ size and ≥ quality, one strictly).

    Of exact duplicates the first is kept, so a front never lists one trade-off twice.
    """
    pts = np.asarray(points, np.float64).reshape(-1, 2)
    n = len(pts)
    keep = np.zeros(n, bool)
    if n == 0:
        return keep
    # sort by size ascending, then quality descending: a point is on the front exactly
    # when its quality beats every quality seen before it
    order = np.lexsort((-pts[:, 1], pts[:, 0]))
    best = -np.inf
    for i in order:
        if pts[i, 1] > best:
            keep[i] = True
            best = pts[i, 1]
    return keep


def front_indices(points: F64) -> NDArray[np.int64]:
    """Indices of the non-dominated points, by size ascending."""
    pts = np.asarray(points, np.float64).reshape(-1, 2)
    idx = np.flatnonzero(pareto_mask(pts))
    return idx[np.argsort(pts[idx, 0], kind="stable")]


def dominated_pairs(points: F64) -> list[tuple[int, int]]:
    """Every ``(i, j)`` where point ``i`` dominates point ``j`` (for checks and tests)."""
    pts = np.asarray(points, np.float64).reshape(-1, 2)
    out: list[tuple[int, int]] = []
    for i in range(len(pts)):
        le = (pts[i, 0] <= pts[:, 0]) & (pts[i, 1] >= pts[:, 1])
        lt = (pts[i, 0] < pts[:, 0]) | (pts[i, 1] > pts[:, 1])
        out.extend((i, int(j)) for j in np.flatnonzero(le & lt))
    return out


def hypervolume(points: F64, ref_size: float, ref_quality: float = 0.0) -> float:
    """Area (bytes · dB) dominated by ``points`` and bounded by the reference point.

    Computed with pymoo's HV indicator on the minimization form ``(size, -quality)``; only
    points better than the reference in both objectives contribute.
    """
    from pymoo.indicators.hv import HV

    pts = np.asarray(points, np.float64).reshape(-1, 2)
    inside = pts[(pts[:, 0] < ref_size) & (pts[:, 1] > ref_quality)]
    if len(inside) == 0:
        return 0.0
    f = np.column_stack([inside[:, 0], -inside[:, 1]])
    return float(HV(ref_point=np.array([ref_size, -ref_quality]))(f))


def cluster_count(points: F64, eps: float = 1.0, min_samples: int = 1) -> int:
    """DBSCAN clusters of the front, sizes in MB and quality in dB (paper §3.3.2)."""
    from sklearn.cluster import DBSCAN

    pts = np.asarray(points, np.float64).reshape(-1, 2)
    if len(pts) == 0:
        return 0
    x = np.column_stack([pts[:, 0] / 1e6, pts[:, 1]])
    labels = DBSCAN(eps=eps, min_samples=min_samples).fit(x).labels_
    return len(set(labels.tolist()) - {-1})


@dataclass(frozen=True)
class Indicators:
    """The paper's convergence indicators of one generation (§3.3.2, Fig. 12)."""

    generation: int
    evaluations: int
    hypervolume: float
    max_quality: float
    min_quality: float
    max_size: float
    min_size: float
    clusters: int

    def to_json(self) -> dict[str, float | int]:
        return dict(self.__dict__)

    def settled_against(self, other: Indicators, rtol: float) -> bool:
        """Whether no indicator moved by more than ``rtol`` (relative) since ``other``."""
        for name in ("hypervolume", "max_quality", "min_quality", "max_size", "min_size"):
            a, b = float(getattr(self, name)), float(getattr(other, name))
            if abs(a - b) > rtol * max(abs(a), abs(b), 1e-12):
                return False
        return self.clusters == other.clusters


def indicators(
    points: F64,
    ref_size: float,
    *,
    generation: int,
    eps: float = 1.0,
) -> Indicators:
    """Indicators of everything explored so far: the hypervolume and the cluster count of its
    front, the max/min quality and size of all explored points."""
    pts = np.asarray(points, np.float64).reshape(-1, 2)
    front = pts[front_indices(pts)]
    return Indicators(
        generation=generation,
        evaluations=len(pts),
        hypervolume=hypervolume(front, ref_size),
        max_quality=float(pts[:, 1].max()) if len(pts) else 0.0,
        min_quality=float(pts[:, 1].min()) if len(pts) else 0.0,
        max_size=float(pts[:, 0].max()) if len(pts) else 0.0,
        min_size=float(pts[:, 0].min()) if len(pts) else 0.0,
        clusters=cluster_count(front, eps),
    )


def thin_front(points: F64, max_points: int) -> NDArray[np.int64]:
    """At most ``max_points`` indices of a front (given by size ascending), keeping both ends
    and the points that lose the least hypervolume: a stored profile stays small (paper §6,
    "the profile can be pruned to mitigate the storage cost")."""
    pts = np.asarray(points, np.float64).reshape(-1, 2)
    idx = list(range(len(pts)))
    if max_points < 2:
        return np.asarray(idx[:max_points], np.int64)
    while len(idx) > max_points:
        # the area a middle point adds over the staircase of its neighbours
        loss = [
            (pts[idx[k + 1], 0] - pts[idx[k], 0]) * (pts[idx[k], 1] - pts[idx[k - 1], 1])
            for k in range(1, len(idx) - 1)
        ]
        del idx[1 + int(np.argmin(loss))]
    return np.asarray(idx, np.int64)
