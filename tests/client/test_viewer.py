"""The viewer in a real browser (Debian's Chromium, SwiftShader) against a real server.

Issue 6's tests: a non-empty first frame with its measurement hooks; the browser's pixels
within 35 dB of the reference renderer's (``nerfhub render``'s code path) for a few
views and two widths; the tolerance and fps target changing the variant fetched; the
smoothness benchmark posting a report the server's LUT then uses; every error path
showing its message.
"""

from __future__ import annotations

import base64
import json
import urllib.request
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from nerfhub.cache.catalog import Catalogs
from nerfhub.cache.store import BlobStore
from nerfhub.offline.publish.stored import load_variant
from nerfhub.offline.render.metrics import psnr
from nerfhub.offline.render.reference import SceneRenderer

pytestmark = [pytest.mark.browser, pytest.mark.slow]

#: records every nerfhub event the page dispatches, from before any page script runs
RECORD_EVENTS = """
window.__nh = [];
for (const name of ['nerfhub:first-frame', 'nerfhub:fps', 'nerfhub:benchmark', 'nerfhub:error']) {
  window.addEventListener(name, (e) => window.__nh.push({name, detail: e.detail}));
}
"""
FIRST_FRAME_TIMEOUT_MS = 120_000
#: the agreement views are rendered at 3× the small scene's 40×40, so that a few GPU-vs-CPU
#: edge pixels (float32 vs float64 rasterization) weigh as they would on a real canvas
SCALE = 3


def get_json(url: str, headers: dict[str, str] | None = None) -> Any:
    req = urllib.request.Request(url, headers=headers or {})
    with urllib.request.urlopen(req, timeout=30) as resp:
        return json.load(resp)


def open_viewer(page: Any, server: str, query: str) -> dict[str, Any]:
    """Load ``/?QUERY``; the first-frame event's detail (fails on an error event)."""
    page.add_init_script(RECORD_EVENTS)
    page.goto(f"{server}/?{query}")
    page.wait_for_function(
        "window.__nh && window.__nh.some(e => e.name === 'nerfhub:first-frame' || "
        "e.name === 'nerfhub:error')",
        timeout=FIRST_FRAME_TIMEOUT_MS,
    )
    events = page.evaluate("window.__nh")
    errors = [e for e in events if e["name"] == "nerfhub:error"]
    assert not errors, errors
    detail: dict[str, Any] = next(e for e in events if e["name"] == "nerfhub:first-frame")["detail"]
    return detail


def capture(page: Any) -> np.ndarray:
    """The viewer's final frame as float RGB in [0, 1], rows top to bottom."""
    shot = page.evaluate("async () => await window.nerfhub.capture()")
    rgba = np.frombuffer(base64.b64decode(shot["rgba"]), np.uint8)
    img = rgba.reshape(shot["height"], shot["width"], 4)
    return img[..., :3].astype(np.float32) / 255.0


def variants_of(store: Path, name: str = "small") -> dict[int, list[dict[str, Any]]]:
    doc = Catalogs(BlobStore(store)).get(name).document
    return {int(w): list(vs) for w, vs in doc["variants"].items()}


def error_text(page: Any) -> str:
    page.wait_for_selector("#error", state="visible", timeout=FIRST_FRAME_TIMEOUT_MS)
    return str(page.inner_text("#error"))


# -- a first frame, with its hooks -------------------------------------------------------------
def test_viewer_renders_a_first_frame_with_its_hooks(page: Any, server: str) -> None:
    detail = open_viewer(page, server, "scene=small&view=test:0&bench=off")
    manifest = page.evaluate("window.nerfhub.manifest")
    assert detail["variant"] == manifest["variant"]["id"]
    assert detail["width"] == manifest["variant"]["width"]
    assert detail["bytes"] == sum(a["size"] for a in manifest["assets"].values())
    assert detail["latency_ms"] > 0
    assert page.evaluate("performance.getEntriesByName('nerfhub:first-frame').length") == 1
    img = capture(page)
    assert img.shape[:2] == (40, 40)  # view= renders at the dataset camera's resolution
    assert (img.min(axis=-1) < 0.9).mean() > 0.05  # something drawn on the white background
    assert img.std() > 0.05
    page.wait_for_function(
        "window.__nh.some(e => e.name === 'nerfhub:fps' && e.detail.fps > 0)", timeout=20_000
    )
    for key in ("#variant", "#bytes", "#psnr", "#latency", "#device"):
        assert page.inner_text(key).strip(), key
    # index.html preloads the whole module graph (each module fetched at once, none
    # discovered late by its importer), and nothing it preloads goes unused
    modules = page.evaluate(
        "performance.getEntriesByType('resource').map(e => new URL(e.name).pathname)"
        ".filter(p => p.startsWith('/client/') && p.endsWith('.js') && !p.includes('/draco/'))"
    )
    preloads = page.evaluate(
        "[...document.querySelectorAll('link[rel=modulepreload]')]"
        ".map(l => new URL(l.href).pathname)"
    )
    assert sorted(modules) == sorted(preloads)
    assert not page.console_errors, page.console_errors


