// nerfhub's viewer: negotiate a variant, download and verify it, render it deferred like
// MobileNeRF, measure fps, run the smoothness benchmark. See client/README.md.
import * as THREE from 'three';
import { DeferredRenderer, featureTexture } from './renderer.js';
import {
  fetchManifest, fetchAssets, decodeBlob, preloadDecoders, warmDecoders, implicitTexels, pngSize,
  getJSON,
} from './loader.js';
import { deviceClass } from './device.js';
import { fromRecord, resized, meanPose, ViewControls } from './camera.js';
import { measure, postReport, recordRun, recordedRun, userAgentLabel } from './bench.js';
import * as ui from './ui.js';

const FPS_WINDOW_MS = 5000;
const DEFAULT_SIZE = { synthetic: [800, 800], forward: [1008, 756] };

const params = new URLSearchParams(location.search);

let resolveReady, rejectReady;
const ready = new Promise((res, rej) => { resolveReady = res; rejectReady = rej; });
ready.catch(() => {}); // the page shows errors itself; avoid unhandled-rejection noise

const state = {
  scene: params.get('scene'),
  view: params.get('view'),
  pinned: params.get('variant'),
  bench: (params.get('bench') || 'auto').toLowerCase(),
  renderer: null,
  deferred: null,
  device: null,
  manifest: null,
  cameras: null,
  mlp: null,
  installed: null, // id of the variant on screen
  camera: null, // current render camera
  controls: null,
  canvasSize: null,
  bytes: 0,
  loadSeq: 0,
  firstFrameAt: null,
  measureUntil: 0,
  interacting: false,
  dirty: false,
  rafPending: false,
  fps: null,
  emaMs: null,
  lastFrameEnd: null,
  lastFpsEvent: 0,
  stretchOpen: false, // a continuous stretch rendered, its last fps reading not sent yet
  benchRunning: null,
  failed: false,
};

function emit(name, detail) { window.dispatchEvent(new CustomEvent(name, { detail })); }

function fail(err) {
  const message = err && err.message ? err.message : String(err);
  console.error('nerfhub:', message);
  state.failed = true;
  if (state.manifest) showManifest(state.manifest); // which variant failed
  ui.showError(message, err && err.links ? err.links : null);
  emit('nerfhub:error', { message });
  rejectReady(err instanceof Error ? err : new Error(message));
}

/** settle=MS (an integer 0..10000) -> MS; absent -> 0. */
function settleMs(text) {
  if (text === null) return 0;
  if (!/^\d{1,5}$/.test(text.trim()) || Number(text) > 10000) {
    throw new Error(`settle=${text}: expected whole milliseconds 0..10000 (when after the navigation the first request may go out)`);
  }
  return Number(text);
}

function parseSize(text, what) {
  if (!text) return null;
  const m = /^(\d{1,5})x(\d{1,5})$/i.exec(text.trim());
  if (!m || +m[1] < 1 || +m[2] < 1 || +m[1] > 8192 || +m[2] > 8192) {
    throw new Error(`${what}=${text}: expected WIDTHxHEIGHT, e.g. 800x800`);
  }
  return [+m[1], +m[2]];
}

// -- rendering loop -------------------------------------------------------------------
function requestRender() {
  state.dirty = true;
  schedule();
}

function schedule() {
  if (!state.rafPending && !state.failed) {
    state.rafPending = true;
    requestAnimationFrame(frame);
  }
}

function continuous(now) {
  return state.interacting || now < state.measureUntil;
}

function frame() {
  state.rafPending = false;
  if (state.benchRunning || !state.deferred || !state.camera || !state.mlp) return;
  const now = performance.now();
  const cont = continuous(now);
  if (!state.dirty && !cont) {
    // the stretch ended between two frames (the last one finished just before its end)
    state.lastFrameEnd = null;
    endStretch();
    return;
  }
  state.dirty = false;
  try {
    state.deferred.render(state.camera);
    if (cont) {
      state.stretchOpen = true;
      state.deferred.sync(); // measure honest frame times: wait for the frame to finish
      const end = performance.now();
      if (state.lastFrameEnd !== null) {
        const dt = end - state.lastFrameEnd;
        // MobileNeRF's readout: an exponential moving average of frame times
        state.emaMs = state.emaMs === null ? dt : 0.9 * state.emaMs + 0.1 * dt;
        state.fps = 1000 / state.emaMs;
        ui.setText('fps', `${state.fps.toFixed(1)} fps`, state.fps.toFixed(3));
        if (end - state.lastFpsEvent >= 1000) {
          state.lastFpsEvent = end;
          emit('nerfhub:fps', { fps: state.fps });
        }
      }
      state.lastFrameEnd = end;
    } else {
      state.lastFrameEnd = null;
    }
  } catch (e) {
    fail(e);
    return;
  }
  if (continuous(performance.now()) || state.dirty) {
    schedule();
  } else if (cont) {
    endStretch();
  }
}

