"""The quality–size search of one MLP width: NSGA-II with early stopping, and the exact front.

Paper §3.2.2 (Eq. 6-8: minimize size, maximize quality over the knobs of Table 1) and §3.3
(NSGA-II, population 50, ≤ 20 generations, early stopping on the convergence indicators).
Kept apart as pymoo does: the problem (objectives only, ``KnobProblem``), the algorithm
(``nsga2``), the termination (``SettledTermination``), joined by one seeded ``minimize``.

The exact front (``exact_front``) needs no search: size is a sum of parts that each depend
on their own knobs, and quality only on ``(width, BD, QP, QT)``. For fixed ``(BD, QP, QT)``
every configuration has the same quality, so only the smallest one can be Pareto-optimal:
the smallest texture over ``(CF, CS, PNG-CL)`` plus the smallest geometry over Draco-CL
(with QT 0, implicit texel addressing, the texture's order follows Draco's coder, so the
level is chosen with the texture). The front over all 1.386 million Table 1
configurations of a width (1.66 million with QT 0) is therefore the front of
8 × 9 × 6 = 432 candidates, built from 3 × 4,400 texture and 378 geometry encodes shared
by every width.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from nerfhub.cache.knobs import IMPLICIT_QT, KNOB_NAMES, KNOB_RANGES, Knobs, knob_values
from nerfhub.errors import InputError
from nerfhub.offline.encode.encoders import atlas_layout
from nerfhub.offline.profile.memo import VariantCosts
from nerfhub.offline.profile.pareto import (
    Indicators,
    as_points,
    front_indices,
    hypervolume,
    indicators,
)
from nerfhub.offline.profile.quality import QualityScore

#: the order of the decision variables (Table 1 without the width, which is fixed per run)
KNOB_ORDER = KNOB_NAMES
#: each decision variable is an index into its knob's values (Table 1's range, and for
#: ``qt`` the implicit texel addressing 0 before it: ``knob_values``)
KNOB_VALUES = {k: knob_values(k) for k in KNOB_ORDER}


#: the objectives of a configuration the representation cannot take (dominated by all)
UNAVAILABLE = (1e15, 1e6)


def row_knobs(width: int, row: NDArray[np.int64]) -> Knobs:
    """The knobs of one decision vector (indices into ``KNOB_VALUES``)."""
    return Knobs(width, *(KNOB_VALUES[k][int(i)] for k, i in zip(KNOB_ORDER, row, strict=True)))


def knobs_row(k: Knobs) -> list[int]:
    """The decision vector of ``k`` (``row_knobs``'s inverse, the width aside)."""
    return [KNOB_VALUES[n].index(getattr(k, n)) for n in KNOB_ORDER]


def warm_start_rows(
    knobs: Sequence[Knobs], sizes: Sequence[int], psnrs: Sequence[float]
) -> list[list[int]]:
    """The decision vectors of a finished width's non-dominated configurations (by size
    ascending): the next width's NSGA-II starts from them (``SearchConfig.warm_start``)."""
    idx = front_indices(as_points(list(sizes), list(psnrs)))
    return [knobs_row(knobs[int(i)]) for i in idx]


def exchange_rows(
    widths: Mapping[int, tuple[Sequence[Knobs], Sequence[int], Sequence[float]]],
) -> dict[int, list[list[int]]]:
    """Per width, the decision vectors worth evaluating there after every width's search:
    each other width's non-dominated configurations (knobs, width aside) whose quality key
    ``(BD, QP, QT)`` this width never evaluated, in key order (``widths``: per width, its
    evaluated knobs, sizes and PSNRs).

    Beyond the paper. The searches leave each width's front a sample: one width may never
    try a quality key that another found on its front and that would make its own smallest
    variant at the baseline's quality smaller (docs/profiling.md § The search). Texture
    and geometry sizes are the same at every width (the memo has them), so a transferred
    configuration costs one quality score of its key — a handful per width."""
    keys = {w: {(k.bd, k.qp, k.qt) for k in kn} for w, (kn, _, _) in widths.items()}
    fronts = {
        w: [kn[int(i)] for i in front_indices(as_points(list(sz), list(q)))]
        for w, (kn, sz, q) in widths.items()
    }
    out: dict[int, list[list[int]]] = {}
    for w in widths:
        rows = {
            tuple(knobs_row(k)): (k.bd, k.qp, k.qt)
            for v, front in fronts.items()
            if v != w
            for k in front
            if (k.bd, k.qp, k.qt) not in keys[w]
        }
        out[w] = [list(r) for r in sorted(rows, key=lambda r: (rows[r], r))]
    return out


def initial_rows(start: Sequence[Sequence[int]], config: SearchConfig) -> NDArray[np.int64]:
    """NSGA-II's first population: the distinct rows of ``start`` (the first ``pop_size``)
    filled up with seeded random rows, duplicates removed (so it may hold a few fewer than
    ``pop_size``: pymoo's first generation is then that size)."""
    hi = np.array([len(KNOB_VALUES[k]) for k in KNOB_ORDER])
    prev = np.asarray(start, np.int64).reshape(-1, len(KNOB_ORDER))
    _, first = np.unique(prev, axis=0, return_index=True)
    prev = prev[np.sort(first)][: config.pop_size]  # distinct rows, in their order
    if np.any(prev < 0) or np.any(prev >= hi):
        raise InputError("a warm-start row indexes outside the knobs' values")
    rng = np.random.default_rng(config.seed)
    fill = rng.integers(0, hi, size=(config.pop_size - len(prev), len(KNOB_ORDER)))
    return np.unique(np.vstack([prev, fill]), axis=0)


@dataclass(frozen=True)
class SearchConfig:
    """NSGA-II settings (paper §3.3.2)."""

    #: population size ("following common practice, we set the population size to 50")
    pop_size: int = 50
    #: generation cap ("we find 20 to be a sufficient number of generations")
    max_generations: int = 20
    #: stop once every indicator has stayed within ``rtol`` for this many generations
    patience: int = 3
    rtol: float = 1e-3
    #: DBSCAN neighbourhood (MB / dB) of the cluster-count indicator
    dbscan_eps: float = 1.0
    seed: int = 0
    #: beyond the paper: after the search, the quality keys whose best size cut by this
    #: fraction would be non-dominated get smaller encodings of the same pixels
    #: (``polish``); 0 is the paper's search alone
    polish_slack: float = 0.1
    #: beyond the paper (§3.3.1 searches every width independently, in parallel): the
    #: widths are searched one after another, widest first, each starting from the front of
    #: the one before it (``warm_start_rows``) instead of a random population. A width's
    #: good knobs are mostly good for its neighbour (the knobs set texture and geometry
    #: encodings that every width shares), so the later widths settle in about half the
    #: generations at hypervolumes close to the independent searches' (docs/profiling.md
    #: § The search).
    #: False restores the paper's independent (and parallel) widths (``--cold-widths``).
    warm_start: bool = True
    #: beyond the paper: after the searches, every width also scores the configurations
    #: of the other widths' fronts whose quality keys it never tried (``exchange_rows``)
    exchange: bool = True

    def __post_init__(self) -> None:
        if self.pop_size < 4 or self.max_generations < 1 or self.patience < 1:
            raise InputError("NSGA-II needs pop_size >= 4, max_generations >= 1, patience >= 1")
        if not (0 <= self.rtol < 1) or self.dbscan_eps <= 0:
            raise InputError("rtol must be in [0, 1) and dbscan_eps > 0")
        if not (0 <= self.polish_slack < 1):
            raise InputError(f"polish_slack must be in [0, 1), got {self.polish_slack}")


@dataclass
class Evaluated:
    """Every configuration evaluated so far, in evaluation order."""

    knobs: list[Knobs] = field(default_factory=list)
    sizes: list[int] = field(default_factory=list)
    scores: list[QualityScore] = field(default_factory=list)

    def add(self, k: Knobs, size: int, score: QualityScore) -> None:
        self.knobs.append(k)
        self.sizes.append(size)
        self.scores.append(score)

    def points(self) -> NDArray[np.float64]:
        return as_points(self.sizes, [s.psnr_db for s in self.scores])

    def __len__(self) -> int:
        return len(self.knobs)


def evaluate_batch(
    width: int, rows: NDArray[np.int64], costs: VariantCosts, seen: Evaluated, threads: int = 2
) -> NDArray[np.float64]:
    """Objectives ``(size, −PSNR)`` of knob rows, evaluated in ``(QP, QT)`` order so that
    each mesh is rasterized once per batch (``QualityEvaluator`` caches pass 1).

    The batch's encodes run first, ``threads`` at a time, and the meshes its new quality
    scores need are decoded ``threads`` at a time just before their turn."""
    out = np.zeros((len(rows), 2))
    qi, ti = KNOB_ORDER.index("qp"), KNOB_ORDER.index("qt")
    knobs = [row_knobs(width, r) for r in rows]
    order = []
    for i in np.lexsort((rows[:, ti], rows[:, qi])):
        if not costs.allows(knobs[i]):
            out[i] = UNAVAILABLE  # qt 0 needs a patch layout and a coder it allows
        else:
            order.append(int(i))
    costs.prefetch([knobs[i] for i in order], threads)
    groups: dict[tuple[int, int], list[Knobs]] = {}
    for i in order:
        groups.setdefault((knobs[i].qp, knobs[i].qt), []).append(knobs[i])
    geometries = list(groups)
    for i in order:
        k = knobs[i]
        g = geometries.index((k.qp, k.qt))
        if k is groups[geometries[g]][0] and g % threads == 0:  # this pair's pass 1, at once
            costs.prepare_quality(
                width, [x for h in geometries[g : g + threads] for x in groups[h]], threads
            )
        size = costs.size(k)
        score = costs.quality(width, k.bd, k.qp, k.qt)
        seen.add(k, size, score)
        out[i] = (size, -score.psnr_db)
    return out


def _problem_class() -> type:
    from pymoo.core.problem import Problem

    class KnobProblem(Problem):
        """Seven integer knobs of one width → (size in bytes, −PSNR in dB)."""

        def __init__(self, width: int, costs: VariantCosts, seen: Evaluated) -> None:
            lo = [0] * len(KNOB_ORDER)
            hi = [len(KNOB_VALUES[k]) - 1 for k in KNOB_ORDER]
            super().__init__(n_var=len(KNOB_ORDER), n_obj=2, xl=lo, xu=hi, vtype=int)
            self.width, self.costs, self.seen = width, costs, seen

        def _evaluate(self, x: Any, out: dict[str, Any], *args: Any, **kwargs: Any) -> None:
            rows = np.rint(np.asarray(x, np.float64)).astype(np.int64)
            out["F"] = evaluate_batch(self.width, rows, self.costs, self.seen)

    return KnobProblem


def nsga2(pop_size: int, start: NDArray[np.int64] | None = None) -> Any:
    """NSGA-II for integer knobs (pymoo with rounding repair, docs/facts.md § pymoo), from a random
    first population or from the rows ``start`` (``initial_rows``)."""
    from pymoo.algorithms.moo.nsga2 import NSGA2
    from pymoo.operators.crossover.sbx import SBX
    from pymoo.operators.mutation.pm import PM
    from pymoo.operators.repair.rounding import RoundingRepair
    from pymoo.operators.sampling.rnd import IntegerRandomSampling

    return NSGA2(
        pop_size=pop_size,
        sampling=IntegerRandomSampling() if start is None else start.astype(np.float64),
        crossover=SBX(prob=0.9, eta=15, vtype=float, repair=RoundingRepair()),
        mutation=PM(eta=20, vtype=float, repair=RoundingRepair()),
        eliminate_duplicates=True,
    )


def _termination_class() -> type:
    from pymoo.core.termination import Termination

    class SettledTermination(Termination):
        """Stop at ``max_generations``, or earlier once the paper's indicators (§3.3.2:
        hypervolume, max/min quality and size, DBSCAN clusters) have all settled."""

        def __init__(
            self,
            seen: Evaluated,
            ref_size: float,
            config: SearchConfig,
            on_generation: Callable[[Indicators], None] | None = None,
        ) -> None:
            super().__init__()
            self.seen, self.ref_size, self.config = seen, ref_size, config
            self.history: list[Indicators] = []
            self.on_generation = on_generation

        def _update(self, algorithm: Any) -> float:
            gen = int(algorithm.n_iter)
            ind = indicators(
                self.seen.points(), self.ref_size, generation=gen, eps=self.config.dbscan_eps
            )
            self.history.append(ind)
            if self.on_generation is not None:
                self.on_generation(ind)
            if gen >= self.config.max_generations:
                return 1.0
            p = self.config.patience
            h = self.history
            if len(h) > p and all(
                h[-1 - i].settled_against(h[-2 - i], self.config.rtol) for i in range(p)
            ):
                return 1.0
            return gen / self.config.max_generations

    return SettledTermination


@dataclass
class SearchResult:
    width: int
    seen: Evaluated
    history: list[Indicators]
    seconds: float
    #: configurations ``polish`` added after the search (smaller ones of known quality)
    polished: int = 0

    @property
    def generations(self) -> int:
        return self.history[-1].generation if self.history else 0

    def front(self) -> list[int]:
        """Indices into ``seen`` of its non-dominated configurations, by size ascending."""
        return [int(i) for i in front_indices(self.seen.points())]

    def hypervolume(self, ref_size: float) -> float:
        pts = self.seen.points()
        return hypervolume(pts[front_indices(pts)], ref_size)


def search_width(
    width: int,
    costs: VariantCosts,
    ref_size: float,
    config: SearchConfig,
    on_generation: Callable[[Indicators], None] | None = None,
    start: Sequence[Sequence[int]] | None = None,
) -> SearchResult:
    """NSGA-II over the knobs of one width (paper §3.3); deterministic for a seed and
    ``start`` (the rows of a warm start, ``warm_start_rows``; None: a random population)."""
    from pymoo.optimize import minimize

    t0 = time.perf_counter()
    seen = Evaluated()
    problem = _problem_class()(width, costs, seen)
    termination = _termination_class()(seen, ref_size, config, on_generation)
    minimize(
        problem,
        nsga2(config.pop_size, None if start is None else initial_rows(start, config)),
        termination,
        seed=config.seed,
        verbose=False,
        copy_termination=False,  # the termination reads `seen`, shared with the problem
    )
    added = polish(width, costs, seen, config.polish_slack) if config.polish_slack > 0 else 0
    return SearchResult(width, seen, list(termination.history), time.perf_counter() - t0, added)


def polish(width: int, costs: VariantCosts, seen: Evaluated, slack: float, threads: int = 2) -> int:
    """Smaller configurations of the quality keys near the front, added to ``seen``.

    Beyond the paper (§3.3 searches all knobs with NSGA-II alone): quality depends on
    ``(width, BD, QP, QT)`` only, and size is a sum of a texture part over
    ``(BD, CF, CS, PNG-CL, layout)`` and a geometry part over ``(QP, QT, Draco-CL)``
    (the exact front's separability, below). NSGA-II finds the quality keys well but
    leaves bytes on the size-only knobs: its smallest variant of a quality key can be
    several percent larger than the key allows (docs/profiling.md § The search).

    For every quality key whose best seen size cut by ``slack`` would be non-dominated:
    (1) its parts are recombined from what the search encoded — the smallest texture seen
    for its ``(BD, layout)`` with each Draco level seen for its ``(QP, QT)`` (memo reads
    only); (2) for the ``(BD, layout)`` of the keys then on the front, every PNG filter
    is tried with the smallest texture's strategy and level (≤ 10 texture encodes each,
    ``threads`` at a time), and (1) is repeated. A configuration smaller than its key's
    best is added with the key's memoized quality: no rendering. (A full coordinate
    descent over the four size-only knobs finds no more and costs many more texture
    encodes.) Returns how many were added."""
    best: dict[tuple[int, int, int], tuple[int, Knobs, QualityScore]] = {}
    for k, size, score in zip(seen.knobs, seen.sizes, seen.scores, strict=True):
        key = (k.bd, k.qp, k.qt)
        if key not in best or size < best[key][0]:
            best[key] = (size, k, score)
    if not best:
        return 0
    pts = seen.points()
    front = pts[front_indices(pts)]
    near = []
    for key, (size, _, score) in best.items():
        s, q = (1.0 - slack) * size, score.psnr_db
        if not np.any(
            (front[:, 0] <= s) & (front[:, 1] >= q) & ((front[:, 0] < s) | (front[:, 1] > q))
        ):
            near.append(key)
    near.sort()
    # what the search encoded: texture knobs per (BD, layout), Draco levels per (QP, QT)
    textures: dict[tuple[int, int], set[tuple[int, int, int]]] = {}
    levels: dict[tuple[int, int], set[int]] = {}
    for k in seen.knobs:
        textures.setdefault((k.bd, atlas_layout(k)), set()).add((k.cf, k.cs, k.png_cl))
        levels.setdefault((k.qp, k.qt), set()).add(k.draco_cl)

    def smallest_texture(bd: int, layout: int) -> tuple[int, int, int] | None:
        opts = textures.get((bd, layout))
        if not opts:
            return None
        return min(opts, key=lambda t: (costs.texture_bytes(bd, t[0], t[1], t[2], layout), t))

    def recombine() -> int:
        added = 0
        for bd, qp, qt in near:
            cands = []
            for cl in sorted(levels[(qp, qt)]):
                layout = atlas_layout(Knobs(width, bd, 0, 0, 0, qp, qt, cl))
                tex = smallest_texture(bd, layout)
                if tex is not None:
                    cands.append(Knobs(width, bd, *tex, qp, qt, cl))
            if not cands:
                continue
            size, k = min(((costs.size(k), k) for k in cands), key=lambda t: (t[0], t[1].id))
            if size < best[(bd, qp, qt)][0]:
                best[(bd, qp, qt)] = (size, k, best[(bd, qp, qt)][2])
                seen.add(k, size, best[(bd, qp, qt)][2])
                added += 1
        return added

    added = recombine()
    pts = seen.points()
    on_front = sorted({(seen.knobs[i].bd, atlas_layout(seen.knobs[i])) for i in front_indices(pts)})
    trials = []
    for bd, layout in on_front:
        tex = smallest_texture(bd, layout)
        if tex is not None:
            trials += [(bd, cf, tex[1], tex[2], layout) for cf in knob_values("cf")]
    costs.prefetch_texture_keys(trials, threads)
    for bd, cf, cs, cl, layout in trials:
        textures[(bd, layout)].add((cf, cs, cl))
    return added + recombine()


# -- the exact front ----------------------------------------------------------------------
def texture_grid() -> list[tuple[int, int, int, int]]:
    """Every (BD, CF, CS, PNG-CL): 8 · 11 · 5 · 10 = 4,400 texture encodings."""
    r = KNOB_RANGES
    return [
        (bd, cf, cs, cl)
        for bd, cf, cs, cl in itertools.product(
            *(range(r[k][0], r[k][1] + 1) for k in ("bd", "cf", "cs", "png_cl"))
        )
    ]


def geometry_grid() -> list[tuple[int, int, int]]:
    """Every (QP, QT, Draco-CL): 9 · 6 · 7 = 378 geometry encodings (QT 0 included)."""
    return [
        (qp, qt, cl)
        for qp, qt, cl in itertools.product(*(knob_values(k) for k in ("qp", "qt", "draco_cl")))
    ]


@dataclass
class ExactFront:
    width: int
    candidates: Evaluated  # the 360 smallest-per-quality-key configurations
    seconds: float

    def front(self) -> list[int]:
        return [int(i) for i in front_indices(self.candidates.points())]

    def hypervolume(self, ref_size: float) -> float:
        pts = self.candidates.points()
        return hypervolume(pts[front_indices(pts)], ref_size)


def exact_front(width: int, costs: VariantCosts) -> ExactFront:
    """The exhaustive front of one width through separability (module docstring)."""
    t0 = time.perf_counter()
    # the smallest texture per (BD, atlas layout): -1 trained order (explicit UVs), 0/1 the
    # order of Draco's sequential / edgebreaker coder (QT 0: patch slot k = decoded triangle k)
    best_tex: dict[tuple[int, int], tuple[int, tuple[int, int, int, int]]] = {}
    for layout in costs.atlas_layouts:
        for tkey in texture_grid():
            size = costs.texture_bytes(*tkey, layout)
            key = (tkey[0], layout)
            if key not in best_tex or size < best_tex[key][0]:
                best_tex[key] = (size, tkey)
    # the smallest geometry + texture per (QP, QT, BD): with QT 0 the texture depends on
    # the Draco level's coder, so the level is chosen with it
    cands = Evaluated()
    qts = [q for q in knob_values("qt") if costs.implicit_supported or q != IMPLICIT_QT]
    for qp, qt in itertools.product(knob_values("qp"), qts):
        for bd in knob_values("bd"):
            best: tuple[int, Knobs] | None = None
            for cl in knob_values("draco_cl"):
                k0 = Knobs(width, bd, 0, 0, 0, qp, qt, cl)
                if not costs.allows(k0):
                    continue
                _, tex = best_tex[(bd, atlas_layout(k0))]
                k = Knobs(width, bd, tex[1], tex[2], tex[3], qp, qt, cl)
                size = costs.size(k)
                if best is None or size < best[0]:
                    best = (size, k)
            assert best is not None
            cands.add(best[1], best[0], costs.quality(width, bd, qp, qt))
    return ExactFront(width, cands, time.perf_counter() - t0)
