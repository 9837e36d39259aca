"""The viewer's ``settle=`` side by side: when, after the navigation, the measured request goes out.

Run: ``.venv/bin/python benchmarks/bench_settle.py --store STORE --scene NAME
[--settle 0,1300] [--reps 6] [--network MBPS/RTT_MS] [--device sim-laptop-gpu]``

Serves STORE once and loads, in fresh Chromium contexts throttled as ``nerfhub bench e2e``
throttles them (``browser_load``'s first-frame report, no fps window), the variant
negotiated for ``--device`` at 0 dB / 30 fps and the pinned baseline at each ``settle``
value, rotating the order every repetition. Prints per load the latency and its parts,
then per side the medians of the part before the first frame (manifest + download +
decode: what a simulated device keeps of this browser's load) and the reduction that part
gives against the baseline's.

``nerfhub bench e2e`` loads at ``SETTLE_MS``; the measurements that chose it are in
docs/results/e2e.md.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from nerfhub.offline.evaluate.e2e.browser import browser_load, chromium  # noqa: E402
from nerfhub.offline.evaluate.e2e.config import SETTLE_MS, network_arg  # noqa: E402
from nerfhub.offline.evaluate.e2e.loads import PageLoad  # noqa: E402
from nerfhub.offline.evaluate.e2e.servers import serve  # noqa: E402


def _settles(text: str) -> list[int]:
    try:
        values = [int(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected milliseconds, e.g. 0,1300") from None
    if not values or any(v < 0 or v > 10_000 for v in values):
        raise argparse.ArgumentTypeError(f"{text!r}: each value 0..10000 ms")
    return values


def _pre(load: PageLoad) -> float:
    return load.latency_ms - load.parts["render_ms"]


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--store", required=True, type=Path, help="a store with the scene")
    ap.add_argument("--scene", required=True)
    ap.add_argument("--settle", type=_settles, default=[0, SETTLE_MS])
    ap.add_argument("--reps", type=int, default=6)
    ap.add_argument("--network", type=network_arg, default=(10.05, 10.0), help="MBPS/RTT_MS")
    ap.add_argument("--device", default="sim-laptop-gpu")
    args = ap.parse_args()
    if not (args.store / "catalogs").is_dir():
        ap.error(f"--store {args.store}: no catalogs/ folder (build one with `nerfhub build`)")
    if args.reps < 1:
        ap.error("--reps: at least 1")
    base_q = f"scene={args.scene}&view=test:0&bench=off"
    sides = [
        (f"{kind} settle={ms}", f"{base_q}&settle={ms}&{extra}")
        for ms in args.settle
        for kind, extra in (
            ("nerfhub", f"device={args.device}&qtol=0&fps=30"),
            ("baseline", "variant=baseline"),
        )
    ]
    got: dict[str, list[PageLoad]] = {name: [] for name, _ in sides}
    with serve(args.store, Path("/dev/null")) as base, chromium() as browser:
        browser_load(browser, base, sides[0][1], args.network, fps_window=False)  # warm
        for rep in range(args.reps):
            k = rep % len(sides)
            for name, query in sides[k:] + sides[:k]:
                load = browser_load(browser, base, query, args.network, fps_window=False)
                got[name].append(load)
                parts = ", ".join(f"{p} {v:.0f}" for p, v in load.parts.items())
                print(f"{name:24s} rep {rep}: {load.latency_ms:6.0f} ms ({parts})", flush=True)
    print("\nmedian before the first frame (manifest + download + decode), ms:")
    for ms in args.settle:
        n = statistics.median(_pre(x) for x in got[f"nerfhub settle={ms}"])
        b = statistics.median(_pre(x) for x in got[f"baseline settle={ms}"])
        m = statistics.median(x.parts["manifest_ms"] for x in got[f"nerfhub settle={ms}"])
        print(
            f"  settle={ms:5d}: nerfhub {n:6.0f}  baseline {b:6.0f}  reduction "
            f"{1 - n / b:6.1%}  (nerfhub's manifest {m:.0f} ms)"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
