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
- **bytes** (the four blobs);
- **quality**: PSNR/SSIM of ``window.nerfhub.capture()`` against the highest-quality
  variant's frame in the same browser (``ref``), and against the dataset's ground-truth
  image where the catalog's provenance names a dataset folder that exists (``gt``);
- **smoothness**: the mean of the viewer's ``nerfhub:fps`` events over the 5 s after the
  first frame.

A load's numbers depend only on the variant fetched and the network, so for every
(network, repetition) each *distinct* variant the contexts negotiate is loaded once,
negotiated (the first context that picks it, checked against the manifest), and the
baseline once, pinned (``variant=baseline``); every context then reports the loads of its
variant. Contexts: the paper's default (0 dB, 30 fps) on every network; fps targets
15/30/45/60 (Fig. 17) and tolerances 0/0.5/1/2 dB (Fig. 18) on the first network.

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

Writes ``OUT/e2e.json`` (every measurement, the summaries, the ``headline``), PNG plots and
``OUT/e2e.md``. Never imported by the server.
"""

from __future__ import annotations

import argparse
import base64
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
#: name → (Mbit/s, RTT ms); "paper-equivalent" is computed per scene
NETWORKS: dict[str, tuple[float, float]] = {
    "550": (550.0, 10.0),
    "220": (220.0, 20.0),
    "50": (50.0, 40.0),
    "10": (10.0, 80.0),
}
PAPER_BASELINE_S = 1.1
PAPER_EQUIVALENT_RTT_MS = 10.0
MEASURED_DEVICE = "this-browser"
FPS_WINDOW_MS = 5000.0
LOAD_TIMEOUT_MS = 180_000
LUT_REPORTS_PER_MINUTE = 6
REPO = Path(__file__).resolve().parent.parent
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


@dataclass(frozen=True)
class Context:
    name: str
    qtol: float
    fps: float
    groups: tuple[str, ...]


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


@contextmanager
def serve(store: Path, log_path: Path) -> Iterator[str]:
    """``nerfhub serve --store STORE`` on a free port; yields its base URL."""
    port = _free_port()
    env = {**os.environ, "NERFHUB_ADMIN_TOKEN": secrets.token_hex(16)}
    cmd = [sys.executable, "-m", "nerfhub", "serve", "--store", str(store), "--port", str(port)]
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
    """Fulfil ``/client/…`` from memory: only the scene crosses the throttled network."""
    url = str(route.request.url)
    if url not in APP_CODE:
        with urllib.request.urlopen(url, timeout=30) as resp:
            APP_CODE[url] = (resp.status, dict(resp.headers.items()), resp.read())
    status, headers, body = APP_CODE[url]
    route.fulfill(status=status, headers=headers, body=body)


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
            mbps, rtt = network
            cdp = context.new_cdp_session(page)
            cdp.send("Network.enable")
            rate = mbps * 1e6 / 8.0  # bytes per second
            cdp.send(
                "Network.emulateNetworkConditions",
                {
                    "offline": False,
                    "latency": rtt,
                    "downloadThroughput": rate,
                    "uploadThroughput": rate,
                },
            )
        context.route("**/client/**", _serve_app_code)
        page.add_init_script(RECORD_EVENTS)
        page.goto(f"{base}/?{query}", wait_until="commit", timeout=LOAD_TIMEOUT_MS)
        page.wait_for_function(
            "window.__nh && window.__nh.some(e => e.name === 'nerfhub:first-frame' || "
            "e.name === 'nerfhub:error')",
            timeout=LOAD_TIMEOUT_MS,
        )
        events = page.evaluate("window.__nh")
        failed = [e["detail"] for e in events if e["name"] == "nerfhub:error"]
        if failed:
            raise InputError(f"the viewer failed on /?{query}: {failed[0]}")
        first = next(e for e in events if e["name"] == "nerfhub:first-frame")
        t_first = float(first["t"])
        fps_values: list[float] = []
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
            events = page.evaluate("window.__nh")
            fps_values = [
                float(e["detail"]["fps"])
                for e in events
                if e["name"] == "nerfhub:fps" and e["t"] <= t_first + FPS_WINDOW_MS + 1500
            ]
        timing = page.evaluate(RESOURCE_TIMING)
        manifest = page.evaluate("window.nerfhub.manifest")
        shot = page.evaluate("async () => await window.nerfhub.capture()")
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
        "latency_ms": float(detail["latency_ms"]),
        "parts": {k: float(v) for k, v in (detail.get("parts") or {}).items()},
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
    from nerfhub.offline.images import read_composited, read_image_size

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
    from nerfhub.offline.metrics import psnr, ssim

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
            }
    view = ("test", 0)
    view_q = f"view={view[0]}:{view[1]}&bench=off"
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

    def score(load: dict[str, Any]) -> None:
        frame = load.pop("frame")
        load["psnr_ref_db"] = psnr(frame, ref_frame)
        load["ssim_ref"] = ssim(frame, ref_frame)
        if run.gt is not None:
            load["psnr_gt_db"] = psnr(frame, run.gt)
            load["ssim_gt"] = ssim(frame, run.gt)

    # which contexts to load on which network: the default everywhere, the sweeps on the first
    first_net = next(iter(run.networks))
    for net, cond in run.networks.items():
        ctxs = [c for c in run.contexts if c.name == "default" or net == first_net]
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
            for vid, query in jobs:
                t = time.monotonic()
                load = browser_load(browser, base, query, cond)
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
                    f"{(load['fps'] or 0):6.2f} fps ({time.monotonic() - t:.0f} s)"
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
    """Every (device, context, network): negotiated vs baseline, medians with min-max."""
    scene_type = run.catalog["scene"]["type"]
    first_net = next(iter(run.networks))
    out = []
    for dev in run.devices:
        for ctx in run.contexts:
            neg = run.negotiation[f"{dev.id}/{ctx.name}"]
            for net in run.networks:
                if ctx.name != "default" and net != first_net:
                    continue
                mine = [
                    ld
                    for ld in run.loads
                    if ld["network"] == net
                    and ld["kind"] == "negotiated"
                    and ld["variant"] == neg["variant"]
                ]
                base = [ld for ld in run.loads if ld["network"] == net and ld["kind"] == "pinned"]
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
                }
                for tag, loads in (("nerfhub", mine), ("baseline", base)):
                    seen = [device_latency(ld, dev, scene_type) for ld in loads]
                    row[tag] = {
                        "latency_ms": summary([s["latency_ms"] for s in seen]),
                        "network_ms": summary([ld["network_ms"] for ld in loads]),
                        "manifest_ms": summary([ld["parts"].get("manifest_ms") for ld in loads]),
                        "download_ms": summary([ld["parts"].get("download_ms") for ld in loads]),
                        "decode_ms": summary([ld["parts"].get("decode_ms") for ld in loads]),
                        "render_ms": summary([s["render_ms"] for s in seen]),
                        "bytes": summary([ld["bytes"] for ld in loads]),
                        "fps": summary([s["fps"] for s in seen]),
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
    """The paper's default context on the device class that affords the widest MLP."""
    widest = max(
        run.devices,
        key=lambda d: (run.negotiation[f"{d.id}/default"]["width"], not d.simulated),
    )
    out = {}
    for net in run.networks:
        row = next(
            r
            for r in rows
            if r["device"] == widest.id and r["context"] == "default" and r["network"] == net
        )
        gt = med(row["nerfhub"]["psnr_gt_db"]) is not None
        key = "psnr_gt_db" if gt else "psnr_ref_db"
        qn, qb = med(row["nerfhub"][key]), med(row["baseline"][key])
        out[net] = {
            "latency_reduction": row["latency_reduction"],
            "psnr_drop_db": None if qn is None or qb is None else qb - qn,
            "psnr_basis": "ground truth" if gt else f"frame of {run.reference['variant']}",
            "fps": med(row["nerfhub"]["fps"]),
            "baseline_fps": med(row["baseline"]["fps"]),
            "device": widest.id + (" (simulated)" if widest.simulated else ""),
            "variant": row["variant"],
            "width": row["width"],
        }
    return out


