"""``nerfhub profile``: profile a trained scene of a store again and publish a new catalog
generation (paper §3.3; docs/profiling.md)."""

from __future__ import annotations

import argparse

from nerfhub.cli.options import add_store_options, profile_config


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register ``profile``."""
    profile = sub.add_parser(
        "profile",
        help="(re)profile a trained scene of a store and publish its catalog",
        description=(
            "Run the quality-size profiling of `nerfhub build` again on the scene's trained "
            "model (e.g. with --exact, or other NSGA-II settings), re-encode its Pareto "
            "variants and publish a new catalog generation."
        ),
    )
    add_store_options(profile)
    profile.add_argument("--seed", type=int, default=0, help="NSGA-II and view-sampling seed")
    profile.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    """``profile_stored`` (``offline/publish/build.py``) on the jobs ``--scheduler`` /
    ``--workers`` choose."""
    from nerfhub.offline.runtime.jax_cache import configure

    configure()
    from nerfhub.cli.progress import Bars
    from nerfhub.offline.publish.build import format_summary, profile_stored
    from nerfhub.offline.runtime.distributed import open_jobs

    config = profile_config(args, args.seed)
    with open_jobs(args.scheduler, args.workers) as jobs, Bars() as bars:
        report = profile_stored(
            args.store,
            args.name,
            config,
            report_path=args.report,
            progress=bars.profiling(),
            jobs=jobs,
        )
    print(format_summary(report))
    return 0
