"""``nerfhub bench e2e``: nerfhub against the MobileNeRF baseline, end to end, in a real
browser over throttled networks (issue 7; paper §5, Figs. 14-19).

For every scene it starts ``nerfhub serve`` on the scene's store (log to a file) and Debian's
Chromium through Playwright (FACTS flags: headless WebGL2 through SwiftShader). Every load is
a fresh browser context (empty cache) whose network is throttled with the DevTools protocol
(``Network.emulateNetworkConditions``) and which opens the viewer at one dataset view
(``view=test:0``, the dataset camera's resolution) with the benchmark off. Per load it
records:

- **latency** and its parts: ``network_ms`` (Resource Timing: ``responseEnd`` of the last
  ``/assets`` blob minus the manifest request's ``startTime``), and the viewer's
  first-frame event: ``latency_ms`` (request to first rendered frame, the paper's latency)
  with ``parts`` ``{manifest_ms, download_ms, decode_ms, render_ms}``;
- **bytes** (the four blobs; and on the wire, where the MLP's JSON goes out gzip'd);
- **quality**: PSNR/SSIM of ``window.nerfhub.capture()`` against the highest-quality
  variant's frame in the same browser (``ref``), and against the dataset's ground-truth
  image where the catalog's provenance names a dataset folder that exists (``gt``);
- **smoothness**: the mean of the viewer's ``nerfhub:fps`` events over the 5 s after the
  first frame (on the sweep network's loads only, see below).

A load's numbers depend only on the variant fetched and the network, so for every
(network, repetition) each *distinct* variant the contexts negotiate is loaded once,
negotiated (the first context that picks it, checked against the manifest), and the
baseline once, pinned (``variant=baseline``), first on odd repetitions and last on even
ones; every context then reports the loads of its variant. Contexts: the paper's default
(0 dB, 30 fps) on every network; fps targets 15/30/45/60 (Fig. 17) and tolerances
0/0.5/1/2 dB (Fig. 18) on the headline network (``paper-equivalent`` when it is asked,
else the first). The 5 s fps window runs on that network's loads of variants a measured
class negotiated and of the baseline; a simulated class's fps is its LUT's, so loads only
simulated classes chose end at the first frame. A row on another network reports the fps
of the same variant (negotiated, or the pinned baseline) on the sweep network, and says so
(``fps_network``): the window starts at the first frame, after the last byte has arrived,
so the network does not enter it, and the other networks' loads end at the first frame
too.

Device classes: ``this-browser`` (this machine's Chromium, measured end to end; outside
``--quick`` the viewer's own smoothness benchmark runs first, at the view's resolution, so
that the server has its LUT) and
*simulated* classes from LUT files (``benchmarks/devices/*.json``: fps per width per scene
type, with their ``source``). A simulated class's LUT is posted to the server under its id
once (``POST /api/lut/ID``, within the server's 6 reports/min per client), contexts are
negotiated with ``device=ID``, and its first-frame render time and fps are taken from its
LUT (1/fps of the variant's width) in place of SwiftShader's; the rest of its latency is
measured in the browser.

Networks (bandwidth, RTT): 550 Mbps/10 ms and 220 Mbps/20 ms (the paper's Fig. 19), 50 Mbps/
40 ms and 10 Mbps/80 ms (typical home broadband and a slow mobile link), and
``paper-equivalent``: the bandwidth at which the scene's baseline bytes take 1.1 s (the
paper's baseline: 75.92 MB in 1.1 s at 550 Mbps), RTT 10 ms.

Writes ``OUT/e2e.json`` (every measurement, the summaries, the ``headline``, the targets
checked, where the headline's latency goes, the training figures), PNG plots in the style of
Figs. 14-19, 23 and 24 (``e2e_plots``) and ``OUT/e2e.md``. Never imported by the server.
"""

from __future__ import annotations

import argparse
import base64
import hashlib
import itertools
import json
import os
import platform
import secrets
import shlex
import socket
import statistics
import subprocess
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from nerfhub import __version__
from nerfhub.errors import InputError

CHROMIUM = Path("/usr/bin/chromium")
#: FACTS "Browsers on these machines": headless WebGL2 with float targets via SwiftShader
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--enable-unsafe-swiftshader",
    "--use-angle=swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
#: more arguments for the ``nerfhub serve`` the harness starts (none: the packaged viewer);
#: side-by-side tools set ``["--client-dir", DIR]`` to measure another viewer
SERVE_ARGS: list[str] = []
#: name → (Mbit/s, RTT ms); "paper-equivalent" is computed per scene
NETWORKS: dict[str, tuple[float, float]] = {
    "550": (550.0, 10.0),
    "220": (220.0, 20.0),
    "50": (50.0, 40.0),
    "10": (10.0, 80.0),
}
PAPER_BASELINE_S = 1.1
#: bandwidths within this ratio of each other are "as fast" in the Fig. 19 trend check
SAME_BANDWIDTH = 1.1
PAPER_EQUIVALENT_RTT_MS = 10.0
MEASURED_DEVICE = "this-browser"
FPS_WINDOW_MS = 5000.0
LOAD_TIMEOUT_MS = 180_000
#: how often (ms) the harness asks a page whether its first frame is in. Not Playwright's
#: default (``"raf"``: on every animation frame), which keeps the page's compositor drawing
#: a frame each vsync for as long as the load lasts: a 30-200 ms swap apiece in this
#: machine's software GPU (SwiftShader), CPU taken from the decoder the load is timing
#: (traced 2026-12-20, ``client/dev/trace_load.py``). The viewer stamps its own first-frame
#: time, so the interval only delays when the harness reads it.
POLL_MS = 50
#: The viewer's ``settle=`` (ms after the navigation began): its first request waits until
#: the page's own start-up is over: the paper's latency runs from "the time when a user
#: requests a scene" (paper §1), in a viewer that is up. Loaded at once, the request went
#: out 550-850 ms after the navigation, into the page's start-up (its module and Draco
#: decoder compiles, the GPU process's first frames, and the new tab's initial document
#: torn down 1 s after the commit: a 70 ms compositor stop on the main thread in
#: SwiftShader), which took 62-90 ms from the baseline's lego load and 76-162 ms from
#: nerfhub's (median time before the first frame at paper-equivalent, two runs of 6 loads
#: each: 1360 / 655 and 1376 / 622 ms loaded at once, 1298 / 493 and 1286 / 546 settled at
#: 1300 ms; 2026-12-21, ``benchmarks/bench_settle.py``). Costs ~0.5 s a load.
SETTLE_MS = 1300
#: Tried and dropped (2026-12-21): opening the next load's context and page (~0.6 s, ~1 s
#: after a fern load) during a load's settle, which would save that time on every load. It
#: was done by 790 ms (median) of the 1300, yet the new page's start-up reached into the
#: measured load: lego, paper-equivalent, 6 loads each side by side, median time before the
#: first frame nerfhub 689 ms with it against 479 alone, the baseline 1338 / 1325.
LUT_REPORTS_PER_MINUTE = 6
REPO = Path(__file__).resolve().parents[2]
DEFAULT_DEVICES_DIR = REPO / "benchmarks" / "devices"