# -- plots and report ---------------------------------------------------------------------
def plot_scene(run: SceneRun, rows: list[dict[str, Any]], out: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    first_net = next(iter(run.networks))
    files = []
    specs = [
        ("fps", "fps target", "fps_target", lambda r: r["network"] == first_net),
        ("tol", "quality tolerance (dB)", "qtol", lambda r: r["network"] == first_net),
    ]
    for group, xlabel, xkey, keep in specs:
        fig, ax = plt.subplots(figsize=(5.5, 3.6))
        for dev in run.devices:
            rs = sorted(
                (r for r in rows if r["device"] == dev.id and group in r["groups"] and keep(r)),
                key=lambda r: r[xkey],
            )
            if len(rs) < 1:
                continue
            xs = [r[xkey] for r in rs]
            label = dev.id + (" (simulated)" if dev.simulated else "")
            color = f"C{run.devices.index(dev)}"
            for tag, style in (("nerfhub", "-o"), ("baseline", "--x")):
                ys = [med(r[tag]["latency_ms"]) or np.nan for r in rs]
                lo = [ys[i] - r[tag]["latency_ms"]["min"] for i, r in enumerate(rs)]
                hi = [r[tag]["latency_ms"]["max"] - ys[i] for i, r in enumerate(rs)]
                ax.errorbar(
                    xs, ys, yerr=[lo, hi], fmt=style, color=color, capsize=3, label=f"{label} {tag}"
                )
        ax.set_xlabel(xlabel)
        ax.set_ylabel("latency to first frame (ms)")
        ax.set_title(f"{run.name}: latency vs {xlabel} ({first_net} network)")
        ax.legend(fontsize=6)
        fig.tight_layout()
        path = out / f"e2e-{run.name}-latency-vs-{group}.png"
        fig.savefig(path, dpi=120)
        plt.close(fig)
        files.append(path.name)
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    nets = list(run.networks)
    for dev in run.devices:
        rs = [
            next(
                r
                for r in rows
                if r["device"] == dev.id and r["context"] == "default" and r["network"] == n
            )
            for n in nets
        ]
        label = dev.id + (" (simulated)" if dev.simulated else "")
        ax.plot(nets, [100 * (r["latency_reduction"] or 0) for r in rs], "-o", label=label)
    ax.set_xlabel("network (Mbit/s)")
    ax.set_ylabel("latency reduction vs baseline (%)")
    ax.set_title(f"{run.name}: latency reduction vs network (0 dB, 30 fps)")
    ax.axhline(0, color="grey", lw=0.5)
    ax.legend(fontsize=7)
    fig.tight_layout()
    path = out / f"e2e-{run.name}-latency-vs-network.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    files.append(path.name)
    return files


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
    lines += [
        "",
        "## Method",
        "",
        "Every load is a fresh Chromium context (empty cache) throttled with "
        "`Network.emulateNetworkConditions`, opening the viewer at the dataset view "
        "`test:0` (benchmark off). Latency = the viewer's request-to-first-rendered-frame "
        "(`nerfhub:first-frame`); network = Resource Timing (last blob's `responseEnd` minus "
        "the manifest's `startTime`). Quality = PSNR/SSIM of the captured frame against the "
        "highest-quality variant's frame in the same browser (`ref`) and against the "
        "dataset image where the dataset is present (`gt`). fps = mean of `nerfhub:fps` over "
        "5 s after the first frame. Each distinct variant is loaded once per (network, "
        "repetition) and shared by the contexts that negotiate it; the baseline is pinned "
        "(`variant=baseline`). Medians with [min–max] over the repetitions. A simulated "
        "device's render time and fps come from its LUT, whose rates are at the canvas its "
        "file names (the paper's 800×800 / 1008×756), while this browser renders the dataset "
        "view at the store's resolution. The viewer's own code (`/client/…`: its modules, "
        "three.js, the Draco decoder) is served to each context from memory, as a returning "
        "visitor's cache would: only the scene (`/scenes`, `/assets`) crosses the throttled "
        "network, and no context has any of it cached.",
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
        "| scene | network | device | variant | latency reduction | PSNR drop (dB) | basis "
        "| fps | baseline fps |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for scene, nets in doc["headline"].items():
        for net, h in nets.items():
            red = "–" if h["latency_reduction"] is None else f"{100 * h['latency_reduction']:.1f} %"
            drop = "–" if h["psnr_drop_db"] is None else f"{h['psnr_drop_db']:.2f}"
            fps = "–" if h["fps"] is None else f"{h['fps']:.1f}"
            bfps = "–" if h["baseline_fps"] is None else f"{h['baseline_fps']:.1f}"
            lines.append(
                f"| {scene} | {net} | {h['device']} | {h['variant']} | {red} | {drop} | "
                f"{h['psnr_basis']} | {fps} | {bfps} |"
            )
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


# -- command ------------------------------------------------------------------------------
def _scene_list(args: argparse.Namespace) -> list[tuple[Path, str]]:
    stores: list[Path] = args.store or []
    scenes: list[str] = args.scene or []
    if not stores:
        raise InputError("give --store STORE (and --scene NAME) for each scene")
    if len(stores) == 1:
        if not scenes:
            raise InputError("give --scene NAME")
        return [(stores[0], s) for s in scenes]
    if len(stores) != len(scenes):
        raise InputError(f"{len(stores)} --store but {len(scenes)} --scene: pair them up")
    return list(zip(stores, scenes, strict=True))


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
                runs.append((run, rows, plot_scene(run, rows, out)))
        finally:
            browser.close()
    doc: dict[str, Any] = {
        "schema": 1,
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
        "headline": {run.name: headline(run, rows) for run, rows, _ in runs},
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
