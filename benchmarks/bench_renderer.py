"""Reference-renderer speed (issue 2 target): 200×200 ≤ 0.2 s, 800×800 ≤ 2 s, 100k triangles.

Run: ``.venv/bin/python benchmarks/bench_renderer.py [--triangles 100000] [--repeats 7]``
(or ``make bench-renderer``). Prints a table of median / min / max seconds per view and
writes ``benchmarks/results/renderer.json``.

The scene imitates a baked MobileNeRF mesh: unshared quads (2 triangles, 4 vertices each)
scattered over three nested shells around the origin, each quad with its own 4×4-texel
atlas patch, about a quarter of the texels transparent (alpha discard exercised), seen by
lego's camera (camera_angle_x 0.691, distance 4). The MLP is width 64 (the widest).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from nerfhub.offline.data.camera import Camera, look_at
from nerfhub.offline.render.reference import SceneRenderer
from nerfhub.offline.scene.atlas import FeatureAtlas
from nerfhub.offline.scene.mesh import Mesh
from nerfhub.offline.scene.mlp import MLPWeights

PATCH = 4  # texels per quad side


def make_scene(n_triangles: int, seed: int = 0) -> tuple[Mesh, FeatureAtlas]:
    rng = np.random.default_rng(seed)
    n_quads = n_triangles // 2
    # quad centres on three shells; size such that the shells are mostly closed
    radii = rng.choice([0.6, 0.9, 1.2], size=n_quads)
    normal = rng.standard_normal((n_quads, 3))
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    centre = normal * radii[:, None]
    tangent = np.cross(normal, rng.standard_normal((n_quads, 3)))
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    bitangent = np.cross(normal, tangent)
    half = np.sqrt(4 * np.pi * radii**2 / (n_quads / 3)) * 0.6
    corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], np.float64)
    verts = (
        centre[:, None, :]
        + half[:, None, None]
        * (
            corners[None, :, 0:1] * tangent[:, None, :]
            + corners[None, :, 1:2] * bitangent[:, None, :]
        )
    ).reshape(-1, 3)
    # atlas: quads in a grid of PATCH×PATCH patches, UVs at the patch's outer texel centres
    per_row = int(np.ceil(np.sqrt(n_quads)))
    side = per_row * PATCH
    q = np.arange(n_quads)
    c0 = (q % per_row) * PATCH
    r0 = (q // per_row) * PATCH
    lo_u, hi_u = (c0 + 0.5) / side, (c0 + PATCH - 0.5) / side
    top_v, bot_v = 1 - (r0 + 0.5) / side, 1 - (r0 + PATCH - 0.5) / side
    uv = np.stack(
        [
            np.stack([lo_u, bot_v], 1),
            np.stack([hi_u, bot_v], 1),
            np.stack([hi_u, top_v], 1),
            np.stack([lo_u, top_v], 1),
        ],
        axis=1,
    ).reshape(-1, 2)
    base = (q * 4)[:, None]
    faces = np.concatenate(
        [base + np.array([0, 1, 2]), base + np.array([0, 2, 3])], axis=1
    ).reshape(-1, 3)
    feats = rng.random((side, side, 8))
    alpha = rng.random((side, side)) > 0.25
    return Mesh(verts, uv, faces), FeatureAtlas.from_float(feats, alpha)


def lego_camera(size: int) -> Camera:
    f = 0.5 * size / np.tan(0.5 * 0.6911112070083618)
    eye = np.array([2.5, -2.8, 1.6])
    eye *= 4.0 / np.linalg.norm(eye)
    return Camera(size, size, f, f, size / 2, size / 2, look_at(eye, np.zeros(3)))


def time_views(renderer: SceneRenderer, size: int, repeats: int) -> list[float]:
    cam = lego_camera(size)
    renderer.render(cam)  # warm-up (numba compile is cached on disk, first call loads it)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        renderer.render(cam)
        times.append(time.perf_counter() - t0)
    return times


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--triangles", type=int, default=100_000)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "renderer.json")
    args = ap.parse_args(argv)
    mesh, atlas = make_scene(args.triangles)
    renderer = SceneRenderer(mesh, atlas, MLPWeights.random(64, seed=1))
    targets = {200: 0.2, 800: 2.0}
    rows = {}
    print(f"scene: {mesh.n_faces} triangles, atlas {atlas.width}x{atlas.height}, MLP width 64")
    print(f"{'view':>9} {'median s':>9} {'min s':>7} {'max s':>7} {'target s':>9}  ok")
    for size, target in targets.items():
        t = time_views(renderer, size, args.repeats)
        med = statistics.median(t)
        rows[str(size)] = {"median_s": med, "min_s": min(t), "max_s": max(t), "target_s": target}
        ok = "yes" if med <= target else "NO"
        print(f"{size:>4}x{size:<4} {med:9.3f} {min(t):7.3f} {max(t):7.3f} {target:9.2f}  {ok}")
    report = {
        "benchmark": "reference renderer",
        "command": "python benchmarks/bench_renderer.py " + " ".join(argv or sys.argv[1:]),
        "triangles": mesh.n_faces,
        "atlas": [atlas.width, atlas.height],
        "cpus": os.cpu_count(),
        "repeats": args.repeats,
        "views": rows,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
