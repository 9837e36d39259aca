"""One texel per triangle against texel patches, seen at 800×800 (docs/results/training.md).

Run: ``.venv/bin/python benchmarks/bench_patches.py --old REP_DIR --new REP_DIR
[--data ../shared/data/nerf_synthetic_800/lego] [--every 1] [--crop-views 0,1,2]``.

Both representations (``nerfhub train --out DIR`` writes ``DIR/model``; train the old one with
``--set patch=1``) are rendered at width 64, 8 bits, by the reference renderer at the
cameras of ``--data`` (lego's original 800×800 renders, whose test split holds the 25
every-8th views r_0, r_8, …), every ``--every``-th of its test views, and scored against
its images. Writes ``benchmarks/results/patches.json`` and
``docs/results/training-lego-800-crops.jpg``: for each of ``--crop-views``, a 256×256 crop
around the object's centre of ground truth | old | new.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from nerfhub.offline.data.load import load_dataset
from nerfhub.offline.render.metrics import psnr, ssim
from nerfhub.offline.render.reference import SceneRenderer
from nerfhub.offline.scene.representation import Representation

ROOT = Path(__file__).resolve().parent.parent
CROP = 256


def crop_box(alpha: np.ndarray) -> tuple[int, int]:
    """Top-left corner of a CROP² box centred on the mask's centroid, inside the image."""
    ys, xs = np.nonzero(alpha > 0.5)
    h, w = alpha.shape
    cy, cx = (int(ys.mean()), int(xs.mean())) if len(ys) else (h // 2, w // 2)
    return max(0, min(h - CROP, cy - CROP // 2)), max(0, min(w - CROP, cx - CROP // 2))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--old", type=Path, required=True, help="the one-texel representation")
    ap.add_argument("--new", type=Path, required=True, help="the texel-patch representation")
    ap.add_argument(
        "--data", type=Path, default=ROOT.parent / "shared" / "data" / "nerf_synthetic_800" / "lego"
    )
    ap.add_argument("--every", type=int, default=1)
    ap.add_argument("--crop-views", default="0,1,2", help="test-split indices (r_0, r_8, r_16)")
    args = ap.parse_args(argv)
    test = load_dataset(args.data, splits=("test",)).split("test")
    assert test.images is not None
    reps = {"old": Representation.load(args.old), "new": Representation.load(args.new)}
    renderers = {k: SceneRenderer.for_variant(r, width=64, bits=8) for k, r in reps.items()}
    crops = [int(v) for v in args.crop_views.split(",")]
    picked = sorted(set(range(0, len(test.frames), args.every)) | set(crops))
    scores: dict[str, dict[str, list[float]]] = {k: {"psnr": [], "ssim": []} for k in reps}
    rows = []
    for i in picked:
        gt = test.images[i]
        images = {k: r.render(test.frames[i].camera).rgb for k, r in renderers.items()}
        if i % args.every == 0:
            for k, img in images.items():
                scores[k]["psnr"].append(psnr(img, gt))
                scores[k]["ssim"].append(ssim(img, gt))
        if i in crops:
            alpha = test.alpha[i] if test.alpha is not None else np.ones(gt.shape[:2])
            y, x = crop_box(alpha)
            parts = [gt, images["old"], images["new"]]
            rows.append(np.concatenate([p[y : y + CROP, x : x + CROP] for p in parts], axis=1))
        print(f"view {i} done", file=sys.stderr)
    result: dict[str, Any] = {
        "command": "python benchmarks/bench_patches.py " + " ".join(argv or sys.argv[1:]),
        "data": str(args.data),
        "views": len(scores["old"]["psnr"]),
    }
    for k, rep in reps.items():
        result[k] = {
            "representation": str(getattr(args, k)),
            "patch": rep.patch,
            "triangles": rep.mesh.n_faces,
            "atlas": [rep.atlas.width, rep.atlas.height],
            "psnr_db": float(np.mean(scores[k]["psnr"])),
            "ssim": float(np.mean(scores[k]["ssim"])),
            "psnr_per_view": [round(v, 3) for v in scores[k]["psnr"]],
        }
    out = ROOT / "benchmarks" / "results" / "patches.json"
    text = json.dumps(result, indent=1) + "\n"
    out.write_text(text.replace(str(ROOT.parent) + "/", "../").replace(str(ROOT) + "/", ""))
    grid = np.concatenate(rows, axis=0)
    figure = ROOT / "docs" / "results" / "training-lego-800-crops.jpg"
    Image.fromarray((np.clip(grid, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)).save(
        figure, quality=92
    )
    print(
        json.dumps({k: {"psnr_db": result[k]["psnr_db"], "ssim": result[k]["ssim"]} for k in reps})
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
