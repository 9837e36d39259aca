"""Handlers of the offline subcommands (``demo``, ``data``, ``render``, ``export``).

``nerfhub.cli`` imports this module only when one of these subcommands runs. Handlers
validate at the edge, do the work through the library modules, and raise typed errors
(exit status 2) for bad input; nothing they write appears half-way.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from nerfhub.atomic import atomic_directory
from nerfhub.errors import InputError
from nerfhub.offline.data.dataset import Frame, load_dataset
from nerfhub.offline.runtime.progress import callback, progress_bar


def default_home() -> Path:
    from nerfhub.offline.runtime.jax_cache import home

    return home()


def cmd_data_info(args: argparse.Namespace) -> int:
    from nerfhub.offline.data.info import describe, format_info

    info = describe(load_dataset(args.data_dir, load_images=False))
    print(json.dumps(info, indent=2) if args.json else format_info(info))
    return 0


def cmd_data_builtin(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from nerfhub.offline.data.builtin import BuiltinSceneConfig, write_builtin_scene

    config = BuiltinSceneConfig()
    overrides = {
        "size": args.size,
        "n_train": args.train,
        "n_val": args.val,
        "n_test": args.test,
    }
    config = replace(config, **{k: v for k, v in overrides.items() if v is not None})
    total = config.n_train + config.n_val + config.n_test
    t0 = time.perf_counter()
    with progress_bar(total, "rendering built-in scene", "view") as bar:
        out = write_builtin_scene(args.out, config, progress=callback(bar))
    print(
        f"wrote {total} views ({config.size}x{config.size}) to {out} in "
        f"{time.perf_counter() - t0:.1f} s"
    )
    return 0


def demo_store(home: Path) -> Path:
    return home / "store"


def demo_scene_name(data: Path | None) -> str:
    """The demo's scene name: ``builtin``, or ``--data``'s folder name made a scene name."""
    if data is None:
        return "builtin"
    import re

    from nerfhub.cache.schema import check_scene_name

    return check_scene_name(
        re.sub(r"[^a-z0-9-]+", "-", data.resolve().name.lower()).strip("-")[:48] or "scene"
    )


def cmd_demo(args: argparse.Namespace) -> int:
    """Write the built-in scene, then build it into ``HOME/store`` as scene ``builtin``
    (train with the tiny preset, profile, publish) unless it is published already. The
    CLI's ``demo`` then serves that store (see ``nerfhub.cli``)."""
    from nerfhub.cache.catalog import Catalogs
    from nerfhub.cache.store import BlobStore
    from nerfhub.offline.data.builtin import BuiltinSceneConfig, write_builtin_scene
    from nerfhub.offline.data.info import describe, format_info
    from nerfhub.offline.profile.profiler import ProfileConfig
    from nerfhub.offline.profile.search import SearchConfig
    from nerfhub.offline.publish.build import profile_stored, scene_work
    from nerfhub.offline.store_commands import _bars, _summary
    from nerfhub.offline.train.pipeline import format_report, train_scene
    from nerfhub.offline.train.presets import training_config

    home = args.home if args.home is not None else default_home()
    name = demo_scene_name(args.data)
    scene_dir = args.data if args.data is not None else home / "scenes" / "builtin"
    preset_name = args.preset or ("tiny" if args.data is None else "default")
    # bad settings stop the demo before it writes anything
    config = training_config(
        preset_name, args.overrides, seed=args.seed, baseline=not args.no_baseline
    ).validate()
    if args.data is None and not (scene_dir / "transforms_train.json").exists():
        scene = BuiltinSceneConfig()
        total = scene.n_train + scene.n_val + scene.n_test
        print(f"building the built-in scene into {scene_dir} ...")
        with progress_bar(total, "rendering built-in scene", "view") as bar:
            write_builtin_scene(scene_dir, scene, progress=callback(bar))
    elif args.data is None:
        print(f"the built-in scene is already built in {scene_dir}")
    print(format_info(describe(load_dataset(scene_dir, load_images=False))))
    store = demo_store(home)
    if name in Catalogs(BlobStore(store)).names():
        print(f"\nscene {name!r} is already published in {store}")
        return 0
    work = scene_work(store, name)
    print(f"\ntraining it with the {preset_name} preset into {work} (resumes if interrupted) ...")
    report = train_scene(scene_dir, work / "train", config, progress=_stage_bars())
    print(format_report(report))
    print("\nprofiling every width (NSGA-II) and publishing the Pareto variants ...")
    on_progress, close = _bars()
    try:
        prof = profile_stored(
            store,
            name,
            ProfileConfig(
                search=SearchConfig(
                    pop_size=args.population,
                    max_generations=args.generations,
                    seed=config.seed,
                    warm_start=not args.cold_widths,
                ),
                views=args.views,
            ),
            progress=on_progress,
            provenance={"preset": preset_name, "dataset": str(args.data or "builtin")},
        )
    finally:
        close()
    print(_summary(prof))
    return 0