// the continuous stretch (fps window or interaction) just ended: the last reading, once
function endStretch() {
  if (!state.stretchOpen) return;
  state.stretchOpen = false;
  if (state.fps !== null) emit('nerfhub:fps', { fps: state.fps });
  maybeAutoBenchmark();
}

// -- loading ----------------------------------------------------------------------------
function context() {
  const qtol = document.getElementById('qtol').value.trim();
  const fps = document.getElementById('fps-target').value.trim();
  return { device: state.device.id, qtol, fps };
}

/** The manifest's time to first byte (Resource Timing: one round trip and the server's
 * negotiation), or `fallback` where the browser gives no such entry. */
function roundTrip(fallback) {
  const entries = performance.getEntriesByType('resource').filter((e) => {
    const path = new URL(e.name).pathname;
    return path.startsWith('/scenes/') && !path.endsWith('/cameras');
  });
  const e = entries[entries.length - 1];
  if (e && e.requestStart > 0 && e.responseStart >= e.requestStart) return e.responseStart - e.requestStart;
  return fallback;
}

async function loadCameras() {
  if (state.cameras) return state.cameras;
  // a deep link (view=SPLIT:INDEX) renders that camera alone, with no controls: fetch just
  // it (lego's 400 cameras are 177 KB, more than half a small variant)
  const only = state.view ? `?view=${encodeURIComponent(state.view)}` : '';
  const doc = await getJSON(`/scenes/${encodeURIComponent(state.scene)}/cameras${only}`, { cache: 'no-cache' });
  if (!doc || !Array.isArray(doc.cameras) || doc.cameras.length === 0) {
    throw new Error(`The scene ${state.scene} has no cameras`);
  }
  state.cameras = doc.cameras;
  return doc.cameras;
}

function initialCamera(manifest, cameras) {
  if (state.view) {
    const m = /^([a-z]+):(\d+)$/i.exec(state.view);
    if (!m) throw new Error(`view=${state.view}: expected SPLIT:INDEX, e.g. test:0`);
    const rec = cameras.find((c) => c.split === m[1] && Number(c.index) === Number(m[2]));
    if (!rec) throw new Error(`view=${state.view}: the scene ${state.scene} has no camera ${m[1]} ${m[2]}`);
    const scale = params.get('scale') === null ? 1 : Number(params.get('scale'));
    if (!Number.isInteger(scale) || scale < 1 || scale > 8) {
      throw new Error(`scale=${params.get('scale')}: expected an integer 1..8 (view= at k times its resolution)`);
    }
    const cam = fromRecord(rec);
    // Camera.scaled(k) of offline/data/camera.py: every intrinsic times k, pixel edges kept.
    return {
      cam: { ...cam, fx: cam.fx * scale, fy: cam.fy * scale, cx: cam.cx * scale, cy: cam.cy * scale,
        width: cam.width * scale, height: cam.height * scale },
      fixed: true,
    };
  }
  const size = parseSize(params.get('size'), 'size') || DEFAULT_SIZE[manifest.type] || [800, 800];
  let base;
  if (manifest.type === 'forward') {
    const rec0 = fromRecord(cameras[0]);
    base = { ...rec0, c2w: meanPose(cameras.map((c) => c.c2w)) };
  } else {
    base = fromRecord(cameras.find((c) => c.split === 'test') || cameras[0]);
  }
  return { cam: resized(base, size[0], size[1]), fixed: false };
}

function showManifest(manifest) {
  const v = manifest.variant || {};
  const d = manifest.decision || {};
  ui.setText('variant', v.id || '–', v.id);
  ui.setText('reason', [d.rule, ...(d.reasons || [])].filter(Boolean).join(' — '), d.rule);
  ui.setText('psnr', Number.isFinite(v.psnr_db) ? `${v.psnr_db.toFixed(2)} dB` : '–', v.psnr_db);
  const w = document.getElementById('variant-width');
  if (w) w.textContent = v.width ? `W = ${v.width}` : '';
}

