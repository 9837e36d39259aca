"""One e2e load of the viewer, two checkouts side by side (issue #7's hour: the browser loads).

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

Measured 2026-12-17 on lego (the bench store of 0a3216e, 550 Mbit/s, 16 loads each, 2 cores,
nothing else running), A = 6b6b7df, B = the viewer preloading its module graph and
capturing the frame already drawn: wall 4.46 -> 4.13 s (0.926), latency 1,557 -> 1,564 ms.
"""

from __future__ import annotations

import argparse
import os
import secrets
import socket
import statistics
import subprocess
import sys
import time
import urllib.request
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from nerfhub.offline.evaluate import e2e as e2e  # noqa: E402


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _serve(python: str, store: Path) -> tuple[subprocess.Popen[bytes], str]:
    port = _port()
    env = {**os.environ, "NERFHUB_ADMIN_TOKEN": secrets.token_hex(16)}
    proc = subprocess.Popen(
        [python, "-m", "nerfhub", "serve", "--store", str(store), "--port", str(port)],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    base = f"http://127.0.0.1:{port}"
    for _ in range(600):
        try:
            with urllib.request.urlopen(f"{base}/healthz", timeout=1):
                return proc, base
        except OSError:
            if proc.poll() is not None:
                break
            time.sleep(0.1)
    proc.terminate()
    raise SystemExit(f"{python} -m nerfhub serve did not start")


PARTS = ("manifest_ms", "download_ms", "decode_ms", "render_ms")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--store", type=Path, required=True)
    ap.add_argument("--scene", required=True)
    ap.add_argument("--a", required=True, help="the other checkout's Python (its .venv)")
    ap.add_argument("--b", default=sys.executable, help="this checkout's Python (default)")
    ap.add_argument("--reps", type=int, default=8)
    ap.add_argument(
        "--network", type=e2e.network_arg, default="550", help="a named network or MBPS/RTT_MS"
    )
    ap.add_argument(
        "--device",
        default=e2e.MEASURED_DEVICE,
        help="the device class the negotiated load sends (e.g. sim-laptop-gpu)",
    )
    args = ap.parse_args()

    from playwright.sync_api import sync_playwright

    servers = {side: _serve(py, args.store) for side, py in (("A", args.a), ("B", args.b))}
    queries = {
        "baseline": (
            f"scene={args.scene}&view=test:0&bench=off&settle={e2e.SETTLE_MS}&variant=baseline"
        ),
        "nerfhub": (
            f"scene={args.scene}&view=test:0&bench=off&settle={e2e.SETTLE_MS}"
            f"&device={args.device}&qtol=0&fps=30"
        ),
    }
    runs: dict[tuple[str, str], list[tuple[float, dict[str, Any]]]] = {}
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=str(e2e.CHROMIUM), args=e2e.CHROMIUM_ARGS)
            for rep in range(args.reps):
                for side in ("A", "B") if rep % 2 == 0 else ("B", "A"):
                    for kind, query in queries.items():
                        t = time.perf_counter()
                        load = e2e.browser_load(
                            browser, servers[side][1], query, args.network, fps_window=False
                        )
                        runs.setdefault((side, kind), []).append((time.perf_counter() - t, load))
            browser.close()
    finally:
        for proc, _ in servers.values():
            proc.terminate()
    walls, before_render = {}, {}
    for (side, kind), loads in sorted(runs.items()):
        walls[side, kind] = statistics.median(w for w, _ in loads)
        latency = statistics.median(float(load["latency_ms"]) for _, load in loads)
        parts = {p: statistics.median(float(load["parts"][p]) for _, load in loads) for p in PARTS}
        # what a simulated device's load keeps of this browser's (its render is its LUT's)
        before_render[side, kind] = statistics.median(
            sum(float(load["parts"][p]) for p in PARTS[:3]) for _, load in loads
        )
        print(
            f"{side} {kind:8s} {loads[0][1]['variant']}: wall {walls[side, kind]:.2f} s, "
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
