"""Profiling a trained scene: one quality–size front per MLP width (paper §3.3).

``profile_scene`` samples the views (§3.3.2), renders the highest-quality references,
scores the baseline, then runs one NSGA-II search per width — by default one after another,
widest first, each warm-started from the front before it (beyond the paper:
``SearchConfig.warm_start``); with ``warm_start`` off, the widths as parallel jobs
(MLP-based parallelism, §3.3.1) on a Dask cluster or local worker processes
(``offline/runtime/distributed.py``) — and, with ``exact``, the exhaustive front of every width for
comparison (``offline/profile/search.py`` says why 360 candidates suffice). Evaluations go through
one memo on disk (``offline/profile/memo.py``) that every worker shares, so an interrupted run — or
a job whose worker was lost and which the cluster re-runs — resumes where it stopped: the
seeded searches replay and every configuration already evaluated is a lookup.
"""

from __future__ import annotations

import multiprocessing
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from nerfhub.cache.knobs import Knobs, baseline_knobs
from nerfhub.errors import InputError
from nerfhub.offline.data.camera import Camera
from nerfhub.offline.profile.memo import Memo, VariantCosts, memo_folder, representation_fingerprint
from nerfhub.offline.profile.pareto import Indicators, thin_front
from nerfhub.offline.profile.quality import (
    DEFAULT_VIEWS,
    QualityEvaluator,
    QualityScore,
    reference_images,
    sample_views,
)
from nerfhub.offline.profile.search import (
    KNOB_ORDER,
    Evaluated,
    SearchConfig,
    evaluate_batch,
    exact_front,
    exchange_rows,
    geometry_grid,
    search_width,
    texture_grid,
    warm_start_rows,
)
from nerfhub.offline.runtime.distributed import IN_PROCESS_UP_TO_CPUS, Jobs, report
from nerfhub.offline.scene.representation import Representation

#: the most variants a width keeps in the store (issue 4: ≤ 60 per width)
MAX_VARIANTS = 60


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


@dataclass(frozen=True)
class ProfileConfig:
    search: SearchConfig = field(default_factory=SearchConfig)
    #: training views sampled for quality (paper §3.3.2: 10 suffice)
    views: int = DEFAULT_VIEWS
    #: local worker processes; 0 = ``auto_workers`` (one per job that can run at once, at
    #: most the CPU count; this process on 1-2 CPUs); 1 = in this process (ignored when
    #: the jobs run on a given Dask cluster)
    workers: int = 0
    #: compute the exhaustive front of every width too
    exact: bool = False
    max_variants: int = MAX_VARIANTS

    def __post_init__(self) -> None:
        if self.views < 1 or self.workers < 0 or self.max_variants < 2:
            raise InputError("views must be >= 1, workers >= 0 and max_variants >= 2")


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


# -- the evaluation context (built once per process) ---------------------------------------
@dataclass(frozen=True)
class _Spec:
    model_dir: str
    baseline_dir: str | None
    cameras: list[Camera]
    references: list[np.ndarray]
    ground_truth: list[np.ndarray] | None
    memo_dir: str


class _Context:
    def __init__(self, spec: _Spec) -> None:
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


_CTX: _Context | None = None
_SINK: Callable[[tuple[Any, ...]], None] | None = None
_CONTEXTS: dict[str, _Context] = {}  # per worker process: one per profiled model and views


def _report(msg: tuple[Any, ...]) -> None:
    if _SINK is not None:
        _SINK(msg)


def _worker_job(spec: _Spec, task: tuple[Any, ...], topic: str) -> Any:
    """``_job`` on a Dask worker: the context is built once per worker and memo."""
    global _CTX, _SINK
    ctx = _CONTEXTS.get(spec.memo_dir)
    if ctx is None:
        ctx = _CONTEXTS[spec.memo_dir] = _Context(spec)
    _CTX, _SINK = ctx, lambda msg: report(topic, msg)
    try:
        with one_blas_thread():
            return _job(task)
    finally:
        _CTX, _SINK = None, None


def _job(task: tuple[Any, ...]) -> Any:
    """One unit of parallel work, run in a worker (or in-process with one worker)."""
    assert _CTX is not None
    kind = task[0]
    if kind == "textures":  # every texture encoding of one bit depth, into the memo
        # in every atlas layout the exact front reads (explicit UVs; with one texel per
        # triangle, Draco's two coders' orders too): encoded here in threads, not one by
        # one in the first width's exact front
        layouts = (-1, 0, 1) if _CTX.costs.implicit_supported else (-1,)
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
        points = _points(res.seen)
        for i in _stored(points, max_variants)[1]:  # the kept variants' SSIMs, here in the worker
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
        pts = _points(ex.candidates)
        return {
            "front": [pts[i].to_json() for i in ex.front()],
            "seconds": ex.seconds,
            "candidates": len(pts),
        }
    raise ValueError(f"unknown profiling task {kind!r}")