def _stage_bars() -> Callable[[str, int, int, dict[str, object]], None]:
    """A progress sink drawing one bar per training stage (closed when the next starts)."""
    bars: dict[str, Any] = {}

    def on_progress(stage: str, done: int, total: int, info: dict[str, object]) -> None:
        bar = bars.get(stage)
        if bar is None:
            for other in bars.values():
                other.close()
            bar = bars[stage] = progress_bar(total, stage, "step")
        bar.total = total
        bar.update(done - bar.n)
        shown = {
            k: (f"{v:.4g}" if isinstance(v, float) else v)
            for k, v in info.items()
            if k in ("loss", "psnr", "width", "res")
        }
        bar.set_postfix(shown, refresh=False)
        if done >= total:
            bar.close()

    return on_progress


def _frames_for(args: argparse.Namespace, rep_frames: tuple[Frame, ...]) -> tuple[Frame, ...]:
    frames = tuple(f for f in rep_frames if f.split == args.split)
    if not frames:
        known = sorted({f.split for f in rep_frames}) or ["none"]
        raise InputError(
            f"{args.rep}: the representation stores no {args.split!r} cameras "
            f"(it has: {', '.join(known)}); pass --data DATA_DIR to take cameras from a dataset"
        )
    return frames


def _matching_downscale(data: Path, rep_frames: tuple[Frame, ...], split: str) -> int:
    """The dataset downscale that gives the resolution the representation was trained at
    (its stored cameras), so renders are scored against images of their own size."""
    header = load_dataset(data, splits=(split,), load_images=False)
    stored = [f.camera for f in rep_frames if f.split == split]
    if not stored or stored[0].width >= header.width:
        return 1
    factor = header.width // stored[0].width
    if header.width // factor != stored[0].width:
        raise InputError(
            f"{data}: its {header.width}px images do not downscale to the representation's "
            f"{stored[0].width}px cameras by an integer factor"
        )
    return factor


def cmd_render(args: argparse.Namespace) -> int:
    from nerfhub.offline.data.images import write_png
    from nerfhub.offline.render.metrics import score_set
    from nerfhub.offline.render.reference import SceneRenderer
    from nerfhub.offline.scene.representation import Representation

    if args.score and args.data is None:
        raise InputError("--score needs --data DATA_DIR (the ground-truth images)")
    source: str
    if args.rep is not None:
        if args.store is not None:
            raise InputError("give either --rep DIR or --store STORE --name NAME, not both")
        rep = Representation.load(args.rep)
        source = str(args.rep)
    else:
        from nerfhub.offline.publish.stored import load_variant

        if args.store is None or args.name is None:
            raise InputError("give --rep DIR, or --store STORE --name NAME [--variant ID]")
        rep, record = load_variant(args.store, args.name, args.variant)
        source = f"{args.store}:{args.name}:{record['id']}"
        if args.bits == 8:  # a stored variant is already at its bit depth
            args.bits = int(record["knobs"]["bd"])
    targets = None
    if args.data is not None:
        factor = _matching_downscale(args.data, rep.frames, args.split)
        ds = load_dataset(args.data, splits=(args.split,), load_images=args.score, downscale=factor)
        split = ds.split(args.split)
        frames = split.frames
        targets = split.images
    else:
        frames = _frames_for(args, rep.frames)
    picked = list(range(0, len(frames), args.every))
    renderer = SceneRenderer.for_variant(rep, width=args.width, bits=args.bits)
    width = renderer.mlp.width
    images = []
    scores = None
    t0 = time.perf_counter()
    with atomic_directory(args.out) as tmp, progress_bar(len(picked), "rendering", "view") as bar:
        for k in picked:
            frame = frames[k]
            rgb = renderer.render(frame.camera).rgb
            write_png(tmp / frame.image_name, rgb)
            images.append(rgb)
            bar.update(1)
        manifest: dict[str, object] = {
            "representation": source,
            "width": width,
            "bits": args.bits,
            "split": args.split,
            "every": args.every,
            "views": [frames[k].image_name for k in picked],
            "seconds": time.perf_counter() - t0,
        }
        if targets is not None:
            scores = score_set(images, (targets[k] for k in picked))
            manifest["scores"] = scores.to_json()
            (tmp / "scores.json").write_text(json.dumps(scores.to_json(), indent=1))
        (tmp / "render.json").write_text(json.dumps(manifest, indent=1))
    print(
        f"rendered {len(picked)} {args.split} views at width {width}, {args.bits} bits "
        f"into {args.out} in {time.perf_counter() - t0:.1f} s"
    )
    if scores is not None:
        print(
            f"PSNR {scores.mean_psnr:.2f} dB, SSIM {scores.mean_ssim:.4f} "
            f"(mean over {len(picked)} views; per view in scores.json)"
        )
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from nerfhub.offline.scene.representation import Representation

    rep = Representation.load(args.rep)
    out = rep.export_mobilenerf(args.out, width=args.width, bits=args.bits)
    print(f"wrote MobileNeRF layout to {out}")
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    from nerfhub.offline.train.pipeline import format_report, train_scene
    from nerfhub.offline.train.presets import training_config

    config = training_config(
        args.preset or "default", args.overrides, seed=args.seed, baseline=not args.no_baseline
    )
    report = train_scene(
        args.data_dir, args.out, config, restart=args.restart, progress=_stage_bars()
    )
    print(format_report(report))
    return 0