async function load({ pinned = null, initial = false } = {}) {
  const seq = ++state.loadSeq;
  const t0 = performance.now();
  ui.clearError();
  state.failed = false;
  // nothing on the page changes until the first frame (or the indicator, if the load runs
  // long, ui.INDICATOR_AFTER_MS): every repaint is CPU the decode needs in software GPUs
  ui.beginLoad('asking the server for a variant…');
  const manifest = await fetchManifest(state.scene, { ...context(), variant: pinned });
  const tManifest = performance.now();
  if (seq !== state.loadSeq) return;
  warmDecoders(); // its worker starts while the geometry downloads (once per page)
  const sameVariant = !initial && state.installed === manifest.variant.id;
  state.manifest = manifest;
  window.nerfhub.manifest = manifest;
  if (sameVariant) {
    showManifest(manifest);
    ui.hideLoad();
    return;
  }
  // every blob is decoded as soon as it has arrived and been verified, while the others
  // still download; what is left after the last one is the decode part of the latency.
  // Geometry without texture coordinates (qt 0: triangle k takes patch slot k) gets them as
  // soon as it is decoded and the atlas size is known from feat0's PNG header (its first
  // bytes), still while the textures download
  const patch = manifest.patch ?? 1; // texels along a triangle's side (docs/formats.md)
  let atlasFromHeader;
  const atlas = new Promise((resolve) => { atlasFromHeader = resolve; });
  const decode = (role, buffer) => {
    if (role === 'feat0') atlasFromHeader(null); // verified, no header seen: decide later
    if (role !== 'geometry') return decodeBlob(role, buffer);
    return decodeBlob(role, buffer).then(async (g) => {
      if (g.getAttribute('uv')) return { geometry: g, uv: true, implicit: null };
      const size = await atlas;
      const implicit = size && { ...size, geometry: implicitTexels(g, size.width, size.height, patch) };
      return { geometry: g, uv: false, implicit };
    });
  };
  const onHead = (role, head) => { if (role === 'feat0') atlasFromHeader(pngSize(head)); };
  const [cameras, { bytes, results, timing }] = await Promise.all([
    loadCameras(),
    fetchAssets(
      manifest,
      (got, total) => { if (seq === state.loadSeq && !state.failed) ui.showLoad(got, total); },
      decode,
      // one round trip: how long before the geometry's end to ask for the rest
      { leadMs: roundTrip(tManifest - t0), onHead },
    ),
  ]);
  const tFetched = performance.now();
  if (seq !== state.loadSeq) return;
  ui.loadStatus('decoding…');
  const [decoded, img0, img1, mlp] = await Promise.all(
    ['geometry', 'feat0', 'feat1', 'mlp'].map((role) => results[role]),
  );
  if (img0.width !== img1.width || img0.height !== img1.height) {
    throw new Error(`The feature textures differ in size (${img0.width}×${img0.height} vs ${img1.width}×${img1.height})`);
  }
  let geometry = decoded.geometry;
  if (!decoded.uv) {
    const pre = decoded.implicit;
    geometry = pre && pre.width === img0.width && pre.height === img0.height
      ? pre.geometry
      : implicitTexels(geometry, img0.width, img0.height, patch);
  }
  state.deferred.setVariant({
    geometry,
    feat0: featureTexture(img0),
    feat1: featureTexture(img1),
    atlasSize: [img0.width, img0.height],
    mlp,
  });
  const tDecoded = performance.now();
  state.mlp = mlp;
  state.installed = manifest.variant.id;
  state.bytes = bytes;
  showManifest(manifest);
  ui.setText('bytes', `${bytes.toLocaleString('en-US')} bytes (${ui.formatBytes(bytes)})`, bytes);

  if (!state.camera) {
    const { cam, fixed } = initialCamera(manifest, cameras);
    setCanvasSize(cam.width, cam.height);
    state.camera = cam;
    if (!fixed) {
      state.controls = new ViewControls(state.renderer.domElement, cam, {
        sceneType: manifest.type,
        cameras,
        onChange: () => { state.camera = state.controls.get(); requestRender(); },
        onStart: () => { state.interacting = true; schedule(); },
        onEnd: () => { state.interacting = false; },
      });
    }
  }
  ui.hideLoad();
  // the first frame, really rendered
  state.deferred.render(state.camera);
  state.deferred.sync();
  const latency = performance.now() - t0;
  ui.setText('latency', `${Math.round(latency)} ms`, latency.toFixed(1));
  // the parts of the latency (they sum to latency_ms): manifest request, blob download
  // (with the camera list, in parallel), decoding + GPU upload, the first frame drawn
  const parts = {
    manifest_ms: tManifest - t0,
    download_ms: tFetched - tManifest,
    decode_ms: tDecoded - tFetched,
    render_ms: latency - (tDecoded - t0),
  };
  // when each blob was requested, arrived (verified) and was decoded, from the request (ms)
  const blobs = Object.fromEntries(Object.entries(timing).map(([role, t]) => [role, {
    requested_ms: t.requested - t0,
    arrived_ms: t.arrived - t0,
    decoded_ms: t.decoded === undefined ? null : t.decoded - t0,
    bytes: Number(manifest.assets[role].size) || 0,
  }]));
  const detail = { latency_ms: latency, bytes, variant: manifest.variant.id, width: state.deferred.width, parts, blobs };
  document.body.classList.remove('no-frame');
  performance.mark('nerfhub:first-frame');
  emit('nerfhub:first-frame', detail);
  const now = performance.now();
  state.firstFrameAt = now;
  state.lastFrameEnd = now;
  state.emaMs = null;
  state.lastFpsEvent = now;
  state.measureUntil = now + FPS_WINDOW_MS;
  if (initial && state.bench === 'on') {
    state.measureUntil = now;
    resolveReady(detail);
    setTimeout(() => runBenchmark().catch(() => {}), 0);
    return;
  }
  resolveReady(detail);
  schedule();
}