def _points(seen: Evaluated) -> list[Point]:
    return [Point(k, s, q) for k, s, q in zip(seen.knobs, seen.sizes, seen.scores, strict=True)]


def _stored(points: Sequence[Point], max_variants: int) -> tuple[list[int], list[int]]:
    """Indices into ``points`` of their Pareto front and of the front's thinned subset the
    store keeps (``max_variants`` at most)."""
    from nerfhub.offline.profile.pareto import front_indices

    pts = np.array([[p.size_bytes, p.score.psnr_db] for p in points], np.float64)
    front = [int(i) for i in front_indices(pts)]
    keep = thin_front(pts[front], max_variants)
    return front, [front[int(i)] for i in keep]


# -- the whole scene ------------------------------------------------------------------------
def load_ground_truth(rep: Representation, cameras_idx: Sequence[int]) -> list[np.ndarray] | None:
    """The training images of the sampled views at the representation's resolution, when
    the dataset it was trained from is still where its metadata says."""
    from nerfhub.offline.data.load import load_dataset

    data = rep.metadata.get("dataset")
    if not data or not Path(str(data)).exists():
        return None
    factor = int(rep.metadata.get("downscale", 1))
    ds = load_dataset(str(data), splits=("train",), downscale=factor)
    split = ds.split("train")
    assert split.images is not None
    return [np.asarray(split.images[i], np.float32) for i in cameras_idx]


ProgressFn = Callable[[str, int, int], None]


def profile_scene(
    model_dir: Path | str,
    baseline_dir: Path | str | None,
    work_dir: Path | str,
    config: ProfileConfig = ProfileConfig(),
    *,
    progress: ProgressFn | None = None,
    log: Callable[[str], None] = print,
    jobs: Jobs | None = None,
) -> SceneProfile:
    """Profile every width of a trained model (and score its baseline).

    ``progress(what, done, total)`` is called as generations and exact parts complete.
    The per-width jobs run on ``jobs`` when given, else on a ``LocalCluster`` of
    ``config.workers`` processes for the duration, or in this process with one worker.
    """
    with one_blas_thread():
        return _profile_scene(model_dir, baseline_dir, work_dir, config, progress, log, jobs)


def _profile_scene(
    model_dir: Path | str,
    baseline_dir: Path | str | None,
    work_dir: Path | str,
    config: ProfileConfig,
    progress: ProgressFn | None,
    log: Callable[[str], None],
    jobs: Jobs | None,
) -> SceneProfile:
    t0 = time.perf_counter()
    model = Representation.load(model_dir)
    frames = model.frames_of("train")
    views = sample_views([f.camera for f in frames], config.views, config.search.seed)
    cameras = [frames[i].camera for i in views]
    refs = reference_images(model, cameras)
    gt = load_ground_truth(model, views)
    fps = [representation_fingerprint(model_dir)]
    if baseline_dir is not None:
        fps.append(representation_fingerprint(baseline_dir))
    memo_dir = memo_folder(Path(work_dir), "+".join(fps), views)
    spec = _Spec(
        str(model_dir),
        None if baseline_dir is None else str(baseline_dir),
        cameras,
        refs,
        gt,
        str(memo_dir),
    )
    ctx = _Context(spec)
    try:
        return _profile(ctx, spec, views, model, config, progress, log, t0, jobs)
    finally:
        ctx.memo.close()