#: records the viewer's events with their time, before any page script runs
RECORD_EVENTS = """
window.__nh = [];
for (const name of ['nerfhub:first-frame', 'nerfhub:fps', 'nerfhub:error']) {
  window.addEventListener(name, (e) =>
    window.__nh.push({name, t: performance.now(), detail: e.detail}));
}
"""
RESOURCE_TIMING = """
() => performance.getEntriesByType('resource').map((e) => ({
  name: e.name, startTime: e.startTime, responseEnd: e.responseEnd,
  transferSize: e.transferSize, encodedBodySize: e.encodedBodySize,
}))
"""
#: a load without an fps window reports back from its first frame's own task: the frame is
#: finished and still on the canvas, and ``capture()`` reads it before the viewer's post-load
#: stretch of continuous frames begins; a page ``evaluate`` would wait for a gap between
#: those frames (~220 ms each for lego's w48 in SwiftShader here), twice, ~0.4 s a load
FIRST_FRAME_REPORT = f"""
window.addEventListener('nerfhub:first-frame', () => {{
  window.nerfhub.capture().then((shot) => window.__nhReport({{
    events: window.__nh,
    timing: ({RESOURCE_TIMING.strip()})(),
    manifest: window.nerfhub.manifest,
    shot,
  }}), (e) => window.__nhReport({{events: window.__nh, error: String(e)}}));
}}, {{once: true}});
window.addEventListener('nerfhub:error', () => window.__nhReport({{events: window.__nh}}),
  {{once: true}});
"""
#: what a load reads back once its first frame (and fps window) is over
AFTER_LOAD = f"""
async () => ({{
  events: window.__nh,
  timing: ({RESOURCE_TIMING.strip()})(),
  manifest: window.nerfhub.manifest,
  shot: await window.nerfhub.capture(),
}})
"""


@dataclass(frozen=True)
class Context:
    name: str
    qtol: float
    fps: float
    groups: tuple[str, ...]


#: the context groups whose points report a measured class's fps: the headline's default
#: (Fig. 15) and the fps sweep (Fig. 17)
FPS_GROUPS = ("default", "fps")


def contexts(quick: bool) -> list[Context]:
    """The paper's default, the fps sweep (Fig. 17) and the tolerance sweep (Fig. 18)."""
    out = [Context("default", 0.0, 30.0, ("default", "fps", "tol"))]
    if quick:
        return [*out, Context("tol-2", 2.0, 30.0, ("tol",))]
    out += [Context(f"fps-{f}", 0.0, float(f), ("fps",)) for f in (15, 45, 60)]
    out += [Context(f"tol-{t:g}", t, 30.0, ("tol",)) for t in (0.5, 1.0, 2.0)]
    return out


@dataclass
class Device:
    id: str
    label: str
    simulated: bool
    source: str = "measured in this machine's Chromium (SwiftShader)"
    #: scene type → {width: fps}
    tables: dict[str, dict[int, float]] = field(default_factory=dict)

    def fps(self, scene_type: str, width: int) -> float:
        """The LUT's fps at ``width``; log-log interpolation between listed widths."""
        table = self.tables.get(scene_type)
        if not table:
            raise InputError(f"device {self.id}: no LUT for scene type {scene_type!r}")
        if width in table:
            return table[width]
        ws = sorted(table)
        lo = max([w for w in ws if w < width], default=ws[0])
        hi = min([w for w in ws if w > width], default=ws[-1])
        if lo == hi:
            lo, hi = (ws[-2], ws[-1]) if width > ws[-1] else (ws[0], ws[1])
        k = np.log(table[hi] / table[lo]) / np.log(hi / lo)
        return float(table[lo] * (width / lo) ** k)


def load_device(path: Path) -> Device:
    try:
        doc = json.loads(path.read_text())
        tables = {st: {int(w): float(f) for w, f in t.items()} for st, t in doc["fps"].items() if t}
        dev = Device(
            id=str(doc["id"]),
            label=str(doc.get("label", doc["id"])),
            simulated=True,
            source=str(doc["source"]),
            tables=tables,
        )
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise InputError(f"{path}: not a device LUT file ({exc})") from exc
    if any(len(t) < 2 for t in tables.values()):
        raise InputError(f"{path}: every scene type needs fps for at least two widths")
    return dev


# -- HTTP ---------------------------------------------------------------------------------
def get_json(url: str, headers: dict[str, str] | None = None) -> Any:
    req = urllib.request.Request(url, headers=headers or {})
    with urllib.request.urlopen(req, timeout=30) as resp:
        return json.load(resp)


class LUTPoster:
    """POSTs LUT reports, at most 6 a minute (the server's limit per client)."""

    def __init__(self) -> None:
        self.sent: list[float] = []

    def post(self, base: str, device: str, report: dict[str, Any]) -> Any:
        recent = [t for t in self.sent if time.monotonic() - t < 61.0]
        if len(recent) >= LUT_REPORTS_PER_MINUTE:
            time.sleep(61.0 - (time.monotonic() - recent[0]))
        self.sent.append(time.monotonic())
        req = urllib.request.Request(
            f"{base}/api/lut/{device}",
            data=json.dumps(report).encode(),
            headers={"Content-Type": "application/json"},
            method="POST",
        )
        try:
            with urllib.request.urlopen(req, timeout=30) as resp:
                return json.load(resp)
        except urllib.error.HTTPError as exc:
            raise InputError(f"LUT report for {device} refused: {exc.read()[:300]!r}") from exc


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def network_arg(text: str) -> tuple[float, float]:
    """An argparse type for a network: a name of ``NETWORKS`` or ``MBPS/RTT_MS``, e.g.
    ``10.05/10`` -> (Mbit/s, RTT ms) (the dev tools and benchmarks that load the viewer)."""
    if text in NETWORKS:
        return NETWORKS[text]
    try:
        mbps, rtt = (float(x) for x in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r}: a network is one of {', '.join(sorted(NETWORKS))} or MBPS/RTT_MS"
        ) from None
    if not (mbps > 0 and rtt >= 0):
        raise argparse.ArgumentTypeError(f"{text!r}: bandwidth must be > 0 and RTT >= 0")
    return mbps, rtt


@contextmanager
def serve(store: Path, log_path: Path) -> Iterator[str]:
    """``nerfhub serve --store STORE`` (and SERVE_ARGS) on a free port; yields its base URL."""
    port = _free_port()
    env = {**os.environ, "NERFHUB_ADMIN_TOKEN": secrets.token_hex(16)}
    cmd = [sys.executable, "-m", "nerfhub", "serve", "--store", str(store), "--port", str(port)]
    cmd += SERVE_ARGS
    with log_path.open("w") as log:
        proc = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT)
        base = f"http://127.0.0.1:{port}"
        try:
            for _ in range(600):
                try:
                    with urllib.request.urlopen(f"{base}/healthz", timeout=1):
                        break
                except OSError:
                    if proc.poll() is not None:
                        raise InputError(f"nerfhub serve exited; see {log_path}") from None
                    time.sleep(0.1)
            else:
                raise InputError(f"nerfhub serve did not answer in 60 s; see {log_path}")
            yield base
        finally:
            proc.terminate()
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


# -- one load -----------------------------------------------------------------------------
def _frame(shot: dict[str, Any]) -> np.ndarray:
    rgba = np.frombuffer(base64.b64decode(shot["rgba"]), np.uint8)
    img = rgba.reshape(int(shot["height"]), int(shot["width"]), 4)
    return img[..., :3].astype(np.float32) / 255.0


#: the viewer's own code (``/client/…``: modules, three.js, the Draco decoder), fetched once
APP_CODE: dict[str, tuple[int, dict[str, str], bytes]] = {}


def _serve_app_code(route: Any) -> None:
    """Fulfil ``/client/…`` from memory: only the scene crosses the throttled network
    (the fallback where Chromium lacks per-URL throttling, ``throttle``)."""
    url = str(route.request.url)
    if url not in APP_CODE:
        with urllib.request.urlopen(url, timeout=30) as resp:
            APP_CODE[url] = (resp.status, dict(resp.headers.items()), resp.read())
    status, headers, body = APP_CODE[url]
    route.fulfill(status=status, headers=headers, body=body)


