"""``nerfhub data``: inspect a dataset folder (``info``); write the built-in scene
(``builtin``). Formats: docs/formats.md."""

from __future__ import annotations

import argparse
from pathlib import Path

from nerfhub.cli.options import positive_int


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register ``data info`` and ``data builtin``."""
    data = sub.add_parser("data", help="inspect datasets; write the built-in scene")
    data_sub = data.add_subparsers(dest="data_command", metavar="SUBCOMMAND", required=True)
    info = data_sub.add_parser(
        "info",
        help="what a dataset folder holds",
        description=(
            "Print a dataset folder's layout (Blender or LLFF), scene type, images per split, "
            "resolution, focal length and near/far bounds. Every image header is checked."
        ),
    )
    info.add_argument("data_dir", type=Path, metavar="DATA_DIR")
    info.add_argument("--json", action="store_true", help="print JSON instead of a table")
    info.set_defaults(handler=run_info)

    builtin = data_sub.add_parser(
        "builtin",
        help="write the built-in procedural scene (Blender layout)",
        description=(
            "Render the built-in procedural scene (textured, thin and view-dependent "
            "objects) with nerfhub's own ray tracer and write it in the Blender / "
            "NeRF-synthetic layout. The folder appears complete or not at all."
        ),
    )
    builtin.add_argument("--out", type=Path, required=True, metavar="DIR")
    builtin.add_argument("--size", type=positive_int, default=None, help="image side in pixels")
    builtin.add_argument("--train", type=positive_int, default=None, help="training views")
    builtin.add_argument("--val", type=positive_int, default=None, help="validation views")
    builtin.add_argument("--test", type=positive_int, default=None, help="test views")
    builtin.set_defaults(handler=run_builtin)


def run_info(args: argparse.Namespace) -> int:
    """Print ``describe`` of the dataset (``offline/data/info.py``), as a table or JSON."""
    from nerfhub.offline.runtime.jax_cache import configure

    configure()
    import json

    from nerfhub.offline.data.info import describe, format_info
    from nerfhub.offline.data.load import load_dataset

    info = describe(load_dataset(args.data_dir, load_images=False))
    print(json.dumps(info, indent=2) if args.json else format_info(info))
    return 0


def run_builtin(args: argparse.Namespace) -> int:
    """Write the built-in scene (``offline/data/builtin.py``) with the sizes given."""
    from nerfhub.offline.runtime.jax_cache import configure

    configure()
    import time
    from dataclasses import replace

    from nerfhub.cli.progress import Bars
    from nerfhub.offline.data.builtin import write_builtin_scene
    from nerfhub.offline.data.builtin_scene import BuiltinSceneConfig

    overrides = {"size": args.size, "n_train": args.train, "n_val": args.val, "n_test": args.test}
    config = replace(BuiltinSceneConfig(), **{k: v for k, v in overrides.items() if v is not None})
    total = config.n_train + config.n_val + config.n_test
    t0 = time.perf_counter()
    with Bars() as bars:
        out = write_builtin_scene(
            args.out, config, progress=bars.counter("rendering built-in scene", "view")
        )
    print(
        f"wrote {total} views ({config.size}x{config.size}) to {out} in "
        f"{time.perf_counter() - t0:.1f} s"
    )
    return 0
