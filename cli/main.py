"""The ``nerfhub`` console script: one command, subcommands per job (DESIGN §4).

This module only builds the argument parser and dispatches. Each subcommand's handler
lives with the package it drives and is imported when that subcommand runs, so
``nerfhub serve`` on a serving node never imports JAX or the offline pipeline.

Exit status: 0 success, 2 bad input (any ``NerfhubError``, or a usage error), 130 when
interrupted.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from nerfhub import __version__
from nerfhub.errors import NerfhubError

Handler = Callable[[argparse.Namespace], int]


def _handler(module: str, name: str) -> Handler:
    """A handler that imports ``module`` only when the subcommand actually runs."""

    def run(args: argparse.Namespace) -> int:
        if module.startswith("nerfhub.offline."):  # the commands that compile with JAX
            from nerfhub.offline.runtime.jax_cache import configure

            configure()
        fn: Handler = getattr(importlib.import_module(module), name)
        return fn(args)

    return run


def _demo(args: argparse.Namespace) -> int:
    """``nerfhub demo``: the offline build of the built-in scene, then ``serve`` on its store."""
    build = _handler("nerfhub.offline.commands", "cmd_demo")
    status = build(args)
    if status or args.no_serve:
        return status
    from nerfhub.offline.commands import default_home, demo_scene_name, demo_store

    home = args.home if args.home is not None else default_home()
    serve = argparse.Namespace(
        store=demo_store(home),
        origin=None,
        cache_dir=None,
        cache_size=1 << 30,
        host=args.host,
        port=args.port,
        client_dir=None,
        no_access_log=False,
    )
    print(f"\nviewer: http://{args.host}:{args.port}/?scene={demo_scene_name(args.data)}")
    return _handler("nerfhub.server.commands", "cmd_serve")(serve)


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def add_search_options(p: argparse.ArgumentParser) -> None:
    """The quality-size search's settings (``build``, ``profile``, ``demo``)."""
    p.add_argument(
        "--views",
        type=_positive_int,
        default=10,
        help="training views sampled for quality (paper: 10)",
    )
    p.add_argument(
        "--generations",
        type=_positive_int,
        default=20,
        help="NSGA-II generation cap (paper: 20; stops earlier once the indicators settle)",
    )
    p.add_argument(
        "--population", type=_positive_int, default=50, help="NSGA-II population (paper: 50)"
    )
    p.add_argument(
        "--cold-widths",
        action="store_true",
        help="search every MLP width from a random population, independently and in "
        "parallel where workers run (the paper, §3.3.1); default: widest first, each width "
        "starting from the front of the one before it (about a third less search time on "
        "one machine, the same fronts within 0.5 %% hypervolume)",
    )


def _bits(text: str) -> int:
    value = _positive_int(text)
    if value > 8:
        raise argparse.ArgumentTypeError(f"bit depth must be 1..8, got {value}")
    return value


def add_training_options(p: argparse.ArgumentParser, preset_help: str) -> None:
    """The training recipe's settings (``train``, ``build``, ``demo``): --preset, --seed,
    --no-baseline and the repeatable --set (offline/train/presets.py ``training_config``)."""
    p.add_argument(
        "--preset",
        default=None,
        choices=("tiny", "default", "paper"),
        help=preset_help,
    )
    p.add_argument("--seed", type=int, default=None, help="seed of every stage")
    p.add_argument(
        "--no-baseline",
        action="store_true",
        help="skip the baseline model (the profile then compares against the model's "
        "narrowest width at the baseline encoding)",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        dest="overrides",
        help="override one training setting, e.g. --set field.fine_steps=3000 (repeatable)",
    )


def _settings_help() -> str:
    # kept literal so that `nerfhub --help` never imports the offline pipeline
    return (
        "  field: coarse_resolution, resolution, coarse_steps, fine_steps, batch_rays, "
        "step_voxels, lr, ...\n"
        "  texels: widths, steps_widest, steps_per_width, steps_final, batch, lr_features, "
        "lr_mlp, ...\n"
        "  smf: max_bits, steps, lr, batch, ...\n"
        "  top level: synthetic_width, forward_width, surface_alpha, supersample, seed\n"
        "  (every field is documented in offline/train/: presets.py, field.py, texels.py, smf.py)"
    )


