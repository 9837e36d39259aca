"""Option helpers the subcommands share: argument types, and the option groups of training
(``train``, ``build``, ``demo``), of the quality-size search (``build``, ``profile``,
``demo``) and of the store side (``build``, ``profile``).

The standard library and ``nerfhub.errors`` only at import time, so that ``nerfhub --help``
stays lean; the translation of options into library configs imports its library when called.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from nerfhub.errors import InputError

if TYPE_CHECKING:
    from nerfhub.offline.profile.profiler import ProfileConfig
    from nerfhub.offline.profile.search import SearchConfig

#: the help formatter of the commands whose descriptions keep their line breaks
RAW = argparse.RawDescriptionHelpFormatter

#: ``--set``'s settings for ``--help`` (literal, so that ``--help`` never imports the pipeline)
SETTINGS_HELP = "Settings for --set (SECTION.FIELD=VALUE):\n" + (
    "  field: coarse_resolution, resolution, coarse_steps, fine_steps, batch_rays, "
    "step_voxels, lr, ...\n"
    "  texels: widths, steps_widest, steps_per_width, steps_final, batch, lr_features, "
    "lr_mlp, ...\n"
    "  smf: max_bits, steps, lr, batch, ...\n"
    "  top level: synthetic_width, forward_width, surface_alpha, supersample, seed\n"
    "  (every field is documented in offline/train/: presets.py, field.py, texels.py, smf.py)"
)


def positive_int(text: str) -> int:
    """An argument type: an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def bits(text: str) -> int:
    """An argument type: a feature bit depth 1..8."""
    value = positive_int(text)
    if value > 8:
        raise argparse.ArgumentTypeError(f"bit depth must be 1..8, got {value}")
    return value


def add_search_options(p: argparse.ArgumentParser) -> None:
    """The quality-size search's settings (``build``, ``profile``, ``demo``)."""
    p.add_argument(
        "--views",
        type=positive_int,
        default=10,
        help="training views sampled for quality (paper: 10)",
    )
    p.add_argument(
        "--generations",
        type=positive_int,
        default=20,
        help="NSGA-II generation cap (paper: 20; stops earlier once the indicators settle)",
    )
    p.add_argument(
        "--population", type=positive_int, default=50, help="NSGA-II population (paper: 50)"
    )
    p.add_argument(
        "--cold-widths",
        action="store_true",
        help="search every MLP width from a random population, independently and in "
        "parallel where workers run (the paper, §3.3.1); default: widest first, each width "
        "starting from the front of the one before it (about a third less search time on "
        "one machine, the same fronts within 0.5 %% hypervolume)",
    )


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


def add_store_options(p: argparse.ArgumentParser) -> None:
    """The store side's settings (``build``, ``profile``): the store and scene name, where
    the jobs run, the exact fronts, the report file, and the search options."""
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


def search_config(args: argparse.Namespace, seed: int) -> SearchConfig:
    """The NSGA-II settings of the search options, seeded with ``seed``."""
    from nerfhub.offline.profile.search import SearchConfig

    return SearchConfig(
        pop_size=args.population,
        max_generations=args.generations,
        seed=seed,
        warm_start=not args.cold_widths,
    )


def profile_config(args: argparse.Namespace, seed: int) -> ProfileConfig:
    """The profiling settings of the store options (``--workers`` 0: the profiler picks by
    the CPU count, ``parallel.auto_workers``)."""
    from nerfhub.offline.profile.profiler import ProfileConfig

    if args.workers < 0:
        raise InputError(f"--workers must be >= 0, got {args.workers}")
    return ProfileConfig(
        search=search_config(args, seed), views=args.views, workers=args.workers, exact=args.exact
    )
