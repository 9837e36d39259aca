"""``nerfhub bench e2e``: nerfhub against the MobileNeRF baseline in Chromium over throttled
networks (paper §5; docs/results/e2e.md, ``offline/evaluate/e2e/``)."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from nerfhub.cli.options import RAW, positive_int


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register ``bench`` and its ``e2e`` subcommand."""
    bench = sub.add_parser("bench", help="evaluation harnesses (end to end in a browser)")
    bench_sub = bench.add_subparsers(dest="bench_command", metavar="SUBCOMMAND", required=True)
    e2e = bench_sub.add_parser(
        "e2e",
        help="nerfhub vs the MobileNeRF baseline in Chromium over throttled networks",
        description=(
            "Serve each --store, load the viewer in Debian's Chromium (a fresh context per "
            "load, network throttled through the DevTools protocol) negotiated and pinned "
            "to the baseline, and record latency (and its parts), bytes, PSNR/SSIM and fps "
            "per context, network and device class (this browser, measured; LUT files, "
            "simulated). Writes OUT/e2e.json, OUT/e2e.md and PNG plots (issue 7)."
        ),
        formatter_class=RAW,
    )
    e2e.add_argument("--out", type=Path, required=True, metavar="DIR")
    e2e.add_argument(
        "--store",
        type=Path,
        action="append",
        default=None,
        metavar="STORE",
        help="a store to serve (repeat, paired with --scene; one store may hold every scene)",
    )
    e2e.add_argument(
        "--scene", action="append", default=None, metavar="NAME", help="scene name (repeat)"
    )
    e2e.add_argument(
        "--quick",
        action="store_true",
        help="CI mode: two contexts, one network (550 unless --networks), one repetition",
    )
    e2e.add_argument("--reps", type=positive_int, default=5, help="repetitions (default 5)")
    e2e.add_argument(
        "--networks",
        default=None,
        metavar="LIST",
        help="comma-separated of 550, 220, 50, 10, paper (default: all; --quick: 550)",
    )
    e2e.add_argument(
        "--devices",
        type=Path,
        nargs="*",
        default=None,
        metavar="FILE",
        help="simulated device LUT files (default: the packaged ones, "
        "offline/evaluate/e2e/devices/*.json)",
    )
    e2e.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    """``run_e2e`` (``offline/evaluate/e2e/run.py``) with the options' ``E2EConfig``."""
    from nerfhub.offline.evaluate.e2e.config import E2EConfig

    config = E2EConfig.from_options(
        out=args.out,
        stores=args.store or [],
        scenes=args.scene or [],
        quick=bool(args.quick),
        reps=args.reps,
        networks=args.networks,
        devices=args.devices,
        command=shlex.join(["nerfhub", *sys.argv[1:]]),
    )
    from nerfhub.offline.runtime.jax_cache import configure

    configure()  # the training figures render with JAX
    from nerfhub.offline.evaluate.e2e.run import run_e2e

    run_e2e(config)
    return 0
