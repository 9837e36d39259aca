"""``nerfhub demo``: build the built-in scene (or a dataset) into the home's store and serve
it with the viewer (README, "Quick start")."""

from __future__ import annotations

import argparse
from pathlib import Path

from nerfhub.cli.options import (
    RAW,
    SETTINGS_HELP,
    add_search_options,
    add_training_options,
    search_config,
)


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register ``demo``."""
    demo = sub.add_parser(
        "demo",
        help="build the embedded default scene and serve it with the viewer",
        description=(
            "Render the built-in procedural scene into the nerfhub home folder, build it into "
            "HOME/store as scene 'builtin' (train with the tiny preset, profile every width, "
            "publish the Pareto variants; a few minutes on 2 cores, skipped when already "
            "published, resumed when interrupted), then serve the store and print the "
            "viewer's URL.\nNeeds no network and no shared data."
        ),
        epilog=SETTINGS_HELP,
        formatter_class=RAW,
    )
    demo.add_argument(
        "--home",
        type=Path,
        default=None,
        help="where the demo keeps its files (default: $NERFHUB_HOME or ~/.cache/nerfhub)",
    )
    demo.add_argument(
        "--data",
        type=Path,
        default=None,
        metavar="DATA_DIR",
        help="build this dataset (Blender or LLFF layout) instead of the built-in scene",
    )
    add_training_options(
        demo, "training preset (default: tiny for the built-in scene, default for --data)"
    )
    demo.add_argument("--host", default="127.0.0.1", help="listen address (default 127.0.0.1)")
    demo.add_argument("--port", type=int, default=8080, help="listen port (default 8080)")
    demo.add_argument(
        "--no-serve", action="store_true", help="build and publish only; do not start the server"
    )
    add_search_options(demo)
    demo.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    """Build the demo's scene unless it is published (``offline/publish/demo.py``), then
    serve its store through ``nerfhub.server.run.serve``, as ``nerfhub serve`` does."""
    from nerfhub.offline.runtime.jax_cache import configure

    configure()
    from nerfhub.cli.progress import Bars
    from nerfhub.offline.profile.profiler import ProfileConfig
    from nerfhub.offline.publish.demo import Demo, build_demo
    from nerfhub.offline.train.presets import training_config

    demo = Demo.at(args.home, args.data)
    preset = args.preset or ("tiny" if args.data is None else "default")
    # bad settings stop the demo before it writes anything
    training = training_config(
        preset, args.overrides, seed=args.seed, baseline=not args.no_baseline
    ).validate()
    profiling = ProfileConfig(search=search_config(args, training.seed), views=args.views)
    with Bars() as bars:
        build_demo(
            demo,
            training,
            profiling,
            render_progress=bars.counter("rendering built-in scene", "view"),
            train_progress=bars.training(),
            profile_progress=bars.profiling(),
        )
    if args.no_serve:
        return 0
    from nerfhub.server.run import serve
    from nerfhub.server.settings import Settings

    print(f"\nviewer: http://{args.host}:{args.port}/?scene={demo.name}")
    serve(Settings(store=demo.store, host=args.host, port=args.port).with_environment())
    return 0