def test_the_geometry_is_fetched_first_and_every_blob_timed(page: Any, server: str) -> None:
    detail = open_viewer(page, server, "scene=small&view=test:0&bench=off")
    blobs = detail["blobs"]
    manifest = page.evaluate("window.nerfhub.manifest")
    assert sorted(blobs) == sorted(manifest["assets"])
    for role, t in blobs.items():
        assert 0 < t["requested_ms"] <= t["arrived_ms"] <= t["decoded_ms"] <= detail["latency_ms"]
        assert t["bytes"] == manifest["assets"][role]["size"], role
    # the textures wait for the geometry (the slowest to decode) to be nearly in
    for role in ("feat0", "feat1"):
        assert blobs[role]["requested_ms"] >= blobs["geometry"]["requested_ms"]
    assert detail["parts"]["decode_ms"] >= 0


def test_the_textures_are_asked_for_one_lead_before_the_geometry_ends(
    page: Any, server: str
) -> None:
    open_viewer(page, server, "scene=small&view=test:0&bench=off")
    cases = page.evaluate(
        """async () => {
          const { startLater } = await import('/client/src/loader.js');
          // (received, size, ms since the first chunk, first chunk's bytes, lead ms)
          return [
            startLater(100, 100, 0, 100, 0),     // all in: go
            startLater(10, 100, 0, 10, 50),      // one chunk, no rate yet: wait
            startLater(60, 100, 50, 10, 50),     // 1 B/ms, 40 ms left <= 50: go
            startLater(30, 100, 20, 10, 50),     // 1 B/ms, 70 ms left > 50: wait
            startLater(99, 100, 50, 10, 0),      // no lead: wait for the last byte
          ];
        }"""
    )
    assert cases == [True, False, True, False, False]


def test_each_blob_head_is_handed_over_and_a_png_header_gives_the_atlas(
    page: Any, server: str
) -> None:
    open_viewer(page, server, "scene=small&view=test:0&bench=off")
    got = page.evaluate(
        """async () => {
          const L = await import('/client/src/loader.js');
          const heads = {};
          const { buffers } = await L.fetchAssets(window.nerfhub.manifest, () => {}, null, {
            onHead: (role, head) => { (heads[role] = heads[role] || []).push(Array.from(head)); },
          });
          const img = await L.decodePNG(buffers.feat0, 'feat0');
          const first = (r) => Array.from(new Uint8Array(buffers[r]).subarray(0, L.HEAD_BYTES));
          const same = (r) => JSON.stringify(heads[r][0]) === JSON.stringify(first(r));
          const pngSize = L.pngSize;
          return {
            calls: Object.fromEntries(Object.entries(heads).map(([r, h]) => [r, h.length])),
            same: Object.fromEntries(Object.keys(heads).map((r) => [r, same(r)])),
            size: pngSize(new Uint8Array(heads.feat0[0])),
            image: { width: img.width, height: img.height },
            notPNG: pngSize(new Uint8Array(heads.mlp[0])),
            short: pngSize(new Uint8Array(heads.feat0[0]).subarray(0, 20)),
          };
        }"""
    )
    assert got["calls"] == {"geometry": 1, "feat0": 1, "feat1": 1, "mlp": 1}  # once each
    assert all(got["same"].values()), got["same"]  # the blob's own first bytes
    assert got["size"] == got["image"]  # the atlas size, before the image is decoded
    assert got["notPNG"] is None
    assert got["short"] is None