def throttle(context: Any, page: Any, network: tuple[float, float]) -> None:
    """Throttle ``page`` to ``network`` (Mbit/s, RTT ms) through the DevTools protocol,
    all but the viewer's own code (``/client/…``): the latency under test starts at the
    scene's request, and the code's bytes would only slow the bench down.

    Chromium's per-URL rules (``Network.emulateNetworkConditionsByRule``, first match
    wins: ``/client/`` unthrottled, the rest throttled) let the server serve the code
    itself; without them the whole page is throttled and the code is fulfilled from
    memory by a Playwright route, which cost ~0.5 s a load (Python relays every module)."""
    from playwright.sync_api import Error as PlaywrightError

    mbps, rtt = network
    rate = mbps * 1e6 / 8.0  # bytes per second
    cdp = context.new_cdp_session(page)
    cdp.send("Network.enable")
    limited = {
        "offline": False,
        "latency": rtt,
        "downloadThroughput": rate,
        "uploadThroughput": rate,
    }
    free = {"offline": False, "latency": 0, "downloadThroughput": -1, "uploadThroughput": -1}
    try:
        cdp.send(
            "Network.emulateNetworkConditionsByRule",
            {
                "matchedNetworkConditions": [
                    {"urlPattern": "*://*:*/client/*", **free},
                    {"urlPattern": "", **limited},
                ]
            },
        )
    except PlaywrightError:  # an older Chromium: no per-URL rules
        cdp.send("Network.emulateNetworkConditions", limited)
        context.route("**/client/**", _serve_app_code)


def browser_load(
    browser: Any,
    base: str,
    query: str,
    network: tuple[float, float] | None,
    *,
    fps_window: bool = True,
) -> dict[str, Any]:
    """One fresh-context load of ``/?QUERY`` over ``network`` (Mbit/s, RTT ms)."""
    context = browser.new_context(viewport={"width": 1100, "height": 900})
    try:
        page = context.new_page()
        errors: list[str] = []
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: errors.append(str(e)))
        if network is not None:
            throttle(context, page, network)
        reported: list[dict[str, Any]] = []
        if fps_window:
            page.add_init_script(RECORD_EVENTS)
        else:
            page.expose_function("__nhReport", lambda report: reported.append(report))
            page.add_init_script(RECORD_EVENTS + FIRST_FRAME_REPORT)
        page.goto(f"{base}/?{query}", wait_until="commit", timeout=LOAD_TIMEOUT_MS)
        if fps_window:
            page.wait_for_function(
                "window.__nh && window.__nh.some(e => e.name === 'nerfhub:first-frame' || "
                "e.name === 'nerfhub:error')",
                timeout=LOAD_TIMEOUT_MS,
                polling=POLL_MS,
            )
            events = page.evaluate("window.__nh")
        else:
            deadline = time.monotonic() + LOAD_TIMEOUT_MS / 1000
            while not reported:  # the driver's timer: nothing runs in the page meanwhile
                if time.monotonic() > deadline:
                    raise InputError(f"/?{query}: no first frame in {LOAD_TIMEOUT_MS // 1000} s")
                page.wait_for_timeout(POLL_MS)
            events = reported[0]["events"]
            if "error" in reported[0]:
                raise InputError(f"/?{query}: capture failed: {reported[0]['error']}")
        failed = [e["detail"] for e in events if e["name"] == "nerfhub:error"]
        if failed:
            raise InputError(f"the viewer failed on /?{query}: {failed[0]}")
        first = next(e for e in events if e["name"] == "nerfhub:first-frame")
        t_first = float(first["t"])
        if fps_window:
            # the viewer renders continuously for 5 s after the first frame, an fps event a
            # second and a last one when the stretch ends; a page that never sends that one
            # (no second frame) is given up 30 s after the window
            end = t_first + FPS_WINDOW_MS
            page.wait_for_function(
                f"window.__nh.some(e => e.name === 'nerfhub:fps' && e.t >= {end - 50}) || "
                f"performance.now() >= {end + 30_000}",
                timeout=LOAD_TIMEOUT_MS,
                polling=200,
            )
        # one round trip: the page renders continuously after its first frame (up to
        # 250 ms a frame on lego in SwiftShader), and each evaluate waits for a gap
        # between frames (four calls were ~1.1 s of a lego load, 2026-12-17)
        after = page.evaluate(AFTER_LOAD) if fps_window else reported[0]
        timing, manifest, shot = after["timing"], after["manifest"], after["shot"]
        fps_values = [
            float(e["detail"]["fps"])
            for e in after["events"]
            if fps_window
            and e["name"] == "nerfhub:fps"
            and e["t"] <= t_first + FPS_WINDOW_MS + 1500
        ]
    finally:
        context.close()
    scene_path = f"/scenes/{manifest['scene']}" if "scene" in manifest else None
    starts = [
        e["startTime"]
        for e in timing
        if "/scenes/" in e["name"]
        and "/cameras" not in e["name"]
        and (scene_path is None or scene_path in e["name"])
    ]
    ends = [e["responseEnd"] for e in timing if "/assets/" in e["name"]]
    detail = first["detail"]
    return {
        "query": query,
        "variant": manifest["variant"]["id"],
        "width": int(manifest["variant"]["width"]),
        "rule": (manifest.get("decision") or {}).get("rule"),
        "bytes": int(detail["bytes"]),
        # what crossed the network for the blobs (JSON ones gzip'd: docs/serving.md)
        "wire_bytes": sum(int(e["encodedBodySize"]) for e in timing if "/assets/" in e["name"]),
        "latency_ms": float(detail["latency_ms"]),
        "parts": {k: float(v) for k, v in (detail.get("parts") or {}).items()},
        # per blob: when it arrived and was decoded (ms from the request), its bytes
        "blobs": detail.get("blobs") or {},
        "network_ms": (max(ends) - min(starts)) if starts and ends else None,
        "fps_events": fps_values,
        "fps": statistics.fmean(fps_values) if fps_values else None,
        "console_errors": errors,
        "frame": _frame(shot),
    }


# -- statistics -----------------------------------------------------------------------------
def summary(values: list[float | None] | list[float]) -> dict[str, float] | None:
    vals = [v for v in values if v is not None]
    if not vals:
        return None
    return {"median": statistics.median(vals), "min": min(vals), "max": max(vals), "n": len(vals)}


def med(s: dict[str, float] | None) -> float | None:
    return None if s is None else s["median"]


# -- one scene --------------------------------------------------------------------------------
@dataclass
class SceneRun:
    name: str
    store: Path
    catalog: dict[str, Any]
    networks: dict[str, tuple[float, float]]
    devices: list[Device]
    contexts: list[Context]
    reps: int
    loads: list[dict[str, Any]] = field(default_factory=list)
    negotiation: dict[str, Any] = field(default_factory=dict)
    reference: dict[str, Any] = field(default_factory=dict)
    gt: np.ndarray | None = None
    gt_source: str | None = None
    benchmark: dict[str, Any] | None = None
    training: dict[str, Any] | None = None

    @property
    def headline_net(self) -> str:
        """The network of the headline and of the paper's targets."""
        return (
            "paper-equivalent" if "paper-equivalent" in self.networks else next(iter(self.networks))
        )

    @property
    def sweep_net(self) -> str:
        """The network the fps and tolerance sweeps (Figs. 17, 18) run on."""
        return self.headline_net

    def measured_fps_needed(self, variant: str) -> bool:
        """Whether a load of ``variant`` on the sweep network needs its 5 s fps window: a
        measured device class negotiated it in a context whose fps is reported (or it is the
        baseline); simulated classes take fps from their LUT. The tolerance sweep reports
        none (Fig. 18 is latency, quality and size: the paper notes that the tolerance does
        not change the rendering speed), so a variant only it chose loads without the window
        (~5 s a load). Loads on the other networks never need it (``points`` reuses the
        sweep network's fps)."""
        if variant == "baseline":
            return True
        return any(
            not dev.simulated
            and any(g in FPS_GROUPS for g in ctx.groups)
            and self.negotiation[f"{dev.id}/{ctx.name}"]["variant"] == variant
            for dev in self.devices
            for ctx in self.contexts
        )


