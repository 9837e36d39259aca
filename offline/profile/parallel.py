"""Profiling's units of work and where they run: MLP-based parallelism (paper §3.3.1).

A task is a tuple naming one unit of work: one width's NSGA-II search
(``"search"``), or a part of the exact fronts (every texture encoding of one bit depth,
every geometry encoding of one QP, one width's exact front). ``run_tasks`` runs them in this
process, or as jobs on a Dask cluster or local worker processes
(``offline/runtime/distributed.py``): independent searches all at once, warm-started ones
one after another (each starts from the front before it), the exact parts beside them.
Each worker builds its ``EvalContext`` (the model, the memo, the quality evaluator) once
per profiled model from an ``EvalSpec``; every evaluation goes through the one memo on disk
(``offline/profile/memo.py``) that all workers share, so a job re-run on a lost worker
replays its seeded search from lookups. Every process computes on one BLAS thread
(``one_blas_thread``), so a profile never depends on where its jobs ran.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from nerfhub.offline.data.camera import Camera
from nerfhub.offline.profile.memo import Memo, VariantCosts
from nerfhub.offline.profile.quality import QualityEvaluator
from nerfhub.offline.profile.results import Point, columns_of, points_of, stored_indices
from nerfhub.offline.profile.search import (
    exact_front,
    geometry_grid,
    search_width,
    texture_grid,
    warm_start_rows,
)
from nerfhub.offline.runtime.distributed import IN_PROCESS_UP_TO_CPUS, Jobs, report
from nerfhub.offline.runtime.progress import SearchProgress
from nerfhub.offline.scene.representation import Representation


@contextmanager
def one_blas_thread() -> Iterator[None]:
    """Profiling's arithmetic on one BLAS thread, in this process and in every worker.

    OpenBLAS's float32 matrix products (the MLP of every quality score and reference
    render) round differently with the thread count on some CPUs (docs/facts.md), and
    Dask's workers run on one thread while this process has every core: a profile must not
    depend on where its jobs ran (resumed, re-run on a lost worker, in-process or on a
    cluster). One thread costs a little of a score's time."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        yield


def auto_workers(n_jobs: int, cpus: int | None = None) -> int:
    """The default number of profiling processes (``ProfileConfig.workers`` 0): one per
    job that can run at once (each width's search when they are independent) up to the CPU
    count, or this process on a machine of ``IN_PROCESS_UP_TO_CPUS``."""
    cpus = multiprocessing.cpu_count() if cpus is None else cpus
    if cpus <= IN_PROCESS_UP_TO_CPUS:
        return 1
    return max(1, min(n_jobs, cpus))


# -- the evaluation context (built once per process) ---------------------------------------


@dataclass(frozen=True)
class EvalSpec:
    """What a process needs to build its ``EvalContext``: small enough to ship to workers."""

    model_dir: str
    baseline_dir: str | None
    cameras: list[Camera]
    references: list[np.ndarray]
    ground_truth: list[np.ndarray] | None
    memo_dir: str


class EvalContext:
    """The profiled model (and its baseline), the shared memo and their variant costs."""

    def __init__(self, spec: EvalSpec) -> None:
        self.spec = spec
        self.memo = Memo(spec.memo_dir)
        self.model = Representation.load(spec.model_dir)
        gb = Path(spec.memo_dir) / "gbuffers"
        self.costs = VariantCosts(
            self.model,
            self.memo,
            QualityEvaluator(
                self.model,
                spec.cameras,
                spec.references,
                spec.ground_truth,
                gbuffer_dir=gb / "model",
            ),
        )
        self.baseline_costs: VariantCosts | None = None
        if spec.baseline_dir is not None:
            base = Representation.load(spec.baseline_dir)
            self.baseline_costs = VariantCosts(
                base,
                self.memo,
                QualityEvaluator(
                    base,
                    spec.cameras,
                    spec.references,
                    spec.ground_truth,
                    gbuffer_dir=gb / "baseline",
                ),
                prefix="baseline",
            )


_CTX: EvalContext | None = None
_SINK: Callable[[tuple[Any, ...]], None] | None = None
_CONTEXTS: dict[str, EvalContext] = {}  # per worker process: one per profiled model and views


def _report(msg: tuple[Any, ...]) -> None:
    if _SINK is not None:
        _SINK(msg)


def _worker_job(spec: EvalSpec, task: tuple[Any, ...], topic: str) -> Any:
    """``_run_task`` on a Dask worker: the context is built once per worker and memo."""
    global _CTX, _SINK
    ctx = _CONTEXTS.get(spec.memo_dir)
    if ctx is None:
        ctx = _CONTEXTS[spec.memo_dir] = EvalContext(spec)
    _CTX, _SINK = ctx, lambda msg: report(topic, msg)
    try:
        with one_blas_thread():
            return _run_task(task)
    finally:
        _CTX, _SINK = None, None


