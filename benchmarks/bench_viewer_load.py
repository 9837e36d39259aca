"""One e2e load of the viewer, two checkouts side by side (what the bench's loads cost).

Run: ``.venv/bin/python benchmarks/bench_viewer_load.py --store STORE --scene NAME
--a OTHER_CHECKOUT/.venv/bin/python [--b .venv/bin/python] [--reps 8] [--network 550 |
MBPS/RTT_MS] [--device sim-laptop-gpu]``

Starts ``nerfhub serve --store STORE`` once with each interpreter (each serves its own
checkout's viewer: ``client/``), then loads the scene in Debian's Chromium exactly as
``nerfhub bench e2e`` does (``browser_load``: a fresh context, the DevTools throttle, the
first frame, the capture; no fps window), alternating A and B (ABBA order) for the
pinned baseline and the variant negotiated for ``--device`` at 0 dB and 30 fps. Prints,
for each side and load, the median wall time of a load (what the bench stage pays), the
median latency, the part before the first frame (manifest + download + decode: what a
simulated device's load keeps of this browser's, its render being its LUT's) and each
part, and each side's reduction of that part against its own baseline.

Results of earlier comparisons: docs/results/e2e.md.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from contextlib import ExitStack
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from nerfhub.offline.evaluate.e2e.browser import browser_load, chromium  # noqa: E402
from nerfhub.offline.evaluate.e2e.config import SETTLE_MS, network_arg  # noqa: E402
from nerfhub.offline.evaluate.e2e.devices import MEASURED_DEVICE  # noqa: E402
from nerfhub.offline.evaluate.e2e.loads import PARTS, PageLoad  # noqa: E402
from nerfhub.offline.evaluate.e2e.servers import serve  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--store", type=Path, required=True)
    ap.add_argument("--scene", required=True)
    ap.add_argument("--a", required=True, help="the other checkout's Python (its .venv)")
    ap.add_argument("--b", default=sys.executable, help="this checkout's Python (default)")
    ap.add_argument("--reps", type=int, default=8)
    ap.add_argument(
        "--network", type=network_arg, default="550", help="a named network or MBPS/RTT_MS"
    )
    ap.add_argument(
        "--device",
        default=MEASURED_DEVICE,
        help="the device class the negotiated load sends (e.g. sim-laptop-gpu)",
    )
    args = ap.parse_args()

    queries = {
        "baseline": (
            f"scene={args.scene}&view=test:0&bench=off&settle={SETTLE_MS}&variant=baseline"
        ),
        "nerfhub": (
            f"scene={args.scene}&view=test:0&bench=off&settle={SETTLE_MS}"
            f"&device={args.device}&qtol=0&fps=30"
        ),
    }
    runs: dict[tuple[str, str], list[tuple[float, PageLoad]]] = {}
    with ExitStack() as stack:
        # each interpreter serves its own checkout's viewer
        servers = {
            side: stack.enter_context(serve(args.store, Path("/dev/null"), python=py))
            for side, py in (("A", args.a), ("B", args.b))
        }
        browser = stack.enter_context(chromium())
        for rep in range(args.reps):
            for side in ("A", "B") if rep % 2 == 0 else ("B", "A"):
                for kind, query in queries.items():
                    t = time.perf_counter()
                    load = browser_load(
                        browser, servers[side], query, args.network, fps_window=False
                    )
                    runs.setdefault((side, kind), []).append((time.perf_counter() - t, load))
    walls, before_render = {}, {}
    for (side, kind), loads in sorted(runs.items()):
        walls[side, kind] = statistics.median(w for w, _ in loads)
        latency = statistics.median(load.latency_ms for _, load in loads)
        parts = {p: statistics.median(load.parts[p] for _, load in loads) for p in PARTS}
        # what a simulated device's load keeps of this browser's (its render is its LUT's)
        before_render[side, kind] = statistics.median(
            sum(load.parts[p] for p in PARTS[:3]) for _, load in loads
        )
        print(
            f"{side} {kind:8s} {loads[0][1].variant}: wall {walls[side, kind]:.2f} s, "
            f"latency {latency:.0f} ms, before the first frame {before_render[side, kind]:.0f} "
            f"ms, parts {', '.join(f'{p[:-3]} {v:.0f}' for p, v in parts.items())} "
            f"({len(loads)} loads)"
        )
    for side in ("A", "B"):
        base, ours = before_render[side, "baseline"], before_render[side, "nerfhub"]
        print(f"{side}: reduction before the first frame {100 * (1 - ours / base):.1f} %")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