def test_implicit_texels_follow_the_decoded_triangle_order(page: Any, server: str) -> None:
    open_viewer(page, server, "scene=small&view=test:0&bench=off")
    got = page.evaluate(
        """async () => {
          const THREE = await import('three');
          const { implicitTexels } = await import('/client/src/loader.js');
          const g = new THREE.BufferGeometry();
          const corners = new Float32Array([0, 0, 0, 1, 0, 0, 0, 1, 0, 1, 1, 0]);
          g.setAttribute('position', new THREE.BufferAttribute(corners, 3));
          g.setIndex([0, 1, 2, 2, 1, 3, 3, 0, 1]);
          const out = implicitTexels(g, 2, 2);
          let tooMany = null;
          try { implicitTexels(g, 1, 2); } catch (e) { tooMany = e.message; }
          return {
            position: Array.from(out.getAttribute('position').array),
            uv: Array.from(out.getAttribute('uv').array),
            indexed: out.index !== null,
            tooMany,
          };
        }"""
    )
    # one vertex per index, each triangle from its smallest index on (orientation kept):
    # triangle k is corners (0,1,2), (1,3,2), (0,1,3)
    corners = [(0, 0, 0), (1, 0, 0), (0, 1, 0), (1, 1, 0)]
    assert got["position"] == [c for i in (0, 1, 2, 1, 3, 2, 0, 1, 3) for c in corners[i]]
    assert not got["indexed"]
    # triangle k samples texel k of the 2x2 atlas, rows from the top (docs/formats.md)
    texel = [(0.25, 0.75), (0.75, 0.75), (0.25, 0.25)]
    assert got["uv"] == [c for k in range(3) for _ in range(3) for c in texel[k]]
    assert "3 triangles, more than the 1×2 atlas" in got["tooMany"]


@pytest.mark.parametrize("patch", [2, 3])
def test_implicit_patches_get_the_corners_the_encoder_wrote(
    page: Any, server: str, patch: int
) -> None:
    from nerfhub.offline.encode.layout import implicit_mesh

    open_viewer(page, server, "scene=small&view=test:0&bench=off")
    width, height = 16, 12
    rng = np.random.default_rng(patch)
    points = rng.standard_normal((9, 3)).astype(np.float32)
    faces = np.array([[0, 1, 2], [5, 3, 4], [8, 2, 6], [7, 0, 3], [4, 8, 1], [6, 5, 7], [2, 1, 0]])
    got = page.evaluate(
        """async ([points, faces, w, h, k]) => {
          const THREE = await import('three');
          const { implicitTexels } = await import('/client/src/loader.js');
          const g = new THREE.BufferGeometry();
          g.setAttribute('position', new THREE.BufferAttribute(new Float32Array(points), 3));
          g.setIndex(faces);
          const out = implicitTexels(g, w, h, k);
          let tooMany = null;
          try { implicitTexels(g, k + 1, k, k); } catch (e) { tooMany = e.message; }
          return {
            position: Array.from(out.getAttribute('position').array),
            uv: Array.from(out.getAttribute('uv').array),
            tooMany,
          };
        }""",
        [points.reshape(-1).tolist(), faces.reshape(-1).tolist(), width, height, patch],
    )
    want = implicit_mesh(points, faces, width, height, patch)  # what the encoder assumed
    np.testing.assert_allclose(got["position"], want.vertices.reshape(-1), atol=1e-6)
    np.testing.assert_allclose(got["uv"], want.uvs.reshape(-1), atol=1e-7)
    assert f"with {patch}×{patch}-texel patches" in got["tooMany"]


def test_progress_updates_are_spaced_out(page: Any, server: str) -> None:
    open_viewer(page, server, "scene=small&view=test:0&bench=off")
    cases = page.evaluate(
        """async () => {
          const { progressDue, PROGRESS_EVERY_MS: every } = await import('/client/src/ui.js');
          // (now, the update before, received, total)
          return [
            progressDue(0, -Infinity, 10, 100),      // the first: due
            progressDue(100, 0, 0, 100),             // nothing yet (a new load): due
            progressDue(every - 1, 0, 50, 100),      // too soon: not due
            progressDue(every, 0, 50, 100),          // spaced out: due
            progressDue(1, 0, 100, 100),             // the last byte: always due
          ];
        }"""
    )
    assert cases == [True, True, False, True, True]