def build_parser() -> argparse.ArgumentParser:
    fmt = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(
        prog="nerfhub",
        description=(
            "Context-aware serving of neural 3D scenes (MobileNeRF-style: mesh, feature "
            "textures, tiny MLP).\nEach subcommand has its own --help."
        ),
        formatter_class=fmt,
    )
    parser.add_argument("--version", action="version", version=f"nerfhub {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    # -- demo ---------------------------------------------------------------------------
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
        epilog="Settings for --set (SECTION.FIELD=VALUE):\n" + _settings_help(),
        formatter_class=fmt,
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
    demo.set_defaults(func=_demo)

    # -- data ---------------------------------------------------------------------------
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
    info.set_defaults(func=_handler("nerfhub.offline.commands", "cmd_data_info"))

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
    builtin.add_argument("--size", type=_positive_int, default=None, help="image side in pixels")
    builtin.add_argument("--train", type=_positive_int, default=None, help="training views")
    builtin.add_argument("--val", type=_positive_int, default=None, help="validation views")
    builtin.add_argument("--test", type=_positive_int, default=None, help="test views")
    builtin.set_defaults(func=_handler("nerfhub.offline.commands", "cmd_data_builtin"))

    # -- render -------------------------------------------------------------------------
    render = sub.add_parser(
        "render",
        help="reference renders of a representation, one PNG per dataset view",
        description=(
            "Render a representation folder exactly as the browser viewer will (deferred, "
            "nearest texels, binary alpha, 2x supersampled coverage, white background), one "
            "PNG per view, named after the dataset's image files so they can be scored "
            "against ground truth."
        ),
    )
    render.add_argument(
        "--rep",
        type=Path,
        default=None,
        metavar="DIR",
        help="a representation folder (or use --store/--name/--variant)",
    )
    render.add_argument(
        "--store",
        type=Path,
        default=None,
        metavar="STORE",
        help="render a stored variant, decoded from the store's blobs",
    )
    render.add_argument("--name", default=None, metavar="NAME", help="scene name in --store")
    render.add_argument(
        "--variant",
        default="best",
        metavar="ID|baseline|best",
        help="which stored variant (default: best quality)",
    )
    render.add_argument("--out", type=Path, required=True, metavar="DIR")
    render.add_argument(
        "--data",
        type=Path,
        default=None,
        metavar="DATA_DIR",
        help="take cameras from this dataset (default: those stored in the representation)",
    )
    render.add_argument("--split", default="test", help="which split's views (default: test)")
    render.add_argument("--every", type=_positive_int, default=1, help="every K-th view")
    render.add_argument(
        "--width", type=_positive_int, default=None, help="MLP width (default: widest)"
    )
    render.add_argument("--bits", type=_bits, default=8, help="feature bit depth 1..8 (default 8)")
    render.add_argument(
        "--score",
        action="store_true",
        help="with --data: also print PSNR/SSIM against the dataset's images (scores.json)",
    )
    render.set_defaults(func=_handler("nerfhub.offline.commands", "cmd_render"))

    # -- train ------------------------------------------------------------------------------
    train = sub.add_parser(
        "train",
        help="train a dataset into the slimmable model and the MobileNeRF baseline",
        description=(
            "Proactive training (paper §3.1): a grid field gives the geometry, marching cubes "
            "the mesh, then the texel features and one slimmable MLP are trained through the "
            "reference rasterizer with constrained progressive training (widths m·N), and "
            "selected MLP fine-tuning adds one MLP per (width, bit depth <= D). The baseline "
            "(MobileNeRF procedure, width 16) is trained on the same geometry unless "
            "--no-baseline. Writes OUT/model, OUT/baseline and OUT/train_report.json; "
            "rerunning the same command after a crash or Ctrl-C resumes from checkpoints."
        ),
        epilog="Settings for --set (SECTION.FIELD=VALUE):\n" + _settings_help(),
        formatter_class=fmt,
    )
    train.add_argument("data_dir", type=Path, metavar="DATA_DIR")
    train.add_argument("--out", type=Path, required=True, metavar="DIR")
    add_training_options(
        train,
        "tiny: built-in scene, minutes; default: CPU, 200x200 / 252x189 (the default); paper: GPU",
    )
    train.add_argument(
        "--restart",
        action="store_true",
        help="discard the checkpoints (the work folder inside OUT)",
    )
    train.set_defaults(func=_handler("nerfhub.offline.commands", "cmd_train"))

    # -- build / profile ----------------------------------------------------------------
    def add_profile_options(p: argparse.ArgumentParser) -> None:
        p.add_argument(
            "--store",
            type=Path,
            required=True,
            metavar="STORE",
            help="the content-addressed store (a folder; created if missing)",
        )
        p.add_argument(
            "--name",
            required=True,
            metavar="NAME",
            help="scene name in the catalog (a-z 0-9 . _ -)",
        )
        p.add_argument(
            "--workers",
            type=int,
            default=0,
            metavar="N",
            help="local worker processes for the independent jobs (a Dask LocalCluster; "
            "default: one per CPU, at most 16, and on 1-2 CPUs this process alone, where the "
            "cluster measured slower for training and for profiling; 1 = everything in this "
            "process)",
        )
        p.add_argument(
            "--scheduler",
            default=None,
            metavar="ADDR",
            help="run the independent jobs (per width: SMF fine-tuning, the baseline, "
            "NSGA-II profiling) on the Dask cluster of this scheduler (tcp://HOST:PORT, "
            "as `dask scheduler` prints) instead of local processes; its workers must see "
            "STORE at the same path (docs/deploy-dask.md)",
        )
        p.add_argument(
            "--exact",
            action="store_true",
            help="also compute every width's exhaustive front (1.386 million "
            "configurations each, through separability) for comparison",
        )
        p.add_argument(
            "--report",
            type=Path,
            default=None,
            metavar="FILE.json",
            help="write the profiling report (hypervolumes, variants, baseline, "
            "smallest variant at baseline quality) here too",
        )
        add_search_options(p)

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
        epilog="Settings for --set (SECTION.FIELD=VALUE):\n" + _settings_help(),
        formatter_class=fmt,
    )
    build.add_argument("data_dir", type=Path, metavar="DATA_DIR")
    add_profile_options(build)
    add_training_options(build, "training preset (default: default; see `nerfhub train --help`)")
    build.add_argument(
        "--restart", action="store_true", help="discard the training checkpoints and train again"
    )
    build.set_defaults(func=_handler("nerfhub.offline.store_commands", "cmd_build"))

    profile = sub.add_parser(
        "profile",
        help="(re)profile a trained scene of a store and publish its catalog",
        description=(
            "Run the quality-size profiling of `nerfhub build` again on the scene's trained "
            "model (e.g. with --exact, or other NSGA-II settings), re-encode its Pareto "
            "variants and publish a new catalog generation."
        ),
    )
    add_profile_options(profile)
    profile.add_argument("--seed", type=int, default=0, help="NSGA-II and view-sampling seed")
    profile.set_defaults(func=_handler("nerfhub.offline.store_commands", "cmd_profile"))

    # -- serve --------------------------------------------------------------------------
    from nerfhub.server.commands import add_serve_parser

    add_serve_parser(sub)
    sub.choices["serve"].set_defaults(func=_handler("nerfhub.server.commands", "cmd_serve"))

    # -- bench --------------------------------------------------------------------------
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
        formatter_class=fmt,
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
    e2e.add_argument("--reps", type=_positive_int, default=5, help="repetitions (default 5)")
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
        help="simulated device LUT files (default: benchmarks/devices/*.json)",
    )
    e2e.set_defaults(func=_handler("nerfhub.offline.evaluate.e2e", "cmd_bench_e2e"))

    # -- export -------------------------------------------------------------------------
    export = sub.add_parser(
        "export",
        help="write one variant in MobileNeRF's own viewer layout",
        description=(
            "Write shape0.obj, shape0.pngfeat0.png, shape0.pngfeat1.png and mlp.json for one "
            "(width, bit depth) of a representation, readable by MobileNeRF's viewer."
        ),
    )
    export.add_argument("--rep", type=Path, required=True, metavar="DIR")
    export.add_argument("--out", type=Path, required=True, metavar="DIR")
    export.add_argument("--width", type=_positive_int, default=None)
    export.add_argument("--bits", type=_bits, default=8)
    export.set_defaults(func=_handler("nerfhub.offline.commands", "cmd_export"))
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if argv is None:  # the console script: training and profiling under jemalloc
        from nerfhub.cli.malloc import reexec_if_heavy

        reexec_if_heavy(args.command)
    try:
        code: int = args.func(args)
    except NerfhubError as exc:
        print(f"nerfhub: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("nerfhub: interrupted", file=sys.stderr)
        return 130
    return code


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
