"""Debian's Chromium through Playwright: launching it, throttling a page with the DevTools
protocol, and one fresh-context load of the viewer (``browser_load``).

Every load is a fresh browser context (empty cache) whose network is throttled
(``Network.emulateNetworkConditionsByRule``) and which opens the viewer at a dataset view;
the viewer's own events (``nerfhub:first-frame`` with its latency parts, ``nerfhub:fps``,
``nerfhub:error``) and the page's Resource Timing give the load's figures. The page scripts
are the ``js/*.js`` files of this package. Playwright is imported where it is used, so the
rest of the benchmark imports without it.
"""

from __future__ import annotations

import base64
import statistics
import time
import urllib.request
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from nerfhub.errors import InputError
from nerfhub.offline.evaluate.e2e.config import (
    CHROMIUM,
    CHROMIUM_ARGS,
    FPS_WINDOW_MS,
    LOAD_TIMEOUT_MS,
    POLL_MS,
)
from nerfhub.offline.evaluate.e2e.devices import MEASURED_DEVICE
from nerfhub.offline.evaluate.e2e.loads import JSONObject, PageLoad

#: the first-frame (or viewer error) a page waits for
FIRST_FRAME_OR_ERROR = (
    "window.__nh && window.__nh.some(e => e.name === 'nerfhub:first-frame' || "
    "e.name === 'nerfhub:error')"
)


@cache
def script(name: str) -> str:
    """The page script ``js/NAME`` of this package."""
    return resources.files(__package__).joinpath("js", name).read_text(encoding="utf-8")


def record_events() -> str:
    """The init script that records the viewer's events (``window.__nh``)."""
    return script("record_events.js")


@contextmanager
def chromium(executable: Path = CHROMIUM, args: Sequence[str] = CHROMIUM_ARGS) -> Iterator[Any]:
    """Chromium launched through Playwright (never its own downloaded browsers: docs/
    facts.md); yields the Playwright ``Browser``."""
    if not executable.exists():
        raise InputError(f"{executable} is missing (apt-get install chromium)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=str(executable), args=list(args))
        try:
            yield browser
        finally:
            browser.close()


def _frame(shot: dict[str, Any]) -> NDArray[np.float32]:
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
    memory by a Playwright route (slower: Python relays every module)."""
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


def _page_load(
    query: str,
    events: list[dict[str, Any]],
    after: dict[str, Any],
    errors: list[str],
    fps_window: bool,
) -> PageLoad:
    """The figures of a finished load: what the page reported (``after``) and its events."""
    first = next(e for e in events if e["name"] == "nerfhub:first-frame")
    t_first = float(first["t"])
    timing, manifest, shot = after["timing"], after["manifest"], after["shot"]
    fps_values = [
        float(e["detail"]["fps"])
        for e in after["events"]
        if fps_window and e["name"] == "nerfhub:fps" and e["t"] <= t_first + FPS_WINDOW_MS + 1500
    ]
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
    return PageLoad(
        query=query,
        variant=manifest["variant"]["id"],
        width=int(manifest["variant"]["width"]),
        rule=(manifest.get("decision") or {}).get("rule"),
        bytes=int(detail["bytes"]),
        wire_bytes=sum(int(e["encodedBodySize"]) for e in timing if "/assets/" in e["name"]),
        latency_ms=float(detail["latency_ms"]),
        parts={k: float(v) for k, v in (detail.get("parts") or {}).items()},
        blobs=detail.get("blobs") or {},
        network_ms=(max(ends) - min(starts)) if starts and ends else None,
        fps_events=fps_values,
        fps=statistics.fmean(fps_values) if fps_values else None,
        console_errors=errors,
        frame=_frame(shot),
    )


def browser_load(
    browser: Any,
    base: str,
    query: str,
    network: tuple[float, float] | None,
    *,
    fps_window: bool = True,
) -> PageLoad:
    """One fresh-context load of ``/?QUERY`` over ``network`` (Mbit/s, RTT ms; ``None``:
    unthrottled). With ``fps_window`` it waits out the viewer's 5 s of continuous frames
    after the first and reports their fps; without, it ends at the first frame."""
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
            page.add_init_script(record_events())
        else:
            page.expose_function("__nhReport", lambda report: reported.append(report))
            page.add_init_script(record_events() + script("first_frame_report.js"))
        page.goto(f"{base}/?{query}", wait_until="commit", timeout=LOAD_TIMEOUT_MS)
        if fps_window:
            page.wait_for_function(FIRST_FRAME_OR_ERROR, timeout=LOAD_TIMEOUT_MS, polling=POLL_MS)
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
        if fps_window:
            # the viewer renders continuously for 5 s after the first frame, an fps event a
            # second and a last one when the stretch ends; a page that never sends that one
            # (no second frame) is given up 30 s after the window
            t_first = next(float(e["t"]) for e in events if e["name"] == "nerfhub:first-frame")
            end = t_first + FPS_WINDOW_MS
            page.wait_for_function(
                f"window.__nh.some(e => e.name === 'nerfhub:fps' && e.t >= {end - 50}) || "
                f"performance.now() >= {end + 30_000}",
                timeout=LOAD_TIMEOUT_MS,
                polling=200,
            )
        # one round trip: each evaluate waits for a gap between the frames the viewer
        # renders after its first
        after = page.evaluate(script("after_load.js")) if fps_window else reported[0]
    finally:
        context.close()
    return _page_load(query, events, after, errors, fps_window)


def benchmark_here(
    browser: Any, base: str, scene: str, resolution: tuple[int, int], log: Any
) -> JSONObject | None:
    """The viewer's own smoothness benchmark for this browser (``bench=on``) at the view's
    ``resolution``; it posts the LUT the server then negotiates ``this-browser`` with.
    Returns the viewer's ``nerfhub:benchmark`` event detail (``None``: it failed)."""
    w, h = resolution
    context = browser.new_context()
    try:
        page = context.new_page()
        page.add_init_script(
            record_events().replace("'nerfhub:error'", "'nerfhub:error', 'nerfhub:benchmark'")
        )
        page.goto(
            f"{base}/?scene={scene}&device={MEASURED_DEVICE}&view=test:0&bench=on"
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
    detail: JSONObject = done[0]
    log(f"  {MEASURED_DEVICE} benchmark at {w}x{h}: {detail['report']['fps']} ({detail['status']})")
    return detail