def _run_task(task: tuple[Any, ...]) -> Any:
    """One unit of parallel work, run in a worker (or in-process with one worker)."""
    assert _CTX is not None
    kind = task[0]
    if kind == "textures":  # every texture encoding of one bit depth, into the memo
        # in every atlas layout the exact front reads (explicit UVs; with one texel per
        # triangle, Draco's two coders' orders too): encoded here in threads, not one by
        # one in the first width's exact front
        layouts = _CTX.costs.atlas_layouts
        keys = [(*t, lay) for lay in layouts for t in texture_grid() if t[0] == task[1]]
        for a in range(0, len(keys), 50):  # in the memo 50 at a time: a killed job resumes
            _CTX.costs.prefetch_texture_keys(keys[a : a + 50])
        _report(("exact-part", 1))
        return None
    if kind == "geometry":  # every geometry encoding of one QP
        for gkey in geometry_grid():
            if gkey[0] == task[1]:
                _CTX.costs.geometry_bytes(*gkey)
        _report(("exact-part", 1))
        return None
    if kind == "search":
        width, ref_size, config, max_variants, start = task[1:]
        res = search_width(
            width,
            _CTX.costs,
            ref_size,
            config,
            on_generation=lambda ind: _report(("gen", width, ind.generation)),
            start=start,
        )
        points = points_of(res.seen)
        _, kept = stored_indices(points, max_variants)
        for i in kept:  # the kept variants' SSIMs, here in the worker
            k = points[i].knobs
            points[i] = Point(
                k, points[i].size_bytes, _CTX.costs.quality(width, k.bd, k.qp, k.qt, with_ssim=True)
            )
        return {
            "evaluated": [p.to_json() for p in points],
            "history": [h.to_json() for h in res.history],
            "seconds": res.seconds,
        }
    if kind == "exact":
        ex = exact_front(task[1], _CTX.costs)
        _report(("exact-part", 1))
        pts = points_of(ex.candidates)
        return {
            "front": [pts[i].to_json() for i in ex.front()],
            "seconds": ex.seconds,
            "candidates": len(pts),
        }
    raise ValueError(f"unknown profiling task {kind!r}")


def _warm(
    task: tuple[Any, ...], done: dict[int, Any], order: list[tuple[Any, ...]]
) -> tuple[Any, ...]:
    """A search task starting from the front of the search before it in ``order`` (its
    result in ``done``; the first one starts cold): ``SearchConfig.warm_start``."""
    i = order.index(task)
    if i == 0:
        return task
    start = warm_start_rows(*columns_of(done[order[i - 1][1]]["evaluated"]))
    return (*task[:-1], start)


def run_tasks(
    spec: EvalSpec,
    ctx: EvalContext,
    searches: list[tuple[Any, ...]],
    exact_parts: list[tuple[Any, ...]],
    exact_fronts: list[tuple[Any, ...]],
    n_workers: int,
    max_gen: int,
    progress: SearchProgress | None,
    jobs: Jobs | None,
) -> tuple[dict[int, Any], dict[int, Any]]:
    """Run the searches (and the exact work: parts first, then the per-width fronts)."""
    global _CTX, _SINK
    prog = progress or (lambda *a: None)
    total_gen = max_gen * len(searches)
    n_exact = len(exact_parts) + len(exact_fronts)
    gens: dict[int, int] = {}
    exact_done = 0

    def handle(msg: tuple[Any, ...]) -> None:
        nonlocal exact_done
        if msg[0] == "gen":
            gens[msg[1]] = msg[2]
            prog("generations", sum(gens.values()), total_gen)
        else:
            exact_done += 1
            prog("exact", exact_done, n_exact)

    results: dict[int, Any] = {}
    exact: dict[int, Any] = {}
    chained = bool(searches) and searches[0][3].warm_start
    if jobs is None and n_workers <= 1:
        _CTX, _SINK = ctx, handle
        try:
            for t in searches:
                results[t[1]] = _run_task(_warm(t, results, searches) if chained else t)
            for t in exact_parts:
                _run_task(t)
            for t in exact_fronts:
                exact[t[1]] = _run_task(t)
        finally:
            _CTX, _SINK = None, None
        return results, exact

    own = jobs is None
    cluster = Jobs.open(None, n_workers) if jobs is None else jobs
    try:
        shared = cluster.share(spec)
        # warm-started searches run one after another (each needs the front before it),
        # beside the exact parts; independent ones all at once (paper §3.3.1)
        parallel = exact_parts + ([] if chained else searches)
        futures = {
            cluster.submit(_worker_job, shared, t, key=f"profile-{t[0]}-{t[1]}"): t
            for t in parallel
        }
        for t in searches if chained else []:
            task = _warm(t, results, searches)
            one = {cluster.submit(_worker_job, shared, task, key=f"profile-search-{t[1]}"): t}
            for _, value in cluster.gather(one, handle):
                results[t[1]] = value
        for t, value in cluster.gather(futures, handle):
            if t[0] == "search":
                results[t[1]] = value
        if exact_fronts:  # after every part: the encodes are memoized, the fronts cheap
            futures = {
                cluster.submit(_worker_job, shared, t, key=f"profile-exact-{t[1]}"): t
                for t in exact_fronts
            }
            for t, value in cluster.gather(futures, handle):
                exact[t[1]] = value
    finally:
        if own:
            cluster.close()
    return results, exact