def ground_truth(catalog: dict[str, Any], view: tuple[str, int]) -> tuple[Any, str | None]:
    """The dataset image of ``view`` at the catalog camera's size, if the dataset is here."""
    dataset = (catalog.get("provenance") or {}).get("dataset")
    cam = next(
        (c for c in catalog["cameras"] if c["split"] == view[0] and int(c["index"]) == view[1]),
        None,
    )
    if not dataset or cam is None:
        return None, None
    # a relative dataset path is the build's (`nerfhub build ../shared/...` from the repo)
    roots = [Path(dataset)] + ([] if Path(dataset).is_absolute() else [REPO / dataset])
    path = next((r / cam["image"] for r in roots if (r / cam["image"]).exists()), None)
    if path is None:
        return None, None
    from nerfhub.offline.data.images import read_composited, read_image_size

    w, h = read_image_size(path)
    factor = w // int(cam["width"])
    if factor < 1 or w != factor * int(cam["width"]) or h != factor * int(cam["height"]):
        return None, None
    rgb, _ = read_composited(path, factor)
    return rgb, str(path)


def benchmark_here(browser: Any, base: str, run: SceneRun, log: Any) -> dict[str, Any] | None:
    """The viewer's own smoothness benchmark for this browser (``bench=on``) at the view's
    resolution; it posts the LUT the server then negotiates ``this-browser`` with."""
    w, h = (int(x) for x in run.catalog["scene"]["resolution"])
    context = browser.new_context()
    try:
        page = context.new_page()
        page.add_init_script(
            RECORD_EVENTS.replace("'nerfhub:error'", "'nerfhub:error', 'nerfhub:benchmark'")
        )
        page.goto(
            f"{base}/?scene={run.name}&device={MEASURED_DEVICE}&view=test:0&bench=on"
            f"&benchsize={w}x{h}",
            wait_until="commit",
            timeout=LOAD_TIMEOUT_MS,
        )
        page.wait_for_function(
            "window.__nh && window.__nh.some(e => e.name === 'nerfhub:benchmark' || "
            "e.name === 'nerfhub:error')",
            timeout=LOAD_TIMEOUT_MS * 2,
            polling=POLL_MS,  # the benchmark's frames are timed too
        )
        events = page.evaluate("window.__nh")
    finally:
        context.close()
    done = [e["detail"] for e in events if e["name"] == "nerfhub:benchmark"]
    if not done:
        log(f"  benchmark of {MEASURED_DEVICE} failed: {events}")
        return None
    detail: dict[str, Any] = done[0]
    log(f"  {MEASURED_DEVICE} benchmark at {w}x{h}: {detail['report']['fps']} ({detail['status']})")
    return detail


def run_scene(
    run: SceneRun, base: str, browser: Any, poster: LUTPoster, log: Any, *, bench_here: bool
) -> None:
    from nerfhub.offline.render.metrics import psnr, ssim

    scene_type = run.catalog["scene"]["type"]
    widths = [int(w) for w in run.catalog["widths"]]
    if bench_here:
        run.benchmark = benchmark_here(browser, base, run, log)
    # simulated devices: their LUT, for every width of the scene, posted once
    for dev in run.devices:
        if dev.simulated:
            fps = {str(w): round(dev.fps(scene_type, w), 3) for w in widths}
            report = {
                "scene_type": scene_type,
                "fps": fps,
                "duration_s": 10,
                "canvas": [800, 800],
                "user_agent": f"simulated ({dev.source[:80]})",
            }
            resp = poster.post(base, dev.id, report)
            if not resp.get("accepted", False):
                log(f"  LUT for {dev.id} not accepted: {resp}")
    # negotiation of every (device, context), as the viewer asks it (same headers)
    for dev in run.devices:
        for ctx in run.contexts:
            m = get_json(
                f"{base}/scenes/{run.name}",
                {
                    "NeRF-Device-Class": dev.id,
                    "NeRF-Quality-Tolerance": f"{ctx.qtol:g}",
                    "NeRF-FPS-Target": f"{ctx.fps:g}",
                },
            )
            run.negotiation[f"{dev.id}/{ctx.name}"] = {
                "variant": m["variant"]["id"],
                "width": int(m["variant"]["width"]),
                "size_bytes": int(m["variant"]["size_bytes"]),
                "rule": m["decision"].get("rule"),
                "critical_width": m["decision"].get("critical_width"),
                "meets_fps": m["decision"].get("meets_fps"),
            }
    view = ("test", 0)
    view_q = f"view={view[0]}:{view[1]}&bench=off&settle={SETTLE_MS}"
    best = max(
        (v for vs in run.catalog["variants"].values() for v in vs), key=lambda v: v["psnr_db"]
    )
    log(f"  reference frame: variant {best['id']} ({best['psnr_db']:.2f} dB)")
    ref = browser_load(
        browser, base, f"scene={run.name}&variant={best['id']}&{view_q}", None, fps_window=False
    )
    ref_frame = ref.pop("frame")
    run.reference = {"variant": best["id"], "psnr_db": best["psnr_db"], "view": list(view)}
    run.gt, run.gt_source = ground_truth(run.catalog, view)
    if run.gt is not None and run.gt.shape != ref_frame.shape:
        log(f"  ground truth {run.gt.shape} differs from the frame {ref_frame.shape}: skipped")
        run.gt, run.gt_source = None, None

    # a variant renders the same pixels on every load (its five repetitions, every
    # network): each distinct frame is scored once (SSIM ~0.13 s a frame of lego or fern)
    scores: dict[bytes, dict[str, float]] = {}

    def score(load: dict[str, Any]) -> None:
        frame = load.pop("frame")
        key = hashlib.sha256(frame.tobytes()).digest()
        if key not in scores:
            got = {"psnr_ref_db": psnr(frame, ref_frame), "ssim_ref": ssim(frame, ref_frame)}
            if run.gt is not None:
                got.update(psnr_gt_db=psnr(frame, run.gt), ssim_gt=ssim(frame, run.gt))
            scores[key] = got
        load.update(scores[key])

    # which contexts to load on which network: the default everywhere, the sweeps on one
    for net, cond in run.networks.items():
        ctxs = [c for c in run.contexts if c.name == "default" or net == run.sweep_net]
        for rep in range(run.reps):
            todo: dict[str, str] = {}  # variant → the query of the first context choosing it
            for dev in run.devices:
                for ctx in ctxs:
                    vid = run.negotiation[f"{dev.id}/{ctx.name}"]["variant"]
                    todo.setdefault(
                        vid,
                        f"scene={run.name}&qtol={ctx.qtol:g}&fps={ctx.fps:g}"
                        f"&device={dev.id}&{view_q}",
                    )
            jobs = [*todo.items(), ("baseline", f"scene={run.name}&{view_q}&variant=baseline")]
            if rep % 2:
                # odd repetitions load the baseline first: neither side always follows the
                # other (no effect of the load before was measured, 2026-12-20; cheap insurance)
                jobs = [jobs[-1], *jobs[:-1]]
            for vid, query in jobs:
                t = time.monotonic()
                # the fps window starts at the first frame, after the last byte: the network
                # does not enter it, so it runs on the sweep network only (``points`` reuses it)
                window = net == run.sweep_net and run.measured_fps_needed(vid)
                load = browser_load(browser, base, query, cond, fps_window=window)
                score(load)
                if vid != "baseline" and load["variant"] != vid:
                    raise InputError(
                        f"{query}: the viewer negotiated {load['variant']}, the server said {vid}"
                    )
                load.update(
                    network=net, rep=rep, kind="pinned" if vid == "baseline" else "negotiated"
                )
                run.loads.append(load)
                log(
                    f"  {net:>16} rep {rep} {load['variant']:>36}: {load['latency_ms']:8.0f} ms "
                    f"{load['bytes']:>9} B {load['psnr_ref_db']:6.2f} dB "
                    f"{(load['fps'] or 0):6.2f} fps ({time.monotonic() - t:.0f} s)",
                )


