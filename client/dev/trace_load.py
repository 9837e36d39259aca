"""Dev tool: where one viewer load's CPU goes, from a Chromium trace.

Serves STORE (`nerfhub serve` on a free port), loads `/?QUERY` once to warm the server,
then once more in a fresh context throttled like `nerfhub bench e2e` (CDP, per-URL rules)
with `browser.start_tracing` on, and prints, from the load's start (the viewer's request,
`latency_ms` before `nerfhub:first-frame`) to its first frame: the busy time of each thread
(renderer main, GPU main, the Draco worker, ...) and the compositor's frames (`SwapBuffers`),
then the load's parts (what such traces showed: docs/results/e2e.md).

    .venv/bin/python client/dev/trace_load.py --store benchmarks/stores/lego \
        --query 'scene=lego&qtol=0&fps=30&device=sim-laptop-gpu&view=test:0&bench=off' \
        --network 10.05/10 --trace /tmp/lego-trace.json
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from collections import defaultdict
from pathlib import Path
from typing import Any

from nerfhub.offline.evaluate.e2e.browser import (
    FIRST_FRAME_OR_ERROR,
    browser_load,
    chromium,
    record_events,
    throttle,
)
from nerfhub.offline.evaluate.e2e.config import LOAD_TIMEOUT_MS, POLL_MS, network_arg
from nerfhub.offline.evaluate.e2e.servers import serve

CATEGORIES = ["devtools.timeline", "blink.user_timing", "v8.execute", "gpu", "viz", "toplevel"]
#: the top-level task events of a thread ("toplevel" category), nothing nested in them
TASKS = {"ThreadControllerImpl::RunTask", "ThreadPool_RunTask"}


def busy(events: list[dict[str, Any]], t0: float, t1: float) -> dict[str, float]:
    """ms of top-level tasks per thread that start within [t0, t1] (trace µs)."""
    names = {
        (e["pid"], e["tid"]): e["args"]["name"] for e in events if e.get("name") == "thread_name"
    }
    out: dict[str, float] = defaultdict(float)
    for e in events:
        if e.get("ph") == "X" and e.get("name") in TASKS and t0 <= e["ts"] <= t1:
            out[names.get((e["pid"], e["tid"]), str(e["tid"]))] += e.get("dur", 0) / 1000
    return dict(sorted(out.items(), key=lambda kv: -kv[1]))


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--store", required=True, type=Path, help="a store with the scene")
    ap.add_argument("--query", required=True, help="the viewer's query string (scene=...)")
    ap.add_argument("--network", type=network_arg, default=None, help="MBPS/RTT_MS (default: none)")
    ap.add_argument("--trace", type=Path, default=None, help="keep the trace JSON here")
    ap.add_argument(
        "--client-dir",
        type=Path,
        default=None,
        help="serve this viewer (a client/ folder, e.g. of an older worktree) instead",
    )
    args = ap.parse_args()
    if not (args.store / "catalogs").is_dir():
        ap.error(f"--store {args.store}: no catalogs/ folder (build one with `nerfhub build`)")
    trace = args.trace or Path(tempfile.mkdtemp()) / "trace.json"
    if args.client_dir is not None:
        if not (args.client_dir / "index.html").is_file():
            ap.error(f"--client-dir {args.client_dir}: no index.html (give a client/ folder)")
        if not (args.client_dir / "node_modules" / "three").is_dir():
            ap.error(
                f"--client-dir {args.client_dir}: no node_modules/three (copy the checkout's "
                "client/node_modules into it, or run `npm ci` there)"
            )
    serve_args = [] if args.client_dir is None else ["--client-dir", str(args.client_dir)]
    with (
        serve(args.store, trace.with_suffix(".serve.log"), serve_args) as base,
        chromium() as browser,
    ):
        browser_load(browser, base, args.query, args.network, fps_window=False)
        context = browser.new_context(viewport={"width": 1100, "height": 900})
        page = context.new_page()
        if args.network is not None:
            throttle(context, page, args.network)
        page.add_init_script(record_events())
        browser.start_tracing(page=page, path=str(trace), categories=CATEGORIES)
        page.goto(f"{base}/?{args.query}", wait_until="commit")
        page.wait_for_function(
            FIRST_FRAME_OR_ERROR,
            timeout=LOAD_TIMEOUT_MS,
            polling=POLL_MS,  # not on every animation frame: config.POLL_MS says why
        )
        browser.stop_tracing()
        recorded = page.evaluate("window.__nh")
        context.close()
    failed = [e for e in recorded if e["name"] == "nerfhub:error"]
    if failed:
        print(f"the viewer failed: {failed[0]['detail']}", file=sys.stderr)
        return 2
    detail = next(e for e in recorded if e["name"] == "nerfhub:first-frame")["detail"]
    doc = json.loads(trace.read_text())
    events = doc["traceEvents"] if isinstance(doc, dict) else doc
    first = next(e["ts"] for e in events if e.get("name") == "nerfhub:first-frame")
    start = first - detail["latency_ms"] * 1000
    swaps = [
        e
        for e in events
        if e.get("name") == "SkiaOutputSurfaceImplOnGpu::SwapBuffers" and start <= e["ts"] <= first
    ]
    print(f"load of {detail['variant']}: {detail['latency_ms']:.0f} ms to the first frame")
    print("  parts: " + ", ".join(f"{k} {v:.0f}" for k, v in detail["parts"].items()))
    for role, t in detail.get("blobs", {}).items():
        print(
            f"  {role:9s} {t['bytes']:>10,d} B  requested {t['requested_ms']:6.0f}  "
            f"arrived {t['arrived_ms']:6.0f}  decoded {t['decoded_ms']:6.0f}"
        )
    swap_ms = sum(e.get("dur", 0) for e in swaps) / 1000
    print(f"  compositor frames: {len(swaps)}, {swap_ms:.0f} ms of SwapBuffers")
    print("  busy ms per thread (tasks started in the load):")
    for name, ms in busy(events, start, first).items():
        if ms >= 1:
            print(f"    {name:32s} {ms:7.0f}")
    print(f"trace: {trace}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
