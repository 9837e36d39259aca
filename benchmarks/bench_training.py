"""Training quality, time and memory on lego and fern (default preset), against targets.

Run: ``.venv/bin/python benchmarks/bench_training.py [--scenes lego fern] [--out DIR]``
(or ``make bench-training``). For each scene it runs ``nerfhub train --preset default``
(reusing a finished run in ``--out``), then scores every 8th test view with images written
by ``nerfhub render --score``: the model at every width (8 bits) and the baseline at width
16; lego also at 800×800 against ``../shared/data/nerf_synthetic_800/lego`` when present.
It measures the SMF gain per bit depth (fine-tuned vs plain MLP on truncated features,
width 16 and 64) on the same views, reports the stage-by-stage figures of the training
report (the field's volume render, the mesh with the field's colours), and writes
``benchmarks/results/training.json`` and the table in ``docs/results/training.md``.

Targets (issue #32; each row of the table says whether it is met): lego w64 ≥ 30.5 dB,
w16 ≥ 29.5 dB, w64 − w16 ≥ 0.7 dB, |w16 − baseline w16| ≤ 0.3 dB, w64 at 800×800 ≥ 29.0 dB,
SMF gain at 1 bit ≥ 2 dB; fern w64 ≥ 23.5 dB; training lego ≤ 60 min, fern ≤ 90 min,
peak memory ≤ 12 GB.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from nerfhub.offline.evaluate.training_figures import smf_table

ROOT = Path(__file__).resolve().parent.parent
DATA = {
    "lego": ROOT.parent / "shared" / "data" / "nerf_synthetic" / "lego",
    "fern": ROOT.parent / "shared" / "data" / "nerf_llff_data" / "fern",
}
DATA_800 = {"lego": ROOT.parent / "shared" / "data" / "nerf_synthetic_800" / "lego"}
TARGETS = {"lego": {"64": 30.5, "16": 29.5}, "fern": {"64": 23.5}}
#: lego's width 64 at 800×800 against the original renders
TARGET_800_DB = 29.0
#: the least width 64 − width 16 gap (widths must trade quality for speed)
TARGET_WIDTH_GAP_DB = 0.7
TARGET_MINUTES = {"lego": 60.0, "fern": 90.0}
TARGET_PEAK_GB = 12.0


def nerfhub(*args: str) -> str:
    res = subprocess.run(
        [sys.executable, "-m", "nerfhub", *args], capture_output=True, text=True, check=False
    )
    if res.returncode != 0:
        raise SystemExit(f"nerfhub {' '.join(args)} failed:\n{res.stderr}")
    return res.stdout


def render_score(
    rep: Path, data: Path, out: Path, width: int, every: int, *native: str
) -> dict[str, Any]:
    target = out / f"w{width}"
    if not (target / "scores.json").exists():
        nerfhub(
            "render",
            *native,
            "--rep",
            str(rep),
            "--data",
            str(data),
            "--split",
            "test",
            "--every",
            str(every),
            "--width",
            str(width),
            "--score",
            "--out",
            str(target),
        )
    scores: dict[str, Any] = json.loads((target / "scores.json").read_text())
    return scores


def run_scene(name: str, out_root: Path) -> dict[str, Any]:
    data = DATA[name]
    out = out_root / name
    t0 = time.perf_counter()
    if not (out / "train_report.json").exists():
        nerfhub("train", str(data), "--out", str(out), "--preset", "default")
    wall = time.perf_counter() - t0
    report = json.loads((out / "train_report.json").read_text())
    # synthetic: every 8th test view (25 of lego's 200); LLFF's test split is itself the
    # every-8th holdout, so all of it
    every = 8 if report["scene_type"] == "synthetic" else 1
    renders = out_root / f"{name}-renders"
    result: dict[str, Any] = {"train_report": report, "bench_wall_s": wall}
    result["model"] = {
        str(w): render_score(out / "model", data, renders / "model", w, every)["psnr_db"]
        for w in (16, 32, 48, 64)
    }
    result["model_ssim"] = {
        str(w): render_score(out / "model", data, renders / "model", w, every)["ssim"]
        for w in (16, 64)
    }
    if name in DATA_800 and DATA_800[name].exists():
        # every view of the 800² copy (it holds only the 25 every-8th test views), at 800²
        at800 = render_score(
            out / "model", DATA_800[name], renders / "model-800", 64, 1, "--native"
        )
        result["model_800"] = {"64": at800["psnr_db"], "ssim": at800["ssim"]}
    base = render_score(out / "baseline", data, renders / "baseline", 16, every)
    result["baseline"] = {"16": base["psnr_db"], "ssim": base["ssim"]}
    result["smf"] = smf_table(out / "model", data, int(report["downscale"]), every)["cells"]
    return result


def _mark(ok: bool) -> str:
    return "✓" if ok else "✗"


def markdown(results: dict[str, Any], command: str) -> str:
    lines = [
        "# Training results",
        "",
        f"Command: `{command}` (2-core CPU, JAX on CPU). PSNR/SSIM against ground truth on "
        "every 8th test view of synthetic scenes and LLFF's whole test split (itself every 8th "
        "image), images from `nerfhub render --score`, at the training resolution given per "
        "scene. Times are those of the last `nerfhub train` invocation; a stage reused from an "
        "earlier run shows as reused.",
        "",
        "| scene | figure | target | measured | met |",
        "|---|---|---|---|---|",
    ]
    for name, r in results.items():
        rep = r["train_report"]
        t = rep["timings"]
        res = rep["resolution"]
        lines.append(
            f"| {name} | training resolution, triangles, atlas (patch) | — | {res[0]}×{res[1]}, "
            f"{rep['triangles']:,}, {rep['atlas'][0]}×{rep['atlas'][1]} "
            f"({rep.get('patch', 1)}-texel patches) | |"
        )
        stages = rep.get("eval", {}).get("stages")
        if stages:
            lines.append(
                f"| {name} | field volume render PSNR / mesh with the field's colours | — | "
                f"{stages['field_psnr_db']:.2f} / {stages['bake_psnr_db']:.2f} dB | |"
            )
        for w in ("64", "48", "32", "16"):
            tgt = TARGETS.get(name, {}).get(w)
            got = r["model"][w]
            lines.append(
                f"| {name} | model width {w}, 8-bit PSNR | "
                f"{f'≥ {tgt:.1f} dB' if tgt else '—'} | {got:.2f} dB | "
                f"{_mark(got >= tgt) if tgt else ''} |"
            )
        gap = r["model"]["64"] - r["model"]["16"]
        lines.append(
            f"| {name} | width 64 − width 16 | ≥ {TARGET_WIDTH_GAP_DB} dB | {gap:+.2f} dB | "
            f"{_mark(gap >= TARGET_WIDTH_GAP_DB)} |"
        )
        lines.append(
            f"| {name} | model SSIM w64 / w16 | — | {r['model_ssim']['64']:.4f} / "
            f"{r['model_ssim']['16']:.4f} | |"
        )
        if "model_800" in r:
            got = r["model_800"]["64"]
            lines.append(
                f"| {name} | width 64 at 800×800 vs the original renders (SSIM) | "
                f"≥ {TARGET_800_DB} dB | {got:.2f} dB ({r['model_800']['ssim']:.4f}) | "
                f"{_mark(got >= TARGET_800_DB)} |"
            )
        lines.append(
            f"| {name} | baseline width 16 PSNR (SSIM) | — | {r['baseline']['16']:.2f} dB "
            f"({r['baseline']['ssim']:.4f}) | |"
        )
        diff = r["model"]["16"] - r["baseline"]["16"]
        lines.append(
            f"| {name} | progressive w16 − baseline w16 | within 0.3 dB | {diff:+.2f} dB | "
            f"{_mark(abs(diff) <= 0.3)} |"
        )
        for d in range(1, 5):
            g16, g64 = r["smf"][f"16:{d}"], r["smf"][f"64:{d}"]
            ok = _mark(min(g16["gain_db"], g64["gain_db"]) >= 2.0) if d == 1 else ""
            lines.append(
                f"| {name} | SMF gain at {d} bit (w16 / w64) | "
                f"{'≥ 2 dB' if d == 1 else 'shrinking'} | {g16['gain_db']:+.2f} / "
                f"{g64['gain_db']:+.2f} dB | {ok} |"
            )
        total = t["train_total_s"] / 60
        limit = TARGET_MINUTES.get(name, 60.0)
        reused = " (field reused from an earlier run)" if t.get("field_s", 0) < 1 else ""
        lines.append(
            f"| {name} | training + baking, model + baseline | ≤ {limit:.0f} min | "
            f"{total:.1f} min{reused} | {_mark(total <= limit and not reused)} |"
        )
        peak = rep["peak_memory_gb"]
        lines.append(
            f"| {name} | peak memory | ≤ {TARGET_PEAK_GB:.0f} GB | {peak:.2f} GB | "
            f"{_mark(peak <= TARGET_PEAK_GB)} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--scenes", nargs="+", default=["lego", "fern"], choices=sorted(DATA))
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "runs")
    args = ap.parse_args(argv)
    missing = [n for n in args.scenes if not DATA[n].exists()]
    if missing:
        print(f"skipping {missing}: ../shared/data is absent", file=sys.stderr)
    results = {n: run_scene(n, args.out) for n in args.scenes if n not in missing}
    command = "python benchmarks/bench_training.py " + " ".join(argv or sys.argv[1:])
    (ROOT / "benchmarks" / "results").mkdir(parents=True, exist_ok=True)
    text = json.dumps({"command": command, "results": results}, indent=1) + "\n"
    # paths relative to the project root, so the committed file names no machine's layout
    text = text.replace(str(ROOT.parent) + "/", "../").replace(str(ROOT) + "/", "")
    (ROOT / "benchmarks" / "results" / "training.json").write_text(text)
    md = markdown(results, command)
    path = ROOT / "docs" / "results" / "training.md"
    path.parent.mkdir(parents=True, exist_ok=True)
    old = path.read_text() if path.exists() else ""
    path.write_text(with_table(old, md))
    print(md)
    return 0


BEGIN, END = "<!-- bench_training: begin -->", "<!-- bench_training: end -->"


def with_table(old: str, table: str) -> str:
    """``docs/results/training.md`` with ``table`` in place of the last one: the text between
    the markers is replaced, everything around it (the hand-written history) kept; a file
    without markers keeps its old text below the new table, under "Earlier runs"."""
    block = f"{BEGIN}\n{table}{END}\n"
    if BEGIN in old and END in old:
        head, rest = old.split(BEGIN, 1)
        after = rest.split(END, 1)[1].lstrip("\n")
        return head + block + (f"\n{after}" if after else "")
    if not old.strip():
        return block
    return f"{block}\n## Earlier runs\n\n{old}"


if __name__ == "__main__":
    raise SystemExit(main())
