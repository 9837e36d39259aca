"""Texel-training step speed: the smoothness prior's gradient, autodiff's against the written one.

Run: ``.venv/bin/python benchmarks/bench_texels.py [--texels 275000] [--steps 100]``
(or ``make bench-texels``). Prints median milliseconds and writes
``benchmarks/results/texels.json``.

The atlas imitates a baked forward-facing scene (fern at the ``default`` preset: ~275k
texels, one per triangle): triangles of a triangulated grid, each texel's neighbours the
≤ 3 triangles sharing an edge with it, texel ids shuffled as marching cubes and the atlas
packing leave them (no locality). Timed side by side in one process:

- ``autodiff``: ``jax.grad(smoothness.smoothness)`` (a scatter-add of every pair);
- ``written``: ``smoothness.smoothness_grad`` from computed features (gathers only);
- ``step prior`` / ``step none``: ``train_texels`` at width 64 on a random pixel set (8192
  pixels a step, 2×2 supersampled), with the prior (``smooth_weight`` 0.3) and without.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from nerfhub.offline.render.pixels import PixelSet
from nerfhub.offline.train.presets import preset
from nerfhub.offline.train.smoothness import neighbour_table, smoothness, smoothness_grad
from nerfhub.offline.train.texels import train_texels


def grid_pairs(n_texels: int, seed: int = 0) -> tuple[int, np.ndarray]:
    """Neighbour pairs of the triangles of a ``side × side`` quad grid (two triangles a quad),
    ids shuffled; returns (T, pairs)."""
    side = int(np.sqrt(n_texels / 2))
    tri = np.arange(2 * side * side).reshape(side, side, 2)  # [row, col, lower/upper]
    pairs = [
        np.stack([tri[:, :, 0].ravel(), tri[:, :, 1].ravel()], 1),  # the quad's diagonal
        np.stack([tri[:, :-1, 1].ravel(), tri[:, 1:, 0].ravel()], 1),  # across columns
        np.stack([tri[:-1, :, 1].ravel(), tri[1:, :, 0].ravel()], 1),  # across rows
    ]
    perm = np.random.default_rng(seed).permutation(tri.size)
    return tri.size, perm[np.concatenate(pairs)]


def pixel_set(n_texels: int, n_pixels: int, seed: int = 0) -> PixelSet:
    rng = np.random.default_rng(seed)
    blocks = rng.integers(0, n_texels, (n_pixels, 4)).astype(np.int32)
    dirs = rng.standard_normal((n_pixels, 3)).astype(np.float32)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    target = rng.random((n_pixels, 3)).astype(np.float32)
    return PixelSet(
        blocks, dirs, target, np.zeros(n_pixels, np.int32), np.arange(n_pixels, dtype=np.int32)
    )


def median_ms(fn: object, repeats: int) -> float:
    import jax

    jax.block_until_ready(fn())  # type: ignore[operator]
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn())  # type: ignore[operator]
        times.append(time.perf_counter() - t)
    return 1000 * statistics.median(times)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--texels", type=int, default=275_000, help="atlas texels (fern: ~275k)")
    ap.add_argument("--pixels", type=int, default=800_000, help="training pixels (fern: ~800k)")
    ap.add_argument("--steps", type=int, default=100, help="training steps timed per variant")
    ap.add_argument("--repeats", type=int, default=30, help="repeats of each gradient timing")
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/texels.json"))
    args = ap.parse_args(argv)

    import jax
    import jax.numpy as jnp

    n, pairs = grid_pairs(args.texels)
    rng = np.random.default_rng(1)
    logits = jnp.asarray(rng.standard_normal((n, 8)).astype(np.float32))
    edges = jnp.asarray(pairs.astype(np.int32))
    table = jnp.asarray(neighbour_table(pairs, n))
    n_edges = np.float32(len(pairs))
    autodiff = jax.jit(jax.grad(smoothness))
    written = jax.jit(lambda f: smoothness_grad(f, table, n_edges))
    features = jax.jit(jax.nn.sigmoid)
    rows: dict[str, float] = {
        "autodiff_grad_ms": median_ms(lambda: autodiff(logits, edges), args.repeats),
        "written_grad_ms": median_ms(lambda: written(features(logits)), args.repeats),
    }
    px = pixel_set(n, args.pixels)
    base = replace(
        preset("default").texels, widths=(64,), progressive=False, steps_final=0, log_every=50
    )
    for name, weight in (("step_prior_ms", 0.3), ("step_none_ms", 0.0)):
        cfg = replace(base, steps_widest=args.steps, smooth_weight=weight)
        train_texels(px, n, None, replace(cfg, steps_widest=5), neighbours=pairs)  # compile
        t = time.perf_counter()
        train_texels(px, n, None, cfg, neighbours=pairs)
        rows[name] = 1000 * (time.perf_counter() - t) / args.steps
    doc = {
        "texels": n,
        "pairs": len(pairs),
        "pixels": args.pixels,
        "steps": args.steps,
        "cpus": os.cpu_count(),
        "jax": jax.__version__,
        "command": "python benchmarks/bench_texels.py " + " ".join(sys.argv[1:]),
        **{k: round(v, 2) for k, v in rows.items()},
        "grad_speedup": round(rows["autodiff_grad_ms"] / rows["written_grad_ms"], 2),
    }
    for k, v in rows.items():
        print(f"{k:18s} {v:8.2f} ms")
    print(f"written gradient {doc['grad_speedup']}x faster than autodiff's ({n} texels)")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(doc, indent=2) + "\n")
    os.replace(tmp, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