def device_latency(load: dict[str, Any], dev: Device, scene_type: str) -> dict[str, Any]:
    """A load as ``dev`` sees it: simulated classes take their LUT's render time and fps."""
    out = {
        "latency_ms": load["latency_ms"],
        "fps": load["fps"],
        "render_ms": load["parts"].get("render_ms"),
    }
    if dev.simulated:
        fps = dev.fps(scene_type, load["width"])
        render = 1000.0 / fps
        out["latency_ms"] = load["latency_ms"] - (load["parts"].get("render_ms") or 0.0) + render
        out["render_ms"] = render
        out["fps"] = fps
    return out


def points(run: SceneRun) -> list[dict[str, Any]]:
    """Every (device, context, network): negotiated vs baseline, medians with min-max.

    A measured class's fps on a network whose loads carry none (the 5 s window runs on the
    sweep network only) is that of the same variant's loads on the sweep network (the
    negotiated variant's for ``nerfhub``, the pinned baseline's for ``baseline``); the row's
    ``fps_network`` names the network its fps was measured on (``None`` for a simulated
    class, whose fps is its LUT's)."""
    scene_type = run.catalog["scene"]["type"]

    def loads_of(net: str, variant: str | None) -> list[dict[str, Any]]:
        """The negotiated loads of ``variant`` on ``net``, or its pinned ones (``None``)."""
        return [
            ld
            for ld in run.loads
            if ld["network"] == net
            and (
                ld["kind"] == "pinned"
                if variant is None
                else ld["kind"] == "negotiated" and ld["variant"] == variant
            )
        ]

    out = []
    for dev in run.devices:
        for ctx in run.contexts:
            neg = run.negotiation[f"{dev.id}/{ctx.name}"]
            for net in run.networks:
                if ctx.name != "default" and net != run.sweep_net:
                    continue
                mine, base = loads_of(net, neg["variant"]), loads_of(net, None)
                fps_net: str | None = None
                fps_mine, fps_base = mine, base
                if not dev.simulated:
                    fps_net = net
                    measured = any(ld["fps"] is not None for ld in (*mine, *base))
                    if not measured and net != run.sweep_net:
                        fps_net = run.sweep_net
                        fps_mine = loads_of(fps_net, neg["variant"])
                        fps_base = loads_of(fps_net, None)
                row: dict[str, Any] = {
                    "device": dev.id,
                    "simulated": dev.simulated,
                    "context": ctx.name,
                    "qtol": ctx.qtol,
                    "fps_target": ctx.fps,
                    "groups": list(ctx.groups),
                    "network": net,
                    "variant": neg["variant"],
                    "width": neg["width"],
                    "rule": neg["rule"],
                    "fps_network": fps_net,
                }
                for tag, loads, fps_loads in (
                    ("nerfhub", mine, fps_mine),
                    ("baseline", base, fps_base),
                ):
                    seen = [device_latency(ld, dev, scene_type) for ld in loads]
                    fps_seen = [device_latency(ld, dev, scene_type) for ld in fps_loads]
                    row[tag] = {
                        "latency_ms": summary([s["latency_ms"] for s in seen]),
                        "network_ms": summary([ld["network_ms"] for ld in loads]),
                        "manifest_ms": summary([ld["parts"].get("manifest_ms") for ld in loads]),
                        "download_ms": summary([ld["parts"].get("download_ms") for ld in loads]),
                        "decode_ms": summary([ld["parts"].get("decode_ms") for ld in loads]),
                        "render_ms": summary([s["render_ms"] for s in seen]),
                        "bytes": summary([ld["bytes"] for ld in loads]),
                        "wire_bytes": summary([ld.get("wire_bytes") for ld in loads]),
                        "fps": summary([s["fps"] for s in fps_seen]),
                        "psnr_ref_db": summary([ld["psnr_ref_db"] for ld in loads]),
                        "ssim_ref": summary([ld["ssim_ref"] for ld in loads]),
                        "psnr_gt_db": summary([ld.get("psnr_gt_db") for ld in loads]),
                        "ssim_gt": summary([ld.get("ssim_gt") for ld in loads]),
                    }
                ln, lb = med(row["nerfhub"]["latency_ms"]), med(row["baseline"]["latency_ms"])
                row["latency_reduction"] = None if not (ln and lb) else 1.0 - ln / lb
                out.append(row)
    return out