function setCanvasSize(w, h) {
  state.canvasSize = [w, h];
  state.renderer.setSize(w, h, false);
  const canvas = state.renderer.domElement;
  canvas.style.aspectRatio = `${w} / ${h}`;
  canvas.style.maxWidth = `${Math.max(w, 400)}px`;
  document.getElementById('canvas-size').textContent = `${w}×${h}`;
}

// -- benchmark --------------------------------------------------------------------------
async function sceneWidths() {
  try {
    const doc = await getJSON('/scenes', { cache: 'no-cache' });
    const entry = (doc.scenes || []).find((s) => s.name === state.scene);
    if (entry && Array.isArray(entry.widths) && entry.widths.length) return entry.widths.map(Number);
  } catch { /* fall back to the variant's width */ }
  return [state.manifest.variant.width];
}

function maybeAutoBenchmark() {
  if (state.bench !== 'auto' || state.benchRunning || state.autoBenchDone) return;
  state.autoBenchDone = true;
  const m = state.manifest;
  if (!m || !m.decision || !m.decision.benchmark_wanted) return;
  if (recordedRun(state.device.id)) return;
  runBenchmark().catch(() => {});
}

async function runBenchmark() {
  if (state.benchRunning) return state.benchRunning;
  if (!state.deferred || !state.mlp) throw new Error('Nothing is loaded to benchmark yet');
  const button = document.getElementById('bench-run');
  const job = (async () => {
    button.disabled = true;
    const size = parseSize(params.get('benchsize'), 'benchsize')
      || DEFAULT_SIZE[state.manifest.type] || [800, 800];
    const widths = [...new Set([...(await sceneWidths()), state.manifest.variant.width])].sort((a, b) => a - b);
    const mlp = state.mlp;
    let result;
    try {
      result = await measure({
        deferred: state.deferred,
        camera: state.camera,
        widths,
        size,
        // frames drawn to the canvas, as the fps readout times them (bench.js)
        present: (w, h) => {
          const old = state.canvasSize;
          setCanvasSize(w, h);
          return () => { if (old) setCanvasSize(old[0], old[1]); };
        },
        onProgress: (f, text) => ui.benchProgress(f, text),
      });
    } finally {
      state.deferred.setMLP(mlp);
    }
    const report = {
      scene_type: state.manifest.type,
      fps: result.fps,
      duration_s: result.duration_s,
      canvas: size,
      user_agent: userAgentLabel(),
    };
    const { status, response } = await postReport(state.device.id, report);
    const table = Object.entries(result.fps).map(([w, f]) => `W${w} ${f.toFixed(2)}`).join(', ');
    const verdict = status === 200 ? 'accepted' : status === 422 ? 'rejected as an outlier'
      : `not recorded (HTTP ${status}${response && response.error ? `: ${response.error.message}` : ''})`;
    ui.benchProgress(1, `${table} fps at ${size[0]}×${size[1]} in ${result.duration_s.toFixed(1)} s — ${verdict}`);
    if (status === 200 || status === 422) {
      recordRun(state.device.id, { at: new Date().toISOString(), report, status, frames: result.frames });
    }
    const detail = { device_class: state.device.id, report, status, response };
    emit('nerfhub:benchmark', detail);
    return detail;
  })();
  state.benchRunning = job;
  try {
    return await job;
  } catch (e) {
    ui.benchProgress(0, `benchmark failed: ${e.message}`);
    emit('nerfhub:error', { message: `benchmark failed: ${e.message}` });
    throw e;
  } finally {
    state.benchRunning = null;
    button.disabled = false;
    requestRender();
  }
}

