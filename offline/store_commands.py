"""Handlers of ``nerfhub build`` and ``nerfhub profile`` (the store side of the pipeline)."""

from __future__ import annotations

import argparse
import contextlib
import json
import multiprocessing
from typing import Any

from nerfhub.atomic import atomic_write_text
from nerfhub.errors import InputError
from nerfhub.offline.commands import _stage_bars
from nerfhub.offline.profile.profiler import ProfileConfig
from nerfhub.offline.profile.search import SearchConfig
from nerfhub.offline.publish.build import profile_stored, scene_work
from nerfhub.offline.runtime.distributed import Jobs, check_address
from nerfhub.offline.runtime.progress import progress_bar


def _profile_config(args: argparse.Namespace, seed: int) -> ProfileConfig:
    if args.workers < 0:
        raise InputError(f"--workers must be >= 0, got {args.workers}")
    search = SearchConfig(
        pop_size=args.population,
        max_generations=args.generations,
        seed=seed,
        warm_start=not args.cold_widths,
    )
    # workers 0: profiling picks by the CPU count (profile.auto_workers: in-process on 1-2)
    return ProfileConfig(search=search, views=args.views, workers=args.workers, exact=args.exact)


def _in_process_default() -> bool:
    return multiprocessing.cpu_count() <= IN_PROCESS_UP_TO_CPUS


#: the default LocalCluster's size cap (the build has at most widths x bits + 1 jobs at once)
MAX_LOCAL_WORKERS = 16
#: at most this many CPUs, the default is this process: on 2 cores a 2-worker LocalCluster
#: built the test scene in 52.0 s / 63.3 s against 43.0 s / 50.1 s in-process (each worker
#: imports JAX and compiles its own steps; docs/deploy-dask.md)
IN_PROCESS_UP_TO_CPUS = 2


def _jobs(args: argparse.Namespace) -> Jobs | None:
    """Where the independent jobs run: ``--scheduler``'s cluster, a LocalCluster of
    ``--workers`` processes, or nothing (this process) with ``--workers 1``. Opened before
    anything is written, so a bad address leaves the store untouched."""
    if args.scheduler is not None:
        check_address(args.scheduler)
        return Jobs.open(args.scheduler)
    if args.workers == 1 or (args.workers == 0 and _in_process_default()):
        return None
    return Jobs.open(None, args.workers or min(multiprocessing.cpu_count(), MAX_LOCAL_WORKERS))


def _bars() -> Any:
    bars: dict[str, Any] = {}

    def on_progress(what: str, done: int, total: int) -> None:
        bar = bars.get(what)
        if bar is None:
            bar = bars[what] = progress_bar(total, f"profiling: {what}", "step")
        bar.total = total
        bar.update(done - bar.n)

    def close() -> None:
        for bar in bars.values():
            bar.close()

    return on_progress, close


def _summary(report: dict[str, Any]) -> str:
    b = report["baseline"]
    lines = [f"baseline: {b['size_bytes'] / 1e6:.3f} MB, {b['psnr_db']:.2f} dB vs reference"]
    for w, r in report["widths"].items():
        ex = r["exact_hypervolume"]
        ratio = f", {r['hypervolume_ratio']:.4f} of exact" if ex else ""
        small = r["smallest_at_baseline_quality"]
        at = (
            f"; smallest at baseline quality {small['size_bytes'] / 1e6:.3f} MB "
            f"({-100 * small['reduction'] + 0.0:+.1f} %)"
            if small
            else "; none at baseline quality"
        )
        lines.append(
            f"width {w:>2}: {r['variants']} variants, {r['evaluations']} evaluated in "
            f"{r['generations']} generations, {r['seconds']:.0f} s{ratio}{at}"
        )
    s = report["smallest_at_baseline_quality"]
    if s:
        change = (
            f"{100 * s['reduction']:.1f} % smaller than"
            if s["reduction"] >= 0
            else f"{-100 * s['reduction']:.1f} % larger than"
        )
        lines.append(
            f"smallest at baseline quality: {s['variant']} {s['size_bytes'] / 1e6:.3f} "
            f"MB ({change} the baseline)"
        )
    lines.append(
        f"catalog {report['catalog']['name']} generation "
        f"{report['catalog']['generation']} ({report['catalog']['sha256'][:12]})"
    )
    lines.append(f"plots: {report['plots']['fronts']}, {report['plots']['indicators']}")
    return "\n".join(lines)


def cmd_profile(args: argparse.Namespace) -> int:
    config = _profile_config(args, args.seed)
    on_progress, close = _bars()
    with contextlib.ExitStack() as stack:
        jobs = _jobs(args)
        if jobs is not None:
            stack.enter_context(jobs)
        try:
            report = profile_stored(
                args.store,
                args.name,
                config,
                report_path=args.report,
                progress=on_progress,
                jobs=jobs,
            )
        finally:
            close()
    print(_summary(report))
    return 0


def cmd_build(args: argparse.Namespace) -> int:
    from nerfhub.offline.train.pipeline import format_report, train_scene
    from nerfhub.offline.train.presets import training_config

    config = training_config(
        args.preset or "default", args.overrides, seed=args.seed, baseline=not args.no_baseline
    )
    pconfig = _profile_config(args, config.seed)
    work = scene_work(args.store, args.name)
    with contextlib.ExitStack() as stack:
        jobs = _jobs(args)
        if jobs is not None:
            stack.enter_context(jobs)
        report = train_scene(
            args.data_dir,
            work / "train",
            config,
            restart=args.restart,
            progress=_stage_bars(),
            jobs=jobs,
        )
        print(format_report(report))
        on_progress, close = _bars()
        try:
            prof = profile_stored(
                args.store,
                args.name,
                pconfig,
                report_path=args.report,
                progress=on_progress,
                provenance={"preset": config.preset, "dataset": str(args.data_dir)},
                jobs=jobs,
            )
        finally:
            close()
    print(_summary(prof))
    if args.report is not None:
        atomic_write_text(args.report, json.dumps(dict(prof, training=report), indent=1))
    return 0
