"""Where one width's cold NSGA-II search spends its time.

Run: ``.venv/bin/python benchmarks/bench_search.py --store STORE --name NAME [--width 64]
[--generations 4] [--views 10] [--polish-slack 0.1] [--top 30]`` on a scene of STORE that
``nerfhub build`` trained (its model and baseline).

It scores the baseline as ``nerfhub profile`` does (for the hypervolume's reference
size), then runs ``search_width`` on a fresh memo and G-buffer folder under cProfile, and
prints the wall time, the counts (configurations, rasterized meshes, quality scores) and
the costliest functions by own time and by cumulative time. Nothing is written outside a
temporary folder, which is removed at the end. Figures: docs/profiling.md § The search.
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import shutil
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from nerfhub.cache.knobs import baseline_knobs
from nerfhub.errors import InputError
from nerfhub.offline.profile.parallel import EvalContext, EvalSpec, one_blas_thread
from nerfhub.offline.profile.profiler import load_ground_truth
from nerfhub.offline.profile.quality import reference_images, sample_views
from nerfhub.offline.profile.search import SearchConfig, search_width
from nerfhub.offline.publish.build import scene_work
from nerfhub.offline.scene.representation import Representation


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--store", type=Path, required=True, help="the store the scene was built in")
    ap.add_argument("--name", required=True, help="the scene's name in the store")
    ap.add_argument("--width", type=int, default=64)
    ap.add_argument("--generations", type=int, default=4)
    ap.add_argument("--views", type=int, default=10)
    ap.add_argument("--polish-slack", type=float, default=SearchConfig().polish_slack)
    ap.add_argument("--top", type=int, default=30)
    args = ap.parse_args(argv)
    try:
        train = scene_work(args.store, args.name) / "train"
        model_dir, base_dir = train / "model", train / "baseline"
        model = Representation.load(model_dir)
    except InputError as exc:
        print(f"bench_search: {exc}", file=sys.stderr)
        return 2
    tmp = Path(tempfile.mkdtemp(prefix="bench-search-"))
    try:
        if args.width not in model.widths:
            print(f"width {args.width} is not one of the model's {model.widths}", file=sys.stderr)
            return 2
        frames = model.frames_of("train")
        views = sample_views([f.camera for f in frames], args.views, 0)
        cams = [frames[i].camera for i in views]
        refs = reference_images(model, cams)
        gt = load_ground_truth(model, views)
        has_base = base_dir.is_dir()
        spec = EvalSpec(
            str(model_dir), str(base_dir) if has_base else None, cams, refs, gt, str(tmp)
        )
        ctx = EvalContext(spec)
        bc = ctx.baseline_costs or ctx.costs
        ref_size = float(bc.size(baseline_knobs(bc.rep.widths[0])))
        config = replace(
            SearchConfig(), max_generations=args.generations, polish_slack=args.polish_slack
        )
        prof = cProfile.Profile()
        t0 = time.perf_counter()
        prof.enable()
        with one_blas_thread():  # as `nerfhub profile` computes
            res = search_width(args.width, ctx.costs, ref_size, config)
        prof.disable()
        wall = time.perf_counter() - t0
        ev = ctx.costs.quality_evaluator
        print(
            f"width {args.width}, {res.generations} generations: {wall:.1f} s; "
            f"{len(res.seen)} configurations ({res.polished} from polish), "
            f"{ev.rasterizations if ev else 0} meshes rasterized, "
            f"{ctx.costs.quality_computed} quality scores; {model.mesh.n_faces:,} triangles"
        )
        stats = pstats.Stats(prof)
        stats.sort_stats("tottime").print_stats(args.top)
        stats.sort_stats("cumulative").print_stats(args.top)
        ctx.memo.close()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
