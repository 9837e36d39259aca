"""The records a profile produces: evaluated points, each width's front, the whole scene.

Paper §3.3. A ``Point`` is one evaluated configuration (its knobs, its size, its quality);
a ``WidthProfile`` holds every point a width's search evaluated and the indices of the
Pareto variants the store keeps (at most ``MAX_VARIANTS``, thinned along the front,
``offline/profile/pareto.py``); a ``SceneProfile`` is every width's and the baseline. The
JSON forms are what the profile's report and the parallel jobs exchange.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from nerfhub.cache.knobs import Knobs
from nerfhub.offline.profile.pareto import Indicators, front_indices, thin_front
from nerfhub.offline.profile.quality import QualityScore
from nerfhub.offline.profile.search import Evaluated

#: the most variants a width keeps in the store (issue 4: ≤ 60 per width)
MAX_VARIANTS = 60


@dataclass(frozen=True)
class Point:
    """One evaluated configuration."""

    knobs: Knobs
    size_bytes: int
    score: QualityScore

    def to_json(self) -> dict[str, Any]:
        return {
            "id": self.knobs.id,
            "width": self.knobs.width,
            "knobs": self.knobs.as_dict(),
            "size_bytes": self.size_bytes,
            **self.score.to_json(),
        }

    @classmethod
    def from_json(cls, obj: dict[str, Any]) -> Point:
        return cls(
            Knobs.from_dict(int(obj["width"]), obj["knobs"]),
            int(obj["size_bytes"]),
            QualityScore.from_json(obj),
        )


@dataclass
class WidthProfile:
    width: int
    evaluated: list[Point]
    front: list[int]  # indices into ``evaluated``: the stored Pareto variants, size ascending
    history: list[Indicators]
    seconds: float
    hypervolume: float
    exact: dict[str, Any] | None = None  # {"front": [Point json], "hypervolume", "seconds"}
    #: configurations added from the other widths' fronts (``SearchConfig.exchange``)
    exchanged: int = 0

    @property
    def variants(self) -> list[Point]:
        return [self.evaluated[i] for i in self.front]

    def to_json(self) -> dict[str, Any]:
        return {
            "width": self.width,
            "evaluated": [p.to_json() for p in self.evaluated],
            "front": self.front,
            "history": [h.to_json() for h in self.history],
            "generations": self.history[-1].generation if self.history else 0,
            "evaluations": len(self.evaluated),
            "seconds": self.seconds,
            "hypervolume": self.hypervolume,
            "exact": self.exact,
            "exchanged": self.exchanged,
        }


@dataclass
class SceneProfile:
    views: list[int]
    baseline: Point
    widths: dict[int, WidthProfile]
    seconds: float
    memo: str

    def smallest_at(self, quality_db: float) -> Point | None:
        """The smallest stored variant of any width with PSNR ≥ ``quality_db``."""
        ok = [
            p for wp in self.widths.values() for p in wp.variants if p.score.psnr_db >= quality_db
        ]
        return min(ok, key=lambda p: p.size_bytes) if ok else None


def points_of(seen: Evaluated) -> list[Point]:
    """The points of a search's evaluated configurations, in evaluation order."""
    return [Point(k, s, q) for k, s, q in zip(seen.knobs, seen.sizes, seen.scores, strict=True)]


def stored_indices(points: Sequence[Point], max_variants: int) -> tuple[list[int], list[int]]:
    """Indices into ``points`` of their Pareto front and of the front's thinned subset the
    store keeps (``max_variants`` at most)."""
    pts = np.array([[p.size_bytes, p.score.psnr_db] for p in points], np.float64)
    front = [int(i) for i in front_indices(pts)]
    keep = thin_front(pts[front], max_variants)
    return front, [front[int(i)] for i in keep]


def columns_of(evaluated: Sequence[dict[str, Any]]) -> tuple[list[Knobs], list[int], list[float]]:
    """(knobs, sizes, PSNRs) of a search result's evaluated points (their JSON)."""
    pts = [Point.from_json(p) for p in evaluated]
    return [p.knobs for p in pts], [p.size_bytes for p in pts], [p.score.psnr_db for p in pts]