def headline(run: SceneRun, rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The paper's default context on the device class that affords the widest MLP: the
    widest critical width that meets the fps target (a class where no width meets it, which
    falls back to its fastest, affords none and ranks below), the measured class on a tie."""

    def affords(d: Device) -> tuple[bool, int, bool]:
        n = run.negotiation[f"{d.id}/default"]
        return (n.get("meets_fps") is True, int(n["width"]), not d.simulated)

    widest = max(run.devices, key=affords)
    out = {}
    for net in run.networks:
        row = next(
            r
            for r in rows
            if r["device"] == widest.id and r["context"] == "default" and r["network"] == net
        )
        n, b = row["nerfhub"], row["baseline"]
        gt = med(n["psnr_gt_db"]) is not None and med(b["psnr_gt_db"]) is not None
        pkey, skey = ("psnr_gt_db", "ssim_gt") if gt else ("psnr_ref_db", "ssim_ref")
        qn, qb = med(n[pkey]), med(b[pkey])
        sn, sb = med(n[skey]), med(b[skey])
        bn, bb = med(n["bytes"]), med(b["bytes"])
        out[net] = {
            "latency_reduction": row["latency_reduction"],
            "psnr_drop_db": None if qn is None or qb is None else qb - qn,
            "ssim_drop": None if sn is None or sb is None else sb - sn,
            "psnr_basis": "ground truth" if gt else f"frame of {run.reference['variant']}",
            "fps": med(n["fps"]),
            "baseline_fps": med(b["fps"]),
            "fps_network": row["fps_network"],
            "device": widest.id + (" (simulated)" if widest.simulated else ""),
            "variant": row["variant"],
            "width": row["width"],
            "latency_ms": med(n["latency_ms"]),
            "baseline_latency_ms": med(b["latency_ms"]),
            "bytes": bn,
            "baseline_bytes": bb,
            "wire_bytes": med(n.get("wire_bytes")),
            "baseline_wire_bytes": med(b.get("wire_bytes")),
            "size_reduction": None if not (bn and bb) else 1.0 - bn / bb,
            "network": {"mbps": run.networks[net][0], "rtt_ms": run.networks[net][1]},
        }
    return out


#: the paper's latency reductions at 0 dB / 30 fps (§5.1, Fig. 14): 56-66 % on synthetic
#: scenes, 26-55 % on realistic (forward-facing) ones; issue 7 asks for the low ends
REDUCTION_TARGETS = {"synthetic": 0.56, "forward": 0.26}
PSNR_DROP_MAX_DB = 1.0
SSIM_DROP_MAX = 0.02
#: a trend step counts as kept when the next median is within this fraction of the last
#: (two contexts that negotiate the same variant load the same bytes: only noise differs)
TREND_SLACK = 0.05


def _monotone(values: list[float | None], rising: bool) -> bool:
    vals = [v for v in values if v is not None]
    pairs = list(itertools.pairwise(vals))
    if rising:
        return all(b >= a * (1.0 - TREND_SLACK) for a, b in pairs)
    return all(b <= a * (1.0 + TREND_SLACK) for a, b in pairs)


def _pct(x: float | None) -> str:
    return "–" if x is None else f"{100 * x:.1f} %"


def targets(
    run: SceneRun, rows: list[dict[str, Any]], head: dict[str, Any], where: dict[str, Any]
) -> list[dict[str, Any]]:
    """Issue 7's targets for one scene, each ``{check, target, measured, ok}`` (and
    ``why`` for a missed latency reduction, from ``analysis``'s ``where``)."""
    scene_type = run.catalog["scene"]["type"]
    h = head[run.headline_net]
    out: list[dict[str, Any]] = []

    def add(check: str, target: str, measured: str, ok: bool | None, why: str = "") -> None:
        out.append({"check": check, "target": target, "measured": measured, "ok": ok, "why": why})

    goal = REDUCTION_TARGETS.get(scene_type)
    red = h["latency_reduction"]
    why = ""
    if goal is not None and red is not None and red < goal:
        n, b = where["parts"]["nerfhub"], where["parts"]["baseline"]
        shared = sum((b[k] or 0.0) for k in ("manifest_ms", "decode_ms", "render_ms"))
        why = (
            f"missed by {100 * (goal - red):.1f} points: the bytes are "
            f"{_pct(h['size_reduction'])} smaller and the download was "
            f"{_pct(where['baseline_download_share'])} of the baseline's latency, so the "
            f"smaller download alone allows {_pct(where['download_bound'])}; the other parts "
            f"(manifest, decode, first frame: {shared:.0f} ms for the baseline, "
            f"{sum((n[k] or 0.0) for k in ('manifest_ms', 'decode_ms', 'render_ms')):.0f} ms "
            "for nerfhub) do not shrink with the bytes"
        )
    add(
        f"latency reduction at {run.headline_net} ({h['device']})",
        f">= {_pct(goal)}" if goal is not None else "reported",
        _pct(red),
        None if goal is None or red is None else red >= goal,
        why,
    )
    bw = sorted((n for n in run.networks), key=lambda n: -run.networks[n][0])
    reds = [head[n]["latency_reduction"] for n in bw]
    # Fig. 19 varies the bandwidth: each network is compared with every one at least
    # SAME_BANDWIDTH slower; two about as fast (lego's paper-equivalent 10.02 Mbit/s at
    # 10 ms and the 10 Mbit/s network at 80 ms) are not ordered: a longer round trip adds
    # the same time to both loads, which lowers the reduction, whatever the bandwidth
    slower = [
        (a, b)
        for a, b in itertools.combinations(bw, 2)
        if run.networks[a][0] >= SAME_BANDWIDTH * run.networks[b][0]
    ]
    broken = [
        (a, b)
        for a, b in slower
        if head[a]["latency_reduction"] is None
        or head[b]["latency_reduction"] is None
        or head[b]["latency_reduction"] < head[a]["latency_reduction"] - 0.01
    ]
    add(
        "reduction grows as the network slows (Fig. 19)",
        "non-decreasing from the fastest network to the slowest (networks within "
        f"{SAME_BANDWIDTH - 1:.0%} of each other's bandwidth not ordered)",
        ", ".join(f"{n}: {_pct(r)}" for n, r in zip(bw, reds, strict=True)),
        None if not slower else not broken,
        "; ".join(f"{b} below {a}" for a, b in broken),
    )
    drop = h["psnr_drop_db"]
    add(
        f"PSNR drop vs the baseline ({h['psnr_basis']})",
        f"<= {PSNR_DROP_MAX_DB:g} dB",
        "–" if drop is None else f"{drop:.2f} dB",
        None if drop is None else drop <= PSNR_DROP_MAX_DB,
    )
    sdrop = h["ssim_drop"]
    add(
        f"SSIM drop vs the baseline ({h['psnr_basis']})",
        f"<= {SSIM_DROP_MAX:g}",
        "–" if sdrop is None else f"{sdrop:.4f}",
        None if sdrop is None else sdrop <= SSIM_DROP_MAX,
    )
    for dev in run.devices:
        row = next(
            r
            for r in rows
            if r["device"] == dev.id
            and r["context"] == "default"
            and r["network"] == run.headline_net
        )
        f, fb = med(row["nerfhub"]["fps"]), med(row["baseline"]["fps"])
        tag = dev.id + (" (simulated: LUT)" if dev.simulated else "")
        add(
            f"fps at 30 fps target, {tag}",
            ">= 30, or >= the baseline's where no width reaches 30",
            "–" if f is None else f"{f:.1f} (baseline {fb:.1f})" if fb is not None else f"{f:.1f}",
            None if f is None else (f >= 30.0 or (fb is not None and f >= fb * 0.95)),
        )
    for group, key, rising, fig in (
        ("fps", "fps_target", True, "17"),
        ("tol", "qtol", False, "18"),
    ):
        for dev in run.devices:
            rs = sorted(
                (
                    r
                    for r in rows
                    if r["device"] == dev.id
                    and group in r["groups"]
                    and r["network"] == run.sweep_net
                ),
                key=lambda r: r[key],
            )
            if len(rs) < 2:
                continue
            lat = [med(r["nerfhub"]["latency_ms"]) for r in rs]
            trend = "rises with the fps target" if rising else "falls with the tolerance"
            shape = "non-decreasing" if rising else "non-increasing"
            seq = []
            for r, v in zip(rs, lat, strict=True):
                ms = "–" if v is None else f"{v:.0f} ms"
                seq.append(f"{r[key]:g}: {ms} ({r['variant'].split('-')[0]})")
            add(
                f"Fig. {fig}: latency {trend}, {dev.id}",
                f"{shape} (±{100 * TREND_SLACK:.0f} % noise)",
                ", ".join(seq),
                _monotone(lat, rising),
            )
    return out


def analysis(head: dict[str, Any], rows: list[dict[str, Any]], run: SceneRun) -> dict[str, Any]:
    """Where the headline's latency goes: the parts of both loads, and the reduction the
    bytes alone would allow if download were all of the latency."""
    h = head[run.headline_net]
    dev = h["device"].split(" ")[0]
    row = next(
        r
        for r in rows
        if r["device"] == dev and r["context"] == "default" and r["network"] == run.headline_net
    )
    parts = {
        tag: {k: med(row[tag][k]) for k in ("manifest_ms", "download_ms", "decode_ms", "render_ms")}
        for tag in ("nerfhub", "baseline")
    }
    lb = h["baseline_latency_ms"] or 0.0
    dl = parts["baseline"]["download_ms"] or 0.0
    return {
        "parts": parts,
        "baseline_download_share": None if not lb else dl / lb,
        "size_reduction": h["size_reduction"],
        # the reduction if every part but the download stayed the baseline's
        "download_bound": None
        if not lb or h["size_reduction"] is None
        else dl * h["size_reduction"] / lb,
    }


def _fmt(s: dict[str, float] | None, digits: int = 0, scale: float = 1.0) -> str:
    if s is None:
        return "–"
    m, lo, hi = (s[k] * scale for k in ("median", "min", "max"))
    if s["n"] == 1 or abs(hi - lo) < 10 ** (-digits):
        return f"{m:.{digits}f}"
    return f"{m:.{digits}f} [{lo:.{digits}f}–{hi:.{digits}f}]"


def report_md(doc: dict[str, Any]) -> str:
    lines = [
        "# End-to-end: nerfhub vs the MobileNeRF baseline in a browser (issue 7)",
        "",
        f"Generated {doc['generated']} by `{doc['command']}`.",
        "",
        "## Machine and versions",
        "",
    ]
    lines += [f"- {k}: {v}" for k, v in doc["machine"].items()]
    # the fps window runs on the sweep network's loads only (one network: every load)
    sweeps = " / ".join(sorted({f"`{s['sweep_network']}`" for s in doc["scenes"]}))
    several = len(doc["networks"]) > 1
    fps_where = f"the {sweeps} network's loads" if several else "every load"
    fps_reuse = (
        ", and reused for the same variant on the other networks: the window starts after "
        "the last byte, so the network does not enter it"
        if several
        else ""
    )
    lines += [
        "",
        "## Method",
        "",
        "Every load is a fresh Chromium context (empty cache) throttled through the DevTools "
        "protocol (`Network.emulateNetworkConditionsByRule`), opening the viewer at the "
        "dataset view `test:0` (benchmark off). The viewer sends its first request "
        f"{SETTLE_MS} ms after the navigation began (`settle={SETTLE_MS}`), once its own "
        "start-up is over (its code compiled, the new tab's initial document torn down), so "
        "that the latency runs from a user's request of a scene in a viewer that is up "
        "(paper §1). Latency = the "
        "viewer's request-to-first-rendered-frame (`nerfhub:first-frame`); network = "
        "Resource Timing "
        "(last blob's `responseEnd` minus the manifest's `startTime`). Quality = PSNR/SSIM of"
        " the captured frame against the highest-quality variant's frame in the same browser "
        "(`ref`) and against the dataset image where the dataset is present (`gt`). fps = "
        f"mean of `nerfhub:fps` over 5 s after the first frame, measured on {fps_where} of a "
        "variant this browser's class negotiated in the default context or the fps sweep and "
        "of the baseline (a simulated class's fps is its LUT's, and the tolerance sweep "
        "reports no fps, so loads only simulated classes or the tolerance sweep chose skip "
        f"the 5 s){fps_reuse}. Each "
        "distinct variant is loaded once per (network, repetition) and shared by the contexts"
        " that negotiate it; the fps and tolerance sweeps run on the headline network; the "
        "baseline is pinned (`variant=baseline`) and loaded last on even repetitions, first "
        "on odd ones. Medians with [min–max] over the "
        "repetitions. A simulated device's render time and fps come from its LUT, whose rates"
        " are at the canvas its file names (the paper's 800×800 / 1008×756), while this "
        "browser renders the dataset view at the store's resolution. The viewer's own code "
        "(`/client/…`: its modules, three.js, the Draco decoder) is exempt from the throttle,"
        " as a returning visitor's cache would have it: only the scene (`/scenes`, `/assets`)"
        " crosses the throttled network, and no context has any of it cached.",
        "",
        "Networks (Mbit/s, RTT): "
        + ", ".join(f"{n} ({c[0]:.3g}, {c[1]:g} ms)" for n, c in doc["networks"].items())
        + ". `paper-equivalent`: the bandwidth at which the baseline's bytes take 1.1 s.",
        "",
        "Device classes:",
        "",
    ]
    for d in doc["devices"]:
        tag = (
            "*simulated*: first-frame render time and fps from its LUT"
            if d["simulated"]
            else "measured"
        )
        lines.append(f"- `{d['id']}` ({tag}) — {d['source']}")
    lines += ["", "## Headline (0 dB, 30 fps)", ""]
    lines += [
        "The paper's default context on the device class that affords the widest MLP (the "
        "widest critical width that meets the fps target; a class where no width meets it "
        "affords none). PSNR/SSIM drops are the baseline's minus nerfhub's, against ground "
        "truth where the dataset view is there (else against the reference frame).",
        "",
        "| scene | network | device | variant | latency ms (baseline) | latency reduction "
        "| bytes (baseline) | on the wire (baseline) | PSNR drop (dB) | SSIM drop | basis "
        "| fps | baseline fps |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]

    def num(x: float | None, fmt: str) -> str:
        return "–" if x is None else format(x, fmt)

    for scene, nets in doc["headline"].items():
        for net, h in nets.items():
            lines.append(
                f"| {scene} | {net} ({h['network']['mbps']:.3g} Mbit/s) | {h['device']} "
                f"| {h['variant']} | {num(h['latency_ms'], '.0f')} "
                f"({num(h['baseline_latency_ms'], '.0f')}) | {_pct(h['latency_reduction'])} "
                f"| {num(h['bytes'], ',.0f')} ({num(h['baseline_bytes'], ',.0f')}) "
                f"| {num(h.get('wire_bytes'), ',.0f')} "
                f"({num(h.get('baseline_wire_bytes'), ',.0f')}) "
                f"| {num(h['psnr_drop_db'], '.2f')} | {num(h['ssim_drop'], '.4f')} "
                f"| {h['psnr_basis']} | {num(h['fps'], '.1f')} | {num(h['baseline_fps'], '.1f')} |"
            )
    lines += ["", "## Targets", ""]
    lines += [
        "Measured side by side in this run. ✓ met, ✗ missed, – no target or not measurable.",
        "",
        "| scene | check | target | measured | |",
        "|---|---|---|---|---|",
    ]
    for scene in doc["scenes"]:
        for t in scene["targets"]:
            mark = "–" if t["ok"] is None else ("✓" if t["ok"] else "✗")
            lines.append(
                f"| {scene['name']} | {t['check']} | {t['target']} | {t['measured']} | {mark} |"
            )
    misses = [
        (scene["name"], t) for scene in doc["scenes"] for t in scene["targets"] if t.get("why")
    ]
    if misses:
        lines.append("")
        lines += [f"- **{name}**, {t['check']}: {t['why']}." for name, t in misses]
    lines += ["", "### Where the headline's latency goes", ""]
    lines += [
        "Medians of the parts (ms) of the headline loads: manifest (request to manifest), "
        "download (manifest to last blob), decode (PNG + Draco + MLP), first frame (a "
        "simulated device's from its LUT). *download bound*: the reduction the smaller "
        "bytes would give if download were the only part that changed.",
        "",
        "| scene | load | manifest | download | decode | first frame | baseline download "
        "share | size reduction | download bound |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for scene in doc["scenes"]:
        a = scene["analysis"]
        for tag in ("nerfhub", "baseline"):
            p = a["parts"][tag]
            extra = (
                f"{_pct(a['baseline_download_share'])} | {_pct(a['size_reduction'])} | "
                f"{_pct(a['download_bound'])}"
                if tag == "nerfhub"
                else " | | "
            )
            lines.append(
                f"| {scene['name']} | {tag} | {num(p['manifest_ms'], '.0f')} "
                f"| {num(p['download_ms'], '.0f')} | {num(p['decode_ms'], '.0f')} "
                f"| {num(p['render_ms'], '.1f')} | {extra} |"
            )
    tr = [s for s in doc["scenes"] if s.get("training")]
    if tr:
        lines += ["", "## Training figures (Figs. 23, 24)", ""]
        lines += [
            "From each store's own training (`work/NAME/train`): test-view PSNR vs ground "
            "truth per width of the progressive model next to the width-16 baseline "
            "(Fig. 23), and the d-bit atlas with and without selected MLP fine-tuning "
            "(Fig. 24, reference renderer).",
            "",
        ]
        for s in tr:
            f23, f24 = s["training"]["fig23"], s["training"].get("fig24")
            ws = sorted(f23["model"], key=int)
            cells = " | ".join(f"w{w} {f23['model'][w]:.2f}" for w in ws)
            lines.append(
                f"- {s['name']} (Fig. 23, {f23['views']} views): {cells} | baseline "
                f"{num(f23['baseline'], '.2f')} dB"
            )
            if f24:
                gains = ", ".join(
                    f"w{k.split(':')[0]} {k.split(':')[1]} bit {v['plain_db']:.2f}→"
                    f"{v['tuned_db']:.2f} dB ({v['gain_db']:+.2f})"
                    for k, v in sorted(f24["cells"].items())
                )
                lines.append(f"- {s['name']} (Fig. 24, {f24['views']} views): {gains}")
    for scene in doc["scenes"]:
        lines += ["", f"## {scene['name']}", ""]
        lines.append(
            f"Store `{scene['store']}`, reference frame: `{scene['reference']['variant']}`; "
            f"ground truth: {scene['ground_truth'] or 'not available (skipped)'}; baseline "
            f"{scene['baseline_bytes']} B."
        )
        lines += [
            "",
            "| device | context | network | variant | bytes | latency ms | baseline ms "
            "| reduction | network ms | decode ms | render ms | PSNR ref | base PSNR ref "
            "| PSNR gt | base PSNR gt | SSIM ref | fps | base fps |",
            "|" + "---|" * 18,
        ]
        for r in scene["points"]:
            n, b = r["nerfhub"], r["baseline"]
            red = "–" if r["latency_reduction"] is None else f"{100 * r['latency_reduction']:.1f} %"
            dev = r["device"] + (" (sim.)" if r["simulated"] else "")
            lines.append(
                f"| {dev} | {r['context']} | {r['network']} | {r['variant']} | "
                f"{_fmt(n['bytes'])} | {_fmt(n['latency_ms'])} | {_fmt(b['latency_ms'])} | {red} | "
                f"{_fmt(n['network_ms'])} | {_fmt(n['decode_ms'])} | {_fmt(n['render_ms'], 1)} | "
                f"{_fmt(n['psnr_ref_db'], 2)} | {_fmt(b['psnr_ref_db'], 2)} | "
                f"{_fmt(n['psnr_gt_db'], 2)} | {_fmt(b['psnr_gt_db'], 2)} | "
                f"{_fmt(n['ssim_ref'], 3)} | {_fmt(n['fps'], 1)} | {_fmt(b['fps'], 1)} |"
            )
        lines.append("")
        lines += [f"![{p}]({p})" for p in scene["plots"]]
    lines.append("")
    return "\n".join(lines)


def machine(browser_version: str) -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    def v(pkg: str) -> str:
        try:
            return version(pkg)
        except PackageNotFoundError:
            return "?"

    return {
        "platform": platform.platform(),
        "cpus": str(os.cpu_count()),
        "python": platform.python_version(),
        "nerfhub": __version__,
        "chromium": browser_version,
        "playwright": v("playwright"),
        "numpy": v("numpy"),
        "matplotlib": v("matplotlib"),
    }


def scene_training(run: SceneRun, *, quick: bool, log: Any) -> dict[str, Any] | None:
    """Figs. 23/24 of the store's own training (``work/NAME/train``), when it is there;
    ``--quick`` skips Fig. 24's renders."""
    from nerfhub.offline.evaluate.training_figures import figures
    from nerfhub.offline.publish.build import scene_work

    train_dir = scene_work(run.store, run.name) / "train"
    t = time.monotonic()
    try:
        figs = figures(train_dir, smf=not quick)
    except (OSError, ValueError, KeyError, InputError) as exc:
        log(f"  training figures of {train_dir} skipped: {exc}")
        return None
    if figs is not None:
        log(f"  training figures (Figs. 23, 24) in {time.monotonic() - t:.0f} s")
    return figs


def scene_plots(run: SceneRun, rows: list[dict[str, Any]], out: Path) -> list[str]:
    from nerfhub.offline.evaluate.e2e_plots import scene_plots as plots

    devices = [{"id": d.id, "simulated": d.simulated} for d in run.devices]
    return plots(
        run.name,
        rows,
        devices,
        list(run.networks),
        run.headline_net,
        run.sweep_net,
        out,
        run.training,
    )


# -- command ------------------------------------------------------------------------------
def _scene_list(args: argparse.Namespace) -> list[tuple[Path, str]]:
    stores: list[Path] = args.store or []
    scenes: list[str] = args.scene or []
    if not stores:
        raise InputError("give --store STORE (and --scene NAME) for each scene")
    if len(stores) == 1:
        if not scenes:
            raise InputError("give --scene NAME")
        pairs = [(stores[0], s) for s in scenes]
    elif len(stores) != len(scenes):
        raise InputError(f"{len(stores)} --store but {len(scenes)} --scene: pair them up")
    else:
        pairs = list(zip(stores, scenes, strict=True))
    for store, name in pairs:  # before the first scene's minutes of loads, not after
        if not (Path(store) / "catalogs" / f"{name}.json").is_file():
            raise InputError(
                f"{store} has no published scene {name!r} (no catalogs/{name}.json): build it "
                f"first (nerfhub build DATA --store {store} --name {name})"
            )
    return pairs


def _networks(spec: str) -> list[str]:
    names = [n.strip() for n in spec.split(",") if n.strip()]
    for n in names:
        if n not in NETWORKS and n not in ("paper", "paper-equivalent"):
            raise InputError(f"--networks: unknown {n!r} (known: 550, 220, 50, 10, paper)")
    return ["paper-equivalent" if n == "paper" else n for n in names]


def cmd_bench_e2e(args: argparse.Namespace) -> int:
    scenes = _scene_list(args)
    quick = bool(args.quick)
    reps = 1 if quick else args.reps
    nets = _networks(
        args.networks if args.networks else ("550" if quick else "550,220,50,10,paper")
    )
    files = args.devices
    if files is None:
        files = sorted(DEFAULT_DEVICES_DIR.glob("*.json")) if DEFAULT_DEVICES_DIR.is_dir() else []
    devices = [Device(MEASURED_DEVICE, "this machine's Chromium", simulated=False)]
    devices += [load_device(Path(f)) for f in files]
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    if not CHROMIUM.exists():
        raise InputError(f"{CHROMIUM} is missing (apt-get install chromium)")

    def log(msg: str) -> None:
        print(msg, flush=True)

    from playwright.sync_api import sync_playwright

    poster = LUTPoster()
    runs: list[tuple[SceneRun, list[dict[str, Any]], list[str]]] = []
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            browser_version = str(browser.version)
            for store, name in scenes:
                log(f"scene {name} (store {store})")
                with serve(store, out / f"serve-{name}.log") as base:
                    catalog = get_json(f"{base}/catalogs/{name}")
                    networks: dict[str, tuple[float, float]] = {}
                    for n in nets:
                        if n == "paper-equivalent":
                            bits = catalog["baseline"]["size_bytes"] * 8.0
                            networks[n] = (bits / PAPER_BASELINE_S / 1e6, PAPER_EQUIVALENT_RTT_MS)
                        else:
                            networks[n] = NETWORKS[n]
                    run = SceneRun(
                        name=name,
                        store=store,
                        catalog=catalog,
                        networks=networks,
                        devices=devices,
                        contexts=contexts(quick),
                        reps=reps,
                    )
                    run_scene(run, base, browser, poster, log, bench_here=not quick)
                rows = points(run)
                run.training = scene_training(run, quick=quick, log=log)
                runs.append((run, rows, scene_plots(run, rows, out)))
        finally:
            browser.close()
    heads = {run.name: headline(run, rows) for run, rows, _ in runs}
    wheres = {run.name: analysis(heads[run.name], rows, run) for run, rows, _ in runs}
    doc: dict[str, Any] = {
        "schema": 2,
        "generated": datetime.now(UTC).isoformat(timespec="seconds"),
        "command": shlex.join(["nerfhub", *sys.argv[1:]]),
        "quick": quick,
        "reps": reps,
        "machine": machine(browser_version),
        "networks": {n: c for run, _, _ in runs[:1] for n, c in run.networks.items()},
        "devices": [
            {"id": d.id, "label": d.label, "simulated": d.simulated, "source": d.source}
            for d in devices
        ],
        "headline": heads,
        "scenes": [
            {
                "name": run.name,
                "store": str(run.store),
                "type": run.catalog["scene"]["type"],
                "widths": run.catalog["widths"],
                "baseline_bytes": run.catalog["baseline"]["size_bytes"],
                "networks": run.networks,
                "reference": run.reference,
                "ground_truth": run.gt_source,
                "negotiation": run.negotiation,
                "benchmark_here": run.benchmark,
                "headline_network": run.headline_net,
                "sweep_network": run.sweep_net,
                "targets": targets(run, rows, heads[run.name], wheres[run.name]),
                "analysis": wheres[run.name],
                "training": run.training,
                "points": rows,
                "loads": run.loads,
                "plots": plots,
            }
            for run, rows, plots in runs
        ],
    }
    (out / "e2e.json").write_text(json.dumps(doc, indent=1))
    (out / "e2e.md").write_text(report_md(doc))
    log(f"wrote {out / 'e2e.json'} and {out / 'e2e.md'}")
    for scene, nets_ in doc["headline"].items():
        for net, h in nets_.items():
            log(f"  {scene} {net}: {json.dumps(h)}")
    return 0