def test_a_short_load_shows_no_indicator_and_a_long_one_does(page: Any, server: str) -> None:
    """The load indicator waits INDICATOR_AFTER_MS: a load over sooner never paints it (no
    repaint competes with the decode), a longer one shows what the load says by then."""
    open_viewer(page, server, "scene=small&view=test:0&bench=off")
    got = page.evaluate(
        """async () => {
          const ui = await import('/client/src/ui.js');
          const box = document.getElementById('loading');
          const status = document.getElementById('load-status');
          const sleep = (ms) => new Promise((r) => setTimeout(r, ms));
          const after = ui.INDICATOR_AFTER_MS;
          ui.beginLoad('asking');
          ui.showLoad(10, 100);
          const atOnce = box.hidden;
          await sleep(after / 4);
          ui.hideLoad(); // the first frame, before the indicator was due
          await sleep(after + 200);
          const short = box.hidden;
          ui.beginLoad('asking');
          await sleep(after + 200);
          const long = { hidden: box.hidden, text: status.textContent };
          ui.showLoad(100, 100); // the last byte: painted at once
          const done = status.textContent;
          ui.hideLoad();
          return { atOnce, short, long, done, gone: box.hidden };
        }"""
    )
    assert got == {
        "atOnce": True,
        "short": True,
        "long": {"hidden": False, "text": "asking"},
        "done": "downloading 100 B of 100 B",
        "gone": True,
    }


def test_a_slow_load_shows_its_progress_over_the_canvas(page: Any, server: str) -> None:
    """Throttled so that the baseline takes ~3 s: the indicator shows during the load, not
    before INDICATOR_AFTER_MS, without moving the canvas, and is gone at the first frame."""
    from nerfhub.offline.evaluate.e2e.browser import throttle

    manifest = get_json(f"{server}/scenes/small?variant=baseline")
    size = sum(int(a["size"]) for a in manifest["assets"].values())
    page.add_init_script(
        """
        window.__shown = [];
        new MutationObserver(() => {
          const box = document.getElementById('loading');
          const canvas = document.getElementById('view');
          if (box && !box.hidden) {
            window.__shown.push({ t: performance.now(), top: canvas.getBoundingClientRect().top,
              text: document.getElementById('load-status').textContent });
          }
        }).observe(document, { subtree: true, attributes: true, childList: true,
                               characterData: true });
        """
    )
    throttle(page.context, page, (size * 8 / 3.0 / 1e6, 20.0))
    detail = open_viewer(page, server, "scene=small&view=test:0&bench=off&variant=baseline")
    shown = page.evaluate("window.__shown")
    after = page.evaluate("(async () => (await import('/client/src/ui.js')).INDICATOR_AFTER_MS)()")
    first_frame = page.evaluate("performance.getEntriesByName('nerfhub:first-frame')[0].startTime")
    top = page.evaluate("document.getElementById('view').getBoundingClientRect().top")
    assert detail["latency_ms"] > 2000, detail["parts"]
    assert shown, "the indicator never showed in a 3 s load"
    load_start = first_frame - detail["latency_ms"]
    assert shown[0]["t"] - load_start >= after - 5, (shown[0], load_start)
    assert any(s["text"].startswith("downloading") for s in shown), shown
    assert {s["top"] for s in shown} == {top}  # the canvas stayed where it is
    assert page.evaluate("document.getElementById('loading').hidden")
    assert not page.console_errors


def test_the_draco_decoder_is_warmed_once(page: Any, server: str) -> None:
    open_viewer(page, server, "scene=small&view=test:0&bench=off")
    got = page.evaluate(
        """async () => {
          const { warmDecoders } = await import('/client/src/loader.js');
          const a = warmDecoders();
          return { same: a === warmDecoders(), warm: await a };
        }"""
    )
    assert got == {"same": True, "warm": True}


# -- the same pixels as the reference renderer ------------------------------------------------
def _pick(store: Path) -> list[str]:
    """A variant of the narrowest and of the widest width (the best of each)."""
    fronts = variants_of(store)
    widths = sorted(fronts)
    return [max(fronts[w], key=lambda v: v["psnr_db"])["id"] for w in (widths[0], widths[-1])]


@pytest.mark.parametrize("which", [0, 1], ids=["narrowest", "widest"])
def test_browser_matches_the_reference_renderer(
    browser: Any, server: str, viewer_store: Path, which: int
) -> None:
    vid = _pick(viewer_store)[which]
    rep, _ = load_variant(viewer_store, "small", vid)
    assert rep.patch == 2  # a patch atlas, through encoders, store, viewer and renderer
    renderer = SceneRenderer.for_variant(rep, width=rep.widths[-1], bits=8)
    frames = rep.frames_of("test")
    scores = []
    for index in (0, 3, 6):
        context = browser.new_context()
        page = context.new_page()
        query = f"scene=small&variant={vid}&view=test:{index}&scale={SCALE}&bench=off"
        try:
            open_viewer(page, server, query)
            got = capture(page)
        finally:
            context.close()
        want = renderer.render(frames[index].camera.scaled(SCALE)).rgb
        assert got.shape == want.shape
        scores.append(psnr(got, want))
    print(f"{vid}: browser vs reference PSNR per view {[round(s, 2) for s in scores]}")
    assert min(scores) >= 35.0, scores


