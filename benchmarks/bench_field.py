"""Field training (stage 1), dense vs sparse Adam, side by side in one run (issue 7's hour).

Run: ``.venv/bin/python benchmarks/bench_field.py [--scene lego] [--coarse-steps 200]
[--fine-steps 300] [--out benchmarks/results/field.json]``. Trains the ``default`` preset's
grid field on the scene's training views twice with the same seed and steps: once forced
dense (every node trained every step, as before the active sets) and once forced sparse
(``field.ActiveSet``: the nodes a sample can reach, lazy Adam), then prints and writes the
wall time, the mean training PSNR of the last 50 steps and the active fraction. The build
itself picks the form per occupancy refresh (``field.DENSE_FROM``).

Measured (2026-12-17, 2 shared cores, lego, 200 + 300 steps, the then-new code against the
then-old dense one): 250 s dense, 157 s sparse, 20.806 / 20.804 dB.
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

from nerfhub.offline import field
from nerfhub.offline.dataset import load_dataset
from nerfhub.offline.presets import preset
from nerfhub.offline.space import space_for
from nerfhub.offline.train import downscale_for

ROOT = Path(__file__).resolve().parent.parent
DATA = {
    "lego": ROOT.parent / "shared" / "data" / "nerf_synthetic" / "lego",
    "fern": ROOT.parent / "shared" / "data" / "nerf_llff_data" / "fern",
}


def run(scene: Path, coarse: int, fine: int, dense_from: float) -> dict[str, Any]:
    cfg = preset("default")
    header = load_dataset(scene, load_images=False)
    ds = load_dataset(scene, splits=("train",), downscale=downscale_for(header, cfg))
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

    saved = field.DENSE_FROM, field.DENSE_BELOW_NODES
    field.DENSE_FROM, field.DENSE_BELOW_NODES = dense_from, 0
    try:
        t = time.perf_counter()
        field.train_field(
            space,
            [f.camera for f in train.frames],
            list(train.images),
            replace(cfg.field, coarse_steps=coarse, fine_steps=fine),
            alphas=alphas,
            progress=progress,
        )
        seconds = time.perf_counter() - t
    finally:
        field.DENSE_FROM, field.DENSE_BELOW_NODES = saved
    res = cfg.field.resolution
    return {
        "seconds": round(seconds, 1),
        "psnr_last50_db": round(-10 * math.log10(float(np.mean(losses[-50:]))), 3),
        "active_fraction": round(active[-1] / res**3, 4),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", choices=sorted(DATA), default="lego")
    ap.add_argument("--coarse-steps", type=int, default=200)
    ap.add_argument("--fine-steps", type=int, default=300)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "field.json")
    args = ap.parse_args()
    out: dict[str, Any] = {
        "scene": args.scene,
        "coarse": args.coarse_steps,
        "fine": args.fine_steps,
    }
    # 0.0: every refresh trains the whole grid; 1.1: never (always the active set)
    for name, dense_from in (("dense", 0.0), ("sparse", 1.1)):
        out[name] = run(DATA[args.scene], args.coarse_steps, args.fine_steps, dense_from)
        print(name, out[name], flush=True)
    out["sparse_speedup"] = round(out["dense"]["seconds"] / out["sparse"]["seconds"], 2)
    print("dense / sparse time:", out["sparse_speedup"])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
