"""Field training (stage 1), two forms side by side in one run.

Run: ``.venv/bin/python benchmarks/bench_field.py [--scene lego] [--compare adam]
[--coarse-steps 200] [--fine-steps 300] [--out benchmarks/results/field-adam-lego.json]``.
Trains the ``default`` preset's grid field on the scene's training views with the same seed
and steps, in each form of the comparison, then prints and writes the wall time, the mean
training PSNR of the last 50 steps, the field's own PSNR on the test views (volume
rendered, 0.5 voxel apart whatever the training spacing) and the active fraction.

- ``--compare adam``: forced dense (every node trained every step, as before the active
  sets) against forced sparse (``active_set.ActiveSet``: the nodes a sample can reach, lazy
  Adam). The build itself picks the form per occupancy refresh (``active_set.DENSE_FROM``).
- ``--compare spacing``: samples 0.5 voxel apart against 1 voxel (``step_voxels``; the
  default preset trains forward-facing scenes at 1, ``TrainConfig.forward_step_voxels``).

The figures of both comparisons, with their commands, are in docs/training.md § Stages.
The field is rendered as it trains (softplus and sigmoid after the interpolation): compare
only figures of the same render.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from nerfhub.offline.data.load import load_dataset
from nerfhub.offline.train import active_set, field, field_views
from nerfhub.offline.train.pipeline import downscale_for
from nerfhub.offline.train.presets import preset
from nerfhub.offline.train.space import space_for

ROOT = Path(__file__).resolve().parent.parent
DATA = {
    "lego": ROOT.parent / "shared" / "data" / "nerf_synthetic" / "lego",
    "fern": ROOT.parent / "shared" / "data" / "nerf_llff_data" / "fern",
}


def test_psnr(result: field.FieldResult, scene: Path, downscale: int) -> float:
    """The trained field's PSNR on the scene's test views (every 8th where there are more
    than 25, as issue 3 scores lego: 25 of 200), rendered by ``field_views.render_field_views``
    (samples 0.5 voxel apart, white where a ray meets no occupied cell)."""
    test = load_dataset(scene, splits=("test",), downscale=downscale).split("test")
    assert test.images is not None
    every = 8 if len(test.frames) > 25 else 1
    frames, images = test.frames[::every], list(test.images)[::every]
    views = field_views.render_field_views(result, [f.camera for f in frames])
    mse = float(np.mean([np.mean((v - img) ** 2) for v, img in zip(views, images, strict=True)]))
    return -10.0 * math.log10(max(mse, 1e-10))


def run(
    scene: Path, coarse: int, fine: int, dense_from: float | None, step_voxels: float
) -> dict[str, Any]:
    """One field training; ``dense_from`` None keeps the build's own choice of form."""
    cfg = preset("default")
    header = load_dataset(scene, load_images=False)
    downscale = downscale_for(header, cfg)
    ds = load_dataset(scene, splits=("train",), downscale=downscale)
    train = ds.split("train")
    assert train.images is not None
    assert train.alpha is not None
    cam0 = train.frames[0].camera
    space = space_for(ds.scene_type, cam0.fx, cam0.fy, cam0.width, cam0.height)
    alphas = list(train.alpha) if ds.scene_type == "synthetic" else None
    if alphas is not None and all(float(a.min()) >= 1.0 for a in alphas):
        alphas = None
    losses: list[float] = []
    active: list[int] = []

    def progress(i: int, n: int, info: dict[str, Any]) -> None:
        losses.append(info["loss"])
        active.append(info["active"])

    saved = active_set.DENSE_FROM, active_set.DENSE_BELOW_NODES
    if dense_from is not None:
        active_set.DENSE_FROM, active_set.DENSE_BELOW_NODES = dense_from, 0
    try:
        t = time.perf_counter()
        result = field.train_field(
            space,
            [f.camera for f in train.frames],
            list(train.images),
            replace(cfg.field, coarse_steps=coarse, fine_steps=fine, step_voxels=step_voxels),
            alphas=alphas,
            progress=progress,
        )
        seconds = time.perf_counter() - t
    finally:
        active_set.DENSE_FROM, active_set.DENSE_BELOW_NODES = saved
    res = cfg.field.resolution
    return {
        "seconds": round(seconds, 1),
        "psnr_last50_db": round(-10 * math.log10(float(np.mean(losses[-50:]))), 3),
        "test_psnr_db": round(test_psnr(result, scene, downscale), 3),
        "active_fraction": round(active[-1] / res**3, 4),
    }


#: the forms each comparison trains: name → (DENSE_FROM or None, step_voxels); DENSE_FROM
#: 0.0: every refresh trains the whole grid, 1.1: never (always the active set)
COMPARISONS: dict[str, dict[str, tuple[float | None, float]]] = {
    "adam": {"dense": (0.0, 0.5), "sparse": (1.1, 0.5)},
    "spacing": {"half-voxel": (None, 0.5), "one-voxel": (None, 1.0)},
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", choices=sorted(DATA), default="lego")
    ap.add_argument("--compare", choices=sorted(COMPARISONS), default="adam")
    ap.add_argument("--coarse-steps", type=int, default=200)
    ap.add_argument("--fine-steps", type=int, default=300)
    ap.add_argument("--out", type=Path, default=None, help="default: results/field-CMP-SCENE.json")
    args = ap.parse_args()
    out_path = args.out or ROOT / "benchmarks" / "results" / (
        f"field-{args.compare}-{args.scene}.json"
    )
    out: dict[str, Any] = {
        "scene": args.scene,
        "compare": args.compare,
        "coarse": args.coarse_steps,
        "fine": args.fine_steps,
    }
    forms = COMPARISONS[args.compare]
    for name, (dense_from, step) in forms.items():
        out[name] = run(DATA[args.scene], args.coarse_steps, args.fine_steps, dense_from, step)
        print(name, out[name], flush=True)
    first, second = forms
    out["speedup"] = round(out[first]["seconds"] / out[second]["seconds"], 2)
    print(f"{first} / {second} time:", out["speedup"])
    out_path.parent.mkdir(parents=True, exist_ok=True)
    out_path.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