# -- context changes the variant --------------------------------------------------------------
def _asset_requests(page: Any) -> list[str]:
    urls: list[str] = []
    page.on("request", lambda r: urls.append(r.url) if "/assets/" in r.url else None)
    return urls


def test_tolerance_changes_the_variant_fetched(page: Any, server: str) -> None:
    fetched = _asset_requests(page)
    open_viewer(page, server, "scene=small&qtol=0&bench=off&size=64x64")
    strict = page.evaluate("window.nerfhub.manifest")
    assert {u.rsplit("/", 1)[1] for u in fetched} == {
        a["sha256"] for a in strict["assets"].values()
    }
    fetched.clear()
    page.fill("#qtol", "10")
    page.dispatch_event("#qtol", "change")
    page.wait_for_function(
        f"window.nerfhub.manifest.variant.id !== {json.dumps(strict['variant']['id'])}",
        timeout=FIRST_FRAME_TIMEOUT_MS,
    )
    loose = page.evaluate("window.nerfhub.manifest")
    assert loose["context"]["quality_tolerance_db"] == 10
    assert loose["variant"]["size_bytes"] < strict["variant"]["size_bytes"]
    page.wait_for_function(
        "window.__nh.filter(e => e.name === 'nerfhub:first-frame').length >= 2",
        timeout=FIRST_FRAME_TIMEOUT_MS,
    )
    assert {a["sha256"] for a in loose["assets"].values()} <= {u.rsplit("/", 1)[1] for u in fetched}


def test_fps_target_changes_the_variant_fetched(page: Any, server: str) -> None:
    # A device whose LUT says: width 16 → 90 fps, widest → 20 fps.
    widths = get_json(f"{server}/scenes")["scenes"][0]["widths"]
    fps = {str(w): 90.0 - 70.0 * i / (len(widths) - 1) for i, w in enumerate(widths)}
    body = json.dumps(
        {"scene_type": "synthetic", "fps": fps, "duration_s": 10, "canvas": [800, 800]}
    ).encode()
    req = urllib.request.Request(
        f"{server}/api/lut/fps-test-device",
        data=body,
        headers={"Content-Type": "application/json"},
        method="POST",
    )
    with urllib.request.urlopen(req) as resp:
        assert json.load(resp)["accepted"]
    open_viewer(page, server, "scene=small&fps=15&device=fps-test-device&bench=off&size=64x64")
    slow = page.evaluate("window.nerfhub.manifest")
    assert slow["variant"]["width"] == widths[-1]
    page.fill("#fps-target", "60")
    page.dispatch_event("#fps-target", "change")
    page.wait_for_function(
        f"window.nerfhub.manifest.variant.width !== {widths[-1]}", timeout=FIRST_FRAME_TIMEOUT_MS
    )
    fast = page.evaluate("window.nerfhub.manifest")
    assert fast["variant"]["width"] < widths[-1]
    assert fast["decision"]["critical_width"] == fast["variant"]["width"]


# -- the smoothness benchmark -----------------------------------------------------------------
def test_benchmark_posts_a_report_the_lut_then_uses(page: Any, server: str) -> None:
    device = "bench-test-device"
    before = get_json(f"{server}/scenes/small", {"NeRF-Device-Class": device})
    assert before["decision"]["benchmark_wanted"] is True
    open_viewer(page, server, f"scene=small&device={device}&bench=on&benchsize=48x40&size=64x64")
    page.wait_for_function("window.__nh.some(e => e.name === 'nerfhub:benchmark')", timeout=90_000)
    done = next(e for e in page.evaluate("window.__nh") if e["name"] == "nerfhub:benchmark")
    detail = done["detail"]
    assert detail["device_class"] == device
    assert detail["response"]["accepted"] is True, detail
    report = detail["report"]
    assert report["duration_s"] < 60
    # drawn to the canvas at the benchmark's size (bench.js: frames as a user sees them),
    # then the canvas is the viewer's again
    assert report["canvas"] == [48, 40]
    size = page.evaluate("(c => [c.width, c.height])(document.querySelector('canvas'))")
    assert size == [64, 64]
    widths = get_json(f"{server}/scenes")["scenes"][0]["widths"]
    assert set(report["fps"]) == {str(w) for w in widths}
    assert all(f > 0 for f in report["fps"].values())
    table = get_json(f"{server}/api/lut/{device}")["tables"]["synthetic"]
    assert set(table) == set(report["fps"])
    after = get_json(f"{server}/scenes/small", {"NeRF-Device-Class": device})
    assert after["decision"]["benchmark_wanted"] is False
    assert page.evaluate(f"localStorage.getItem('nerfhub.bench.{device}') !== null")


