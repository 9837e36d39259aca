"""``nerfhub build``: the whole offline pipeline for one dataset — train, profile, publish
into a store (``offline/publish/build.py``; docs/architecture.md)."""

from __future__ import annotations

import argparse
from pathlib import Path

from nerfhub.cli.options import (
    RAW,
    SETTINGS_HELP,
    add_store_options,
    add_training_options,
    profile_config,
)


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register ``build``."""
    build = sub.add_parser(
        "build",
        help="the whole offline pipeline: train, bake, fine-tune, profile, store",
        description=(
            "Train DATA_DIR (as `nerfhub train`), profile every MLP width with NSGA-II "
            "(paper §3.3: quality vs the highest-quality render on sampled training views, "
            "size of PNG textures + Draco geometry + MLP), encode the Pareto variants and "
            "the baseline into STORE as content-addressed blobs and publish the scene's "
            "catalog. Work files live in the folder work/NAME of STORE; rerunning after a "
            "crash or Ctrl-C resumes (training from checkpoints, profiling from its memo)."
        ),
        epilog=SETTINGS_HELP,
        formatter_class=RAW,
    )
    build.add_argument("data_dir", type=Path, metavar="DATA_DIR")
    add_store_options(build)
    add_training_options(build, "training preset (default: default; see `nerfhub train --help`)")
    build.add_argument(
        "--restart", action="store_true", help="discard the training checkpoints and train again"
    )
    build.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    """``build_scene`` on the jobs ``--scheduler``/``--workers`` choose (opened before
    anything is written, so a bad address leaves the store untouched)."""
    from nerfhub.offline.runtime.jax_cache import configure

    configure()
    from nerfhub.cli.progress import Bars
    from nerfhub.offline.publish.build import build_scene, format_summary, scene_work
    from nerfhub.offline.runtime.distributed import open_jobs
    from nerfhub.offline.train.presets import training_config

    training = training_config(
        args.preset or "default", args.overrides, seed=args.seed, baseline=not args.no_baseline
    )
    profiling = profile_config(args, training.seed)
    scene_work(args.store, args.name)  # a bad name stops the build here
    with open_jobs(args.scheduler, args.workers) as jobs, Bars() as bars:
        report = build_scene(
            args.data_dir,
            args.store,
            args.name,
            training,
            profiling,
            restart=args.restart,
            jobs=jobs,
            report_path=args.report,
            train_progress=bars.training(),
            profile_progress=bars.profiling(),
        )
    print(format_summary(report))
    return 0
