"""``nerfhub train``: train a dataset into the slimmable model and the MobileNeRF baseline
(paper §3.1; docs/training.md)."""

from __future__ import annotations

import argparse
from pathlib import Path

from nerfhub.cli.options import RAW, SETTINGS_HELP, add_training_options


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register ``train``."""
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
        epilog=SETTINGS_HELP,
        formatter_class=RAW,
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
    train.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    """``train_scene`` (``offline/train/pipeline.py``) with the preset and its overrides."""
    from nerfhub.offline.runtime.jax_cache import configure

    configure()
    from nerfhub.cli.progress import Bars
    from nerfhub.offline.train.pipeline import format_report, train_scene
    from nerfhub.offline.train.presets import training_config

    config = training_config(
        args.preset or "default", args.overrides, seed=args.seed, baseline=not args.no_baseline
    )
    with Bars() as bars:
        report = train_scene(
            args.data_dir, args.out, config, restart=args.restart, progress=bars.training()
        )
    print(format_report(report))
    return 0
