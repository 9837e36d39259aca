"""Profiling a trained scene: one quality–size front per MLP width (paper §3.3).

``profile_scene`` samples the views (§3.3.2), renders the highest-quality references,
scores the baseline, then runs one NSGA-II search per width — by default one after another,
widest first, each warm-started from the front before it (beyond the paper:
``SearchConfig.warm_start``); with ``warm_start`` off, the widths as parallel jobs
(MLP-based parallelism, §3.3.1, ``offline/profile/parallel.py``) on a Dask cluster or local
worker processes — and, with ``exact``, the exhaustive front of every width for comparison
(``offline/profile/search.py`` says why 360 candidates suffice). After the searches every
width scores the other widths' front configurations it never tried (``SearchConfig.exchange``).
Evaluations go through one memo on disk (``offline/profile/memo.py``) that every worker
shares, so an interrupted run — or a job whose worker was lost and which the cluster re-runs
— resumes where it stopped: the seeded searches replay and every configuration already
evaluated is a lookup. The records it returns are ``offline/profile/results.py``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from nerfhub.cache.knobs import baseline_knobs
from nerfhub.errors import InputError
from nerfhub.offline.profile.memo import VariantCosts, memo_folder, representation_fingerprint
from nerfhub.offline.profile.parallel import (
    EvalContext,
    EvalSpec,
    auto_workers,
    one_blas_thread,
    run_tasks,
)
from nerfhub.offline.profile.pareto import Indicators, hypervolume
from nerfhub.offline.profile.quality import DEFAULT_VIEWS, reference_images, sample_views
from nerfhub.offline.profile.results import (
    MAX_VARIANTS,
    Point,
    SceneProfile,
    WidthProfile,
    columns_of,
    points_of,
    stored_indices,
)
from nerfhub.offline.profile.search import Evaluated, SearchConfig, evaluate_batch, exchange_rows
from nerfhub.offline.runtime.distributed import Jobs
from nerfhub.offline.runtime.progress import SearchProgress
from nerfhub.offline.scene.representation import Representation


@dataclass(frozen=True)
class ProfileConfig:
    """Settings of ``profile_scene`` (paper §3.3)."""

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


def profile_scene(
    model_dir: Path | str,
    baseline_dir: Path | str | None,
    work_dir: Path | str,
    config: ProfileConfig = ProfileConfig(),
    *,
    progress: SearchProgress | None = None,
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
    progress: SearchProgress | None,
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
    spec = EvalSpec(
        str(model_dir),
        None if baseline_dir is None else str(baseline_dir),
        cameras,
        refs,
        gt,
        str(memo_dir),
    )
    ctx = EvalContext(spec)
    try:
        return _profile(ctx, spec, views, model, config, progress, log, t0, jobs)
    finally:
        ctx.memo.close()


def _profile(
    ctx: EvalContext,
    spec: EvalSpec,
    views: list[int],
    model: Representation,
    config: ProfileConfig,
    progress: SearchProgress | None,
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
    results, exact_results = run_tasks(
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
        front, stored = stored_indices(evaluated, config.max_variants)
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
    rows = exchange_rows({w: columns_of(results[w]["evaluated"]) for w in widths})
    t0 = time.perf_counter()
    added: dict[int, int] = {}
    for w in widths:
        seen = Evaluated()
        if rows[w]:
            evaluate_batch(w, np.array(rows[w], np.int64), costs, seen)
        results[w]["evaluated"] = results[w]["evaluated"] + [p.to_json() for p in points_of(seen)]
        added[w] = len(seen)
    log(
        "across widths: "
        + ", ".join(f"w{w} +{added[w]}" for w in widths)
        + f" configurations of the other fronts' quality keys ({time.perf_counter() - t0:.0f} s)"
    )
    return added


def _indicators(obj: dict[str, Any]) -> Indicators:
    return Indicators(**obj)
