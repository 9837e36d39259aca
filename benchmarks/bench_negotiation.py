"""Negotiation speed (issue 5 target): ≤ 20 µs median per decision, 4 widths × 60 variants.

Run: ``.venv/bin/python benchmarks/bench_negotiation.py [--loops 200] [--repeats 5]``.
Prints median / p99 µs per decision over a grid of contexts (every tolerance and fps
bucket, with and without Save-Data and network hints, with and without a LUT, a few
pinned ids) and writes ``benchmarks/results/negotiation.json``.

The catalog has the shape of a real one (docs/formats.md § Store and catalog)
and passes ``validate_catalog``: widths 16/32/48/64, 60 Pareto variants each (size and
PSNR rising together, distinct knobs, four blobs each), a baseline at width 16.
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import itertools
import json
import os
import platform
import statistics
import sys
import timeit
from pathlib import Path
from typing import Any, cast

from nerfhub.cache.knobs import BASELINE_ENCODING, KNOB_RANGES, KnobRecord, Knobs
from nerfhub.cache.schema import CATALOG_SCHEMA, validate_catalog
from nerfhub.server.context import FPS_BUCKETS, TOLERANCE_BUCKETS_DB, Context, parse_context
from nerfhub.server.negotiate import negotiate, prepare

WIDTHS = (16, 32, 48, 64)
PER_WIDTH = 60
#: A plausible phone: fps per width for each scene type (paper Fig. 21's shape).
LUT = {
    "synthetic": {16: 118.0, 32: 74.0, 48: 51.0, 64: 37.0},
    "forward": {16: 61.0, 32: 35.0, 48: 24.0, 64: 17.0},
}
RESULTS = Path(__file__).parent / "results" / "negotiation.json"


def _blob(label: str, size: int, media_type: str) -> dict[str, Any]:
    return {
        "sha256": hashlib.sha256(label.encode()).hexdigest(),
        "size": size,
        "media_type": media_type,
    }


def _variant(width: int, knobs: KnobRecord, rank: int, vid: str | None = None) -> dict[str, Any]:
    # Size and quality both rise with rank: a Pareto front, sorted by size.
    geometry = 150_000 + 4_000 * rank
    feat = 600_000 + 45_000 * rank + 20 * width
    mlp = 40 * width * width
    vid = vid or Knobs.from_dict(width, knobs).id
    blobs = {
        "geometry": _blob(f"{vid}/g", geometry, "application/vnd.google.draco"),
        "feat0": _blob(f"{vid}/0", feat, "image/png"),
        "feat1": _blob(f"{vid}/1", feat, "image/png"),
        "mlp": _blob(f"{vid}/m", mlp, "application/json"),
    }
    psnr = 20.0 + 0.2 * rank + width / 16
    return {
        "id": vid,
        "width": width,
        "knobs": dict(knobs),
        "psnr_db": psnr,
        "psnr_gt_db": psnr - 6.0,
        "ssim": 0.9,
        "ssim_gt": 0.85,
        "size_bytes": sum(b["size"] for b in blobs.values()),
        "blobs": blobs,
    }


def make_catalog() -> dict[str, Any]:
    names = list(KNOB_RANGES)
    grid = itertools.product(*(range(lo, hi + 1) for lo, hi in KNOB_RANGES.values()))
    combos = [
        cast(KnobRecord, dict(zip(names, c, strict=True)))
        for c in itertools.islice(grid, 0, None, 97)
    ]
    variants = {str(w): [_variant(w, combos[r], r) for r in range(PER_WIDTH)] for w in WIDTHS}
    base = cast(KnobRecord, dict(BASELINE_ENCODING))
    return {
        "schema": CATALOG_SCHEMA,
        "name": "bench",
        "scene": {"type": "synthetic", "resolution": [800, 800]},
        "widths": list(WIDTHS),
        "reference": {"width": WIDTHS[-1], "bits": 8, "views": [0, 1, 2]},
        "baseline": _variant(16, base, 40, vid="baseline"),
        "variants": variants,
        "cameras": [],
        "provenance": {"preset": "bench"},
    }


def contexts() -> list[tuple[Context, bool, str | None]]:
    """(context, with LUT, pinned) over the grid the module docstring describes."""
    nets = [{}, {"Downlink": "2.5", "RTT": "100"}, {"ECT": "3g"}]
    out: list[tuple[Context, bool, str | None]] = []
    for tol, fps, save, net, lut in itertools.product(
        TOLERANCE_BUCKETS_DB, FPS_BUCKETS, ("off", "on"), nets, (True, False)
    ):
        headers = {
            "NeRF-Device-Class": "pixel-7",
            "NeRF-Quality-Tolerance": f"{tol:g}",
            "NeRF-FPS-Target": str(fps),
            "Save-Data": save,
            **net,
        }
        out.append((parse_context(headers, {}), lut, None))
    for pinned in ("baseline", "best", "w32-bd1-cf0-cs0-pl0-qp6-qt10-dl0"):
        out.append((Context(), True, pinned))
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--loops", type=int, default=200, help="calls per timing")
    parser.add_argument("--repeats", type=int, default=5, help="timings per context")
    args = parser.parse_args()

    doc = validate_catalog(make_catalog())
    prepared = prepare(doc)
    prepare_s = min(timeit.repeat(lambda: prepare(doc), number=20, repeat=5)) / 20
    raw_s = min(timeit.repeat(lambda: negotiate(doc, LUT, Context()), number=20, repeat=5)) / 20

    per_call_us: list[float] = []
    rules: dict[str, int] = {}
    for ctx, with_lut, pinned in contexts():
        lut = LUT if with_lut else None
        rule = negotiate(prepared, lut, ctx, pinned=pinned).rule
        rules[rule] = rules.get(rule, 0) + 1
        times = timeit.repeat(
            functools.partial(negotiate, prepared, lut, ctx, pinned=pinned),
            number=args.loops,
            repeat=args.repeats,
        )
        per_call_us.append(min(times) / args.loops * 1e6)
    per_call_us.sort()
    median = statistics.median(per_call_us)
    p99 = per_call_us[min(len(per_call_us) - 1, round(0.99 * (len(per_call_us) - 1)))]

    print(f"catalog: {len(WIDTHS)} widths × {PER_WIDTH} variants; {len(per_call_us)} contexts")
    print(f"rules:   {', '.join(f'{k} {v}' for k, v in sorted(rules.items()))}")
    worst = per_call_us[-1]
    print(f"negotiate (prepared): median {median:.2f} µs, p99 {p99:.2f} µs, max {worst:.2f} µs")
    print(f"prepare():            {prepare_s * 1e6:.0f} µs per catalog")
    print(f"negotiate (raw doc):  {raw_s * 1e6:.0f} µs (prepares each call)")
    result = {
        "benchmark": "negotiation",
        "command": " ".join(["python benchmarks/bench_negotiation.py", *sys.argv[1:]]),
        "widths": list(WIDTHS),
        "variants_per_width": PER_WIDTH,
        "contexts": len(per_call_us),
        "loops": args.loops,
        "repeats": args.repeats,
        "python": platform.python_version(),
        "cpus": os.cpu_count(),
        "rules": rules,
        "median_us": median,
        "p99_us": p99,
        "max_us": worst,
        "target_median_us": 20.0,
        "prepare_us": prepare_s * 1e6,
        "negotiate_unprepared_us": raw_s * 1e6,
    }
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(result, indent=2) + "\n")
    return 0 if median <= 20.0 else 1


if __name__ == "__main__":
    sys.exit(main())