# -- error paths ------------------------------------------------------------------------------
def test_settle_holds_the_first_request_and_a_bad_one_is_explained(page: Any, server: str) -> None:
    open_viewer(page, server, "scene=small&view=test:0&bench=off&settle=1500")
    # the manifest's request (and every later one) went out no sooner than 1.5 s after the
    # navigation began
    timing = page.evaluate(
        "performance.getEntriesByType('resource').filter(e => e.name.includes('/scenes/small'))"
        ".map(e => e.startTime)"
    )
    assert timing
    assert min(timing) >= 1500 - 1, timing
    page.goto(f"{server}/?scene=small&bench=off&settle=soon")
    assert "settle=soon: expected whole milliseconds 0..10000" in error_text(page)


def test_unknown_scene_shows_the_servers_message(page: Any, server: str) -> None:
    page.goto(f"{server}/?scene=no-such-scene&bench=off")
    text = error_text(page)
    assert "404" in text
    assert "no-such-scene" in text


def test_server_error_shows_its_status(page: Any, server: str) -> None:
    page.route(
        "**/scenes/small*",
        lambda route: route.fulfill(
            status=503,
            content_type="application/json",
            body=json.dumps({"error": {"status": 503, "message": "origin unreachable"}}),
        ),
    )
    page.goto(f"{server}/?scene=small&bench=off")
    text = error_text(page)
    assert "503" in text
    assert "origin unreachable" in text


def test_tampered_blob_fails_its_hash(page: Any, server: str) -> None:
    def tamper(route: Any) -> None:
        resp = route.fetch()
        body = bytearray(resp.body())
        body[len(body) // 2] ^= 0xFF
        route.fulfill(response=resp, body=bytes(body))

    page.route("**/assets/*", tamper)
    page.goto(f"{server}/?scene=small&bench=off")
    text = error_text(page).lower()
    # the textures' requests may still be in the handler (the geometry failed first): the
    # page closing under them is not this test's error, nor the next one's
    page.unroute_all(behavior="ignoreErrors")
    assert "sha256" in text or "hash" in text


def test_undecodable_geometry_says_so(page: Any, server: str) -> None:
    page.goto(f"{server}/?scene=broken&bench=off&size=64x64")
    text = error_text(page).lower()
    assert "geometry" in text or "draco" in text


NO_WEBGL2 = """
const original = HTMLCanvasElement.prototype.getContext;
HTMLCanvasElement.prototype.getContext = function (kind, ...rest) {
  if (kind === 'webgl2') return null;
  return original.call(this, kind, ...rest);
};
"""
NO_FLOAT_TARGETS = """
const original = HTMLCanvasElement.prototype.getContext;
HTMLCanvasElement.prototype.getContext = function (kind, ...rest) {
  const gl = original.call(this, kind, ...rest);
  if (gl && kind === 'webgl2' && !gl.__patched) {
    const getExtension = gl.getExtension.bind(gl);
    gl.getExtension = (name) => (name === 'EXT_color_buffer_float' ? null : getExtension(name));
    const getSupported = gl.getSupportedExtensions.bind(gl);
    gl.getSupportedExtensions = () => getSupported().filter((n) => n !== 'EXT_color_buffer_float');
    gl.__patched = true;
  }
  return gl;
};
"""


@pytest.mark.parametrize(
    ("script", "words"),
    [(NO_WEBGL2, ("webgl2", "webgl 2")), (NO_FLOAT_TARGETS, ("float",))],
    ids=["no-webgl2", "no-float-render-targets"],
)
def test_missing_gpu_features_are_explained(
    page: Any, server: str, script: str, words: tuple[str, ...]
) -> None:
    page.add_init_script(script)
    page.goto(f"{server}/?scene=small&bench=off")
    text = error_text(page).lower()
    assert any(w in text for w in words), text


def test_no_scene_lists_the_scenes(page: Any, server: str) -> None:
    page.goto(f"{server}/")
    page.wait_for_selector("a[href*='scene=small']", timeout=30_000)
