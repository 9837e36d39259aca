"""Issue #4 targets: profiling lego and fern (default preset) with NSGA-II vs the exact front.

Run: ``.venv/bin/python benchmarks/bench_profile.py [--scenes lego fern] [--store DIR]
[--runs DIR] [--workers 2]`` (or ``make bench-profile``). For each scene it takes the
trained model and baseline of ``--runs/SCENE`` (``benchmarks/bench_training.py``'s output)
or, when absent, trains them with ``nerfhub train --preset default``; then

1. ``nerfhub profile`` on a fresh memo, timed: NSGA-II per width (widest first, each
   warm-started from the front before it; in parallel workers with ``--cold-widths``),
   Pareto variants encoded into the store, the catalog published;
2. ``nerfhub profile --exact`` on the same memo: the same seeded searches (memo lookups)
   plus every width's exhaustive front, for the hypervolume ratio.

It writes ``benchmarks/results/profiling.json``, the table in ``docs/results/profiling.md``
and the plots beside it.

Targets (issue #4, lego): hypervolume ≥ 0.98 of the exact front's for every width;
profiling all four widths ≤ 15 min on 2 cores; ≤ 60 stored variants per width, none
dominated; at the baseline's quality the smallest variant ≥ 60 % smaller than the baseline.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
DATA = {
    "lego": ROOT.parent / "shared" / "data" / "nerf_synthetic" / "lego",
    "fern": ROOT.parent / "shared" / "data" / "nerf_llff_data" / "fern",
}
RESULTS = ROOT / "benchmarks" / "results" / "profiling.json"
DOC = ROOT / "docs" / "results" / "profiling.md"


def nerfhub(*args: str) -> None:
    res = subprocess.run([sys.executable, "-m", "nerfhub", *args], check=False)
    if res.returncode != 0:
        raise SystemExit(f"nerfhub {' '.join(args)} failed ({res.returncode})")


def prepare(scene: str, store: Path, runs: Path | None) -> None:
    train = store / "work" / scene / "train"
    if (train / "model" / "representation.json").exists():
        return
    src = None if runs is None else runs / scene
    if src is not None and (src / "model" / "representation.json").exists():
        train.mkdir(parents=True, exist_ok=True)
        for part in ("model", "baseline"):
            shutil.copytree(src / part, train / part, dirs_exist_ok=True)
        shutil.copy2(src / "train_report.json", train / "train_report.json")
        return
    nerfhub("train", str(DATA[scene]), "--out", str(train), "--preset", "default")


def run_scene(scene: str, store: Path, runs: Path | None, workers: int) -> dict[str, Any]:
    prepare(scene, store, runs)
    prof = store / "work" / scene / "profile"
    for memo in prof.glob("memo-*"):
        shutil.rmtree(memo)  # an honest timing starts from an empty memo
    t0 = time.perf_counter()
    nerfhub(
        "profile",
        "--store",
        str(store),
        "--name",
        scene,
        "--workers",
        str(workers),
        "--report",
        str(prof / "search.json"),
    )
    search_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    nerfhub(
        "profile",
        "--store",
        str(store),
        "--name",
        scene,
        "--workers",
        str(workers),
        "--exact",
        "--report",
        str(prof / "exact.json"),
    )
    exact_s = time.perf_counter() - t0
    search = json.loads((prof / "search.json").read_text())
    exact = json.loads((prof / "exact.json").read_text())
    for report in (search, exact):
        report.pop("plots", None)  # machine paths; the copies beside the doc are below
    plots = {}
    for name in ("fronts", "indicators"):
        dest = DOC.parent / f"profiling-{scene}-{name}.png"
        shutil.copy2(prof / f"{name}.png", dest)
        plots[name] = dest.name
    return {
        "search": search,
        "exact": exact,
        "search_wall_s": search_s,
        "exact_wall_s": exact_s,
        "plots": plots,
    }


def table(results: dict[str, Any], command: str) -> str:
    lines = [
        "# Profiling results (issue #4)",
        "",
        f"Command: `{command}` (2-core CPU). Quality = PSNR of a variant's reference render "
        "against the highest-quality render (widest MLP, 8 bits, lossless mesh) on 10 sampled "
        "training views (paper §3.3.2); size = feat0 + feat1 PNG + Draco geometry + MLP JSON. "
        "The first `nerfhub profile` starts from an empty memo (its wall time is the "
        "profiling time); the second adds `--exact` on the same memo.",
        "",
        "| scene | width | NSGA-II HV / exact HV | target | generations | evaluated | "
        "stored variants | smallest at baseline quality | reduction vs baseline |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for scene, r in results.items():
        ex = r["exact"]
        for w, wr in ex["widths"].items():
            ratio = wr["hypervolume_ratio"]
            s = wr["smallest_at_baseline_quality"]
            ratio_s = "n/a" if ratio is None else f"{ratio:.4f}"
            size_s = "none" if s is None else f"{s['size_bytes'] / 1e6:.3f} MB"
            red_s = "—" if s is None else f"{100 * s['reduction']:.1f} %"
            lines.append(
                f"| {scene} | {w} | {ratio_s} | ≥ 0.98 | {wr['generations']} | "
                f"{wr['evaluations']} | {wr['variants']} | {size_s} | {red_s} |"
            )
    lines += ["", "| scene | figure | target | measured |", "|---|---|---|---|"]
    for scene, r in results.items():
        ex = r["exact"]
        b = ex["baseline"]
        s = ex["smallest_at_baseline_quality"]
        lines += [
            f"| {scene} | profiling wall time, 4 widths | ≤ 15 min | "
            f"{r['search_wall_s'] / 60:.1f} min |",
            f"| {scene} | exact fronts (on the memo) | — | {r['exact_wall_s'] / 60:.1f} min |",
            f"| {scene} | baseline size / quality vs reference | — | "
            f"{b['size_bytes'] / 1e6:.3f} MB / {b['psnr_db']:.2f} dB |",
            f"| {scene} | smallest variant at baseline quality | ≥ 60 % smaller | "
            + (
                "none"
                if s is None
                else f"{s['variant']}: {s['size_bytes'] / 1e6:.3f} MB, "
                f"{100 * s['reduction']:.1f} % smaller"
            )
            + " |",
        ]
    lines.append("")
    for scene, r in results.items():
        lines += [
            f"## {scene}",
            "",
            f"![fronts]({r['plots']['fronts']})",
            "",
            f"![indicators]({r['plots']['indicators']})",
            "",
        ]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenes", nargs="+", default=["lego", "fern"], choices=sorted(DATA))
    ap.add_argument("--store", type=Path, default=Path("/tmp/nerfhub-bench-store"))
    ap.add_argument(
        "--runs",
        type=Path,
        default=None,
        help="bench_training.py's --out: reuse its trained models",
    )
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    command = "python benchmarks/bench_profile.py " + " ".join(sys.argv[1:])
    old = json.loads(RESULTS.read_text())["results"] if RESULTS.exists() else {}
    results = {**old}
    for scene in args.scenes:
        results[scene] = run_scene(scene, args.store, args.runs, args.workers)
        RESULTS.parent.mkdir(parents=True, exist_ok=True)
        RESULTS.write_text(json.dumps({"command": command, "results": results}, indent=1))
        DOC.write_text(table(results, command))
    print(DOC.read_text())


if __name__ == "__main__":
    main()