def _profile(
    ctx: _Context,
    spec: _Spec,
    views: list[int],
    model: Representation,
    config: ProfileConfig,
    progress: ProgressFn | None,
    log: Callable[[str], None],
    t0: float,
    jobs: Jobs | None,
) -> SceneProfile:
    widths = model.widths

    # the baseline (paper §5: MobileNeRF's width 16, lossless PNG, Draco 14/14)
    if ctx.baseline_costs is not None:
        bc = ctx.baseline_costs
        bk = baseline_knobs(bc.rep.widths[0])
    else:  # no baseline trained: the model's narrowest width with the baseline encoding
        bc = ctx.costs
        bk = baseline_knobs(widths[0])
    baseline = Point(bk, bc.size(bk), bc.quality(bk.width, bk.bd, bk.qp, bk.qt, with_ssim=True))
    log(
        f"baseline: {baseline.size_bytes / 1e6:.2f} MB, {baseline.score.psnr_db:.2f} dB vs "
        f"the reference"
    )

    exact_tasks: list[tuple[Any, ...]] = []
    if config.exact:
        exact_tasks = [("textures", bd) for bd in range(1, 9)] + [
            ("geometry", qp) for qp in range(6, 15)
        ]
    # warm-started searches run one at a time: workers then only help the exact parts
    searches_at_once = 1 if config.search.warm_start else len(widths)
    n_workers = config.workers or auto_workers(searches_at_once + len(exact_tasks))
    if jobs is None:
        log(
            f"profiling {len(widths)} widths "
            + ("in this process" if n_workers <= 1 else f"in {n_workers} worker processes")
            + f" ({model.mesh.n_faces:,} triangles)"
        )
    # widest first: with a warm start each later width starts from the front before it
    tasks: list[tuple[Any, ...]] = [
        ("search", w, float(baseline.size_bytes), config.search, config.max_variants, None)
        for w in reversed(widths)
    ]
    results, exact_results = _run(
        spec,
        ctx,
        tasks,
        exact_tasks,
        [("exact", w) for w in widths] if config.exact else [],
        n_workers,
        config.search.max_generations,
        progress,
        jobs,
    )

    exchanged = dict.fromkeys(widths, 0)
    if config.search.exchange and len(widths) > 1:
        exchanged = _exchange(ctx.costs, results, widths, log)

    out: dict[int, WidthProfile] = {}
    for w in widths:
        r = results[w]
        evaluated = [Point.from_json(p) for p in r["evaluated"]]
        pts = np.array([[p.size_bytes, p.score.psnr_db] for p in evaluated], np.float64)
        from nerfhub.offline.profile.pareto import hypervolume

        front, stored = _stored(evaluated, config.max_variants)
        for i in stored:  # the SSIMs of kept variants the search job did not keep
            p = evaluated[i]
            if p.score.ssim is None:
                k = p.knobs
                q = ctx.costs.quality(w, k.bd, k.qp, k.qt, with_ssim=True)
                evaluated[i] = Point(k, p.size_bytes, q)
        hv = hypervolume(pts[front], baseline.size_bytes)
        exact = None
        if w in exact_results:
            e = exact_results[w]
            epts = np.array([[p["size_bytes"], p["psnr_db"]] for p in e["front"]], np.float64)
            exact = {**e, "hypervolume": hypervolume(epts, baseline.size_bytes)}
        out[w] = WidthProfile(
            w,
            evaluated,
            stored,
            [_indicators(h) for h in r["history"]],
            r["seconds"],
            hv,
            exact,
            exchanged[w],
        )
    return SceneProfile(views, baseline, out, time.perf_counter() - t0, spec.memo_dir)


def _exchange(
    costs: VariantCosts, results: dict[int, Any], widths: Sequence[int], log: Callable[[str], None]
) -> dict[int, int]:
    """Every width scores the other widths' front configurations of quality keys it never
    tried (``search.exchange_rows``), added to its evaluated points in ``results``; here
    in this process, after the searches (a few scores per width). Returns how many per
    width."""
    rows = exchange_rows({w: _columns(results[w]["evaluated"]) for w in widths})
    t0 = time.perf_counter()
    added: dict[int, int] = {}
    for w in widths:
        seen = Evaluated()
        if rows[w]:
            evaluate_batch(w, np.array(rows[w], np.int64), costs, seen)
        results[w]["evaluated"] = results[w]["evaluated"] + [p.to_json() for p in _points(seen)]
        added[w] = len(seen)
    log(
        "across widths: "
        + ", ".join(f"w{w} +{added[w]}" for w in widths)
        + f" configurations of the other fronts' quality keys ({time.perf_counter() - t0:.0f} s)"
    )
    return added


def _indicators(obj: dict[str, Any]) -> Indicators:
    return Indicators(**obj)


def _warm(
    task: tuple[Any, ...], done: dict[int, Any], order: list[tuple[Any, ...]]
) -> tuple[Any, ...]:
    """A search task starting from the front of the search before it in ``order`` (its
    result in ``done``; the first one starts cold): ``SearchConfig.warm_start``."""
    i = order.index(task)
    if i == 0:
        return task
    start = warm_start_rows(*_columns(done[order[i - 1][1]]["evaluated"]))
    return (*task[:-1], start)


def _columns(evaluated: Sequence[dict[str, Any]]) -> tuple[list[Knobs], list[int], list[float]]:
    """(knobs, sizes, PSNRs) of a search result's evaluated points (their JSON)."""
    pts = [Point.from_json(p) for p in evaluated]
    return [p.knobs for p in pts], [p.size_bytes for p in pts], [p.score.psnr_db for p in pts]


def _run(
    spec: _Spec,
    ctx: _Context,
    searches: list[tuple[Any, ...]],
    exact_parts: list[tuple[Any, ...]],
    exact_fronts: list[tuple[Any, ...]],
    n_workers: int,
    max_gen: int,
    progress: ProgressFn | None,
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
                results[t[1]] = _job(_warm(t, results, searches) if chained else t)
            for t in exact_parts:
                _job(t)
            for t in exact_fronts:
                exact[t[1]] = _job(t)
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


__all__ = ["KNOB_ORDER", "ProfileConfig", "SceneProfile", "WidthProfile", "profile_scene"]