// -- capture ----------------------------------------------------------------------------
function base64(bytes) {
  let s = '';
  const CH = 0x8000;
  for (let i = 0; i < bytes.length; i += CH) s += String.fromCharCode.apply(null, bytes.subarray(i, i + CH));
  return btoa(s);
}

async function capture() {
  await ready;
  if (state.benchRunning) await state.benchRunning.catch(() => {});
  const [w, h] = state.canvasSize;
  // the canvas keeps its last frame (preserveDrawingBuffer), which is the current view
  // unless a render is pending: drawing it again is a whole frame's work in SwiftShader
  if (state.dirty) state.deferred.render(state.camera);
  const rgba = state.deferred.readFrame(w, h);
  return { width: w, height: h, rgba: base64(rgba) };
}

// -- start ------------------------------------------------------------------------------
async function listScenes() {
  let links = [];
  try {
    const doc = await getJSON('/scenes');
    links = (doc.scenes || []).map((s) => ({ href: `/?scene=${encodeURIComponent(s.name)}`, text: `${s.name} (${s.type})` }));
  } catch (e) {
    const err = new Error(`No scene given (add ?scene=NAME), and the scene list could not be read: ${e.message}`);
    throw err;
  }
  const err = new Error(links.length
    ? 'No scene given: add ?scene=NAME to the address, or pick one of these scenes:'
    : 'No scene given (add ?scene=NAME), and the server has no scenes yet.');
  err.links = links;
  throw err;
}

function createRenderer() {
  const canvas = document.getElementById('view');
  const gl = canvas.getContext('webgl2', {
    antialias: false, alpha: false, depth: true, stencil: false,
    premultipliedAlpha: false, preserveDrawingBuffer: true, powerPreference: 'high-performance',
  });
  if (!gl) throw new Error('This browser has no WebGL2: the nerfhub viewer needs a WebGL2-capable browser and GPU (or a software renderer).');
  const renderer = new THREE.WebGLRenderer({ canvas, context: gl, antialias: false, preserveDrawingBuffer: true });
  renderer.outputColorSpace = THREE.LinearSRGBColorSpace;
  renderer.toneMapping = THREE.NoToneMapping;
  canvas.addEventListener('webglcontextlost', (e) => {
    e.preventDefault();
    fail(new Error('The WebGL context was lost (the GPU was reset or ran out of memory); reload the page.'));
  });
  return renderer;
}

async function start() {
  preloadDecoders(); // the Draco decoder loads while the manifest and the blobs do
  const qtolIn = document.getElementById('qtol');
  const fpsIn = document.getElementById('fps-target');
  if (params.get('qtol') !== null) qtolIn.value = params.get('qtol');
  if (params.get('fps') !== null) fpsIn.value = params.get('fps');
  if (!state.scene) await listScenes();
  document.title = `${state.scene} · nerfhub`;
  document.getElementById('scene-name').textContent = state.scene;
  if (!['auto', 'on', 'off'].includes(state.bench)) throw new Error(`bench=${state.bench}: expected auto, on or off`);
  const settle = settleMs(params.get('settle'));
  state.renderer = createRenderer();
  state.deferred = new DeferredRenderer(state.renderer);
  state.device = deviceClass(state.renderer.getContext(), params.get('device'));
  window.nerfhub.deviceClass = state.device.id;
  ui.setText('device', `${state.device.id} — ${state.device.label}`, state.device.id);
  const prior = recordedRun(state.device.id);
  if (prior) ui.benchProgress(1, `last run ${prior.at}: ${Object.entries(prior.report.fps).map(([w, f]) => `W${w} ${Number(f).toFixed(2)}`).join(', ')} fps`);

  const apply = () => {
    if (!state.scene || !state.deferred) return;
    state.pinned = null; // the user's new context decides now
    load().catch(fail);
  };
  document.getElementById('controls').addEventListener('submit', (e) => { e.preventDefault(); apply(); });
  qtolIn.addEventListener('change', apply);
  fpsIn.addEventListener('change', apply);
  document.getElementById('bench-run').addEventListener('click', () => { runBenchmark().catch(() => {}); });
  // settle=MS: the first request no sooner than MS after the navigation began, so that the
  // page's own start-up (its module and decoder compiles, the GPU process's first frames,
  // the new tab's previous document torn down 1 s after the commit) is over when the
  // measured request goes out (nerfhub bench e2e; README)
  if (settle > performance.now()) await new Promise((r) => setTimeout(r, settle - performance.now()));
  await load({ pinned: state.pinned, initial: true });
}

window.nerfhub = {
  ready,
  manifest: null,
  deviceClass: null,
  capture,
  runBenchmark,
  requestRender,
};

start().catch(fail);
