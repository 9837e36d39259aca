"""Handlers of the offline subcommands (``demo``, ``data``, ``render``, ``export``).

``nerfhub.cli`` imports this module only when one of these subcommands runs. Handlers
validate at the edge, do the work through the library modules, and raise typed errors
(exit status 2) for bad input; nothing they write appears half-way.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from nerfhub.atomic import atomic_directory
from nerfhub.errors import InputError
from nerfhub.offline.dataset import Frame, load_dataset
from nerfhub.offline.progress import callback, progress_bar


def default_home() -> Path:
    env = os.environ.get("NERFHUB_HOME")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "nerfhub"


def cmd_data_info(args: argparse.Namespace) -> int:
    from nerfhub.offline.datainfo import describe, format_info

    info = describe(load_dataset(args.data_dir, load_images=False))
    print(json.dumps(info, indent=2) if args.json else format_info(info))
    return 0


def cmd_data_builtin(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from nerfhub.offline.builtin import BuiltinSceneConfig, write_builtin_scene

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


def cmd_demo(args: argparse.Namespace) -> int:
    from nerfhub.offline.builtin import BuiltinSceneConfig, write_builtin_scene
    from nerfhub.offline.datainfo import describe, format_info
    from nerfhub.offline.presets import preset
    from nerfhub.offline.train import format_report, train_scene

    home = args.home if args.home is not None else default_home()
    scene_dir = home / "scenes" / "builtin"
    if not (scene_dir / "transforms_train.json").exists():
        config = BuiltinSceneConfig()
        total = config.n_train + config.n_val + config.n_test
        print(f"building the built-in scene into {scene_dir} ...")
        with progress_bar(total, "rendering built-in scene", "view") as bar:
            write_builtin_scene(scene_dir, config, progress=callback(bar))
    else:
        print(f"the built-in scene is already built in {scene_dir}")
    print(format_info(describe(load_dataset(scene_dir, load_images=False))))
    model_dir = home / "models" / "builtin"
    print(f"\ntraining it with the tiny preset into {model_dir} (resumes if interrupted) ...")
    report = train_scene(scene_dir, model_dir, preset("tiny"), progress=_stage_bars())
    print(format_report(report))
    print(
        f"\nnext: `nerfhub render --rep {model_dir / 'model'} --out DIR` renders its views; "
        "serving and the viewer arrive with the server issues (see README)."
    )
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
    from nerfhub.offline.images import write_png
    from nerfhub.offline.metrics import score_set
    from nerfhub.offline.render import SceneRenderer
    from nerfhub.offline.representation import Representation

    if args.score and args.data is None:
        raise InputError("--score needs --data DATA_DIR (the ground-truth images)")
    source: str
    if args.rep is not None:
        if args.store is not None:
            raise InputError("give either --rep DIR or --store STORE --name NAME, not both")
        rep = Representation.load(args.rep)
        source = str(args.rep)
    else:
        from nerfhub.offline.stored import load_variant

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
    from nerfhub.offline.representation import Representation

    rep = Representation.load(args.rep)
    out = rep.export_mobilenerf(args.out, width=args.width, bits=args.bits)
    print(f"wrote MobileNeRF layout to {out}")
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from nerfhub.offline.presets import parse_override, preset
    from nerfhub.offline.train import format_report, train_scene

    config = preset(args.preset)
    for assignment in args.overrides:
        config = parse_override(config, assignment)
    if args.seed is not None:
        config = replace(config, seed=args.seed)
    if args.no_baseline:
        config = replace(config, baseline=False)
    report = train_scene(
        args.data_dir, args.out, config, restart=args.restart, progress=_stage_bars()
    )
    print(format_report(report))
    return 0
