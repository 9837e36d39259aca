"""The ``nerfhub`` console script: the top-level parser, the dispatch and the exit status.

Each subcommand is one module of ``nerfhub.cli.commands`` (``add_parser`` registers it,
``run`` translates its arguments into a call of the library function that does the job);
``COMMANDS`` lists them in the order ``--help`` shows. Command modules import their
library only when they run, so ``nerfhub --help`` imports neither JAX nor aiohttp, and
``nerfhub serve`` on a serving node never imports JAX or the offline pipeline.

Exit status: 0 success, 2 bad input (any ``NerfhubError``, or a usage error), 130 when
interrupted.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from nerfhub import __version__
from nerfhub.cli.commands import bench, build, data, demo, export, profile, render, serve, train
from nerfhub.cli.options import RAW
from nerfhub.errors import NerfhubError

#: the subcommands, in the order of ``nerfhub --help``
COMMANDS = (demo, data, render, train, build, profile, serve, bench, export)


def build_parser() -> argparse.ArgumentParser:
    """``nerfhub``'s parser: ``--version`` and one subparser per module of ``COMMANDS``."""
    parser = argparse.ArgumentParser(
        prog="nerfhub",
        description=(
            "Context-aware serving of neural 3D scenes (MobileNeRF-style: mesh, feature "
            "textures, tiny MLP).\nEach subcommand has its own --help."
        ),
        formatter_class=RAW,
    )
    parser.add_argument("--version", action="version", version=f"nerfhub {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for command in COMMANDS:
        command.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``nerfhub ARGV`` (None: the console script's ``sys.argv``); the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if argv is None:  # the console script: training and profiling under jemalloc
        from nerfhub.cli.malloc import reexec_if_heavy

        reexec_if_heavy(args.command)
    try:
        code: int = args.handler(args)
    except NerfhubError as exc:
        print(f"nerfhub: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("nerfhub: interrupted", file=sys.stderr)
        return 130
    return code


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
