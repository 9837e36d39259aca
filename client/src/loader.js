// Talking to the nerfhub server: the negotiated manifest, the cameras, the immutable blobs
// (streamed with progress, sha256-verified with Web Crypto) and their decoding.
import { BufferAttribute } from 'three';
import { DRACOLoader } from 'three/addons/loaders/DRACOLoader.js';

export const DRACO_PATH = '/client/node_modules/three/examples/jsm/libs/draco/';
export const ROLES = ['geometry', 'feat0', 'feat1', 'mlp'];

/** An error answered by the server: keeps its HTTP status and message. */
export class ServerError extends Error {
  constructor(status, message, url) {
    super(`The server answered ${status} for ${url}: ${message}`);
    this.status = status;
    this.serverMessage = message;
    this.url = url;
  }
}

async function serverError(resp, url) {
  let message = resp.statusText || 'error';
  try {
    const body = await resp.json();
    if (body && body.error && body.error.message) message = body.error.message;
  } catch { /* not JSON */ }
  return new ServerError(resp.status, message, url);
}

export async function getJSON(url, options = {}) {
  let resp;
  try {
    resp = await fetch(url, options);
  } catch (e) {
    throw new Error(`Could not reach the server for ${url}: ${e.message}`);
  }
  if (!resp.ok) throw await serverError(resp, url);
  try {
    return await resp.json();
  } catch (e) {
    throw new Error(`The server's answer for ${url} is not JSON: ${e.message}`);
  }
}

/**
 * GET /scenes/{name} with the context headers.
 * @param {{device?: string, qtol?: string|number, fps?: string|number, variant?: string}} ctx
 */
export function fetchManifest(scene, ctx) {
  const headers = {};
  if (ctx.device) headers['NeRF-Device-Class'] = ctx.device;
  if (ctx.qtol !== undefined && ctx.qtol !== null && ctx.qtol !== '') headers['NeRF-Quality-Tolerance'] = String(ctx.qtol);
  if (ctx.fps !== undefined && ctx.fps !== null && ctx.fps !== '') headers['NeRF-FPS-Target'] = String(ctx.fps);
  let url = `/scenes/${encodeURIComponent(scene)}`;
  if (ctx.variant) url += `?variant=${encodeURIComponent(ctx.variant)}`;
  return getJSON(url, { headers, cache: 'no-cache' });
}

export function hex(buffer) {
  return Array.from(new Uint8Array(buffer), (b) => b.toString(16).padStart(2, '0')).join('');
}

/** The blob whose decoding takes longest, fetched alone first (Draco geometry: ~150 ms
 * for lego's 133k triangles in this machine's Chromium, a PNG ~15 ms, the MLP's JSON
 * ~0.5 ms), and the rest. */
export const FIRST_ROLES = ['geometry'];
export const LATER_ROLES = ['feat0', 'feat1', 'mlp'];

/**
 * The moment to request the later blobs, while the first ones still download: when the
 * geometry's remaining bytes, at the rate its bytes have come in so far, would take no
 * longer than `leadMs` (about one round trip), so the later bytes start arriving as the
 * geometry's last ones do and the link never idles. The geometry then arrives alone and
 * decodes while the textures download, instead of all four arriving together and the
 * geometry's decode coming after the last byte. Pure: (received, size, msSinceFirstByte,
 * bytesOfFirstChunk) -> boolean; the rate ignores the first chunk, which arrived at once.
 */
export function startLater(received, size, elapsedMs, firstChunk, leadMs) {
  if (received >= size) return true;
  const counted = received - firstChunk;
  if (elapsedMs <= 0 || counted <= 0) return false;
  const rate = counted / elapsedMs; // bytes per ms
  return (size - received) / rate <= leadMs;
}

/**
 * Fetch the manifest's four blobs; `onProgress(received, total)` as bytes arrive. The
 * geometry is requested at once, the textures and the MLP when `startLater` says (with
 * `leadMs`, the caller's round-trip estimate; 0 waits for the geometry's last byte) or at
 * the latest when the geometry has arrived. Verifies every blob's sha256;
 * `onBlob(role, ArrayBuffer)` is called as soon as one is verified (the viewer starts
 * decoding it while the others still download) and what it returns is kept. Returns
 * {buffers: {role: ArrayBuffer}, bytes, results: {role: onBlob's answer}, timing: {role:
 * {requested, arrived, decoded}}} (performance.now() when the blob was requested, verified
 * and when onBlob's promise settled well; decoded is absent until then).
 */
export async function fetchAssets(manifest, onProgress = () => {}, onBlob = null, { leadMs = 0 } = {}) {
  const assets = manifest.assets || {};
  for (const role of ROLES) {
    if (!assets[role] || !assets[role].url) throw new Error(`The manifest lacks the ${role} asset`);
  }
  const total = ROLES.reduce((s, r) => s + (Number(assets[r].size) || 0), 0);
  const got = Object.fromEntries(ROLES.map((r) => [r, 0]));
  const report = () => onProgress(ROLES.reduce((s, r) => s + got[r], 0), total);
  report();
  let release;
  const laterGo = new Promise((resolve) => { release = resolve; });
  const geometrySize = Number(assets.geometry.size) || 0;
  let firstAt = null;
  let firstChunk = 0;
  const watchGeometry = (n) => {
    const now = performance.now();
    if (firstAt === null) { firstAt = now; firstChunk = n; }
    if (startLater(n, geometrySize, now - firstAt, firstChunk, leadMs)) release();
  };
  const one = async (role) => {
    const a = assets[role];
    if (LATER_ROLES.includes(role)) {
      await laterGo;
      if (settled) return [role, null, null]; // another blob failed first: nothing to fetch
    }
    timing[role] = { requested: performance.now() };
    let resp;
    try {
      resp = await fetch(a.url);
    } catch (e) {
      throw new Error(`Could not download the ${role} asset (${a.url}): ${e.message}`);
    }
    if (!resp.ok) throw await serverError(resp, a.url);
    const chunks = [];
    let n = 0;
    if (resp.body && resp.body.getReader) {
      const reader = resp.body.getReader();
      for (;;) {
        const { done, value } = await reader.read();
        if (done) break;
        chunks.push(value);
        n += value.byteLength;
        got[role] = n;
        report();
        if (role === 'geometry') watchGeometry(n);
      }
    } else {
      const buf = new Uint8Array(await resp.arrayBuffer());
      chunks.push(buf);
      n = buf.byteLength;
      got[role] = n;
      report();
    }
    if (role === 'geometry') release(); // arrived (or no streaming body): the rest now
    const bytes = new Uint8Array(n);
    let off = 0;
    for (const c of chunks) { bytes.set(c, off); off += c.byteLength; }
    if (!crypto.subtle) throw new Error('Web Crypto (crypto.subtle) is unavailable: the page must be served from a secure context');
    const digest = hex(await crypto.subtle.digest('SHA-256', bytes));
    if (digest !== String(a.sha256).toLowerCase()) {
      const err = new Error(`The ${role} asset failed its integrity check: expected sha256 ${a.sha256}, got ${digest}`);
      err.kind = 'hash';
      throw err;
    }
    timing[role].arrived = performance.now();
    const result = onBlob ? onBlob(role, bytes.buffer) : null;
    if (result && typeof result.then === 'function') {
      // a decode that fails before the others have arrived must not be an unhandled rejection
      result.then(() => { timing[role].decoded = performance.now(); }, () => {});
    } else {
      timing[role].decoded = timing[role].arrived;
    }
    return [role, bytes.buffer, result];
  };
  const timing = {};
  let settled = false;
  let done;
  try {
    done = await Promise.all(ROLES.map(one));
  } finally {
    settled = true;
    release(); // a failed geometry must not leave the textures waiting forever
  }
  return {
    buffers: Object.fromEntries(done.map(([r, b]) => [r, b])),
    bytes: ROLES.reduce((s, r) => s + got[r], 0),
    results: Object.fromEntries(done.map(([r, , x]) => [r, x])),
    timing,
  };
}

let draco = null;
function dracoLoader() {
  if (!draco) {
    draco = new DRACOLoader();
    draco.setDecoderPath(DRACO_PATH);
  }
  return draco;
}

/** Fetch and compile the Draco decoder (WASM, in its worker) now, while the manifest and
 * the blobs are still on their way, instead of when the geometry has arrived. */
export function preloadDecoders() {
  try {
    dracoLoader().preload();
  } catch { /* decodeGeometry reports a decoder that cannot load */ }
}

/** The decoding of one verified blob, by role: Draco, PNG, PNG, JSON. */
export function decodeBlob(role, buffer) {
  if (role === 'geometry') return decodeGeometry(buffer);
  if (role === 'mlp') return Promise.resolve().then(() => decodeMLP(buffer));
  return decodePNG(buffer, role);
}

/** Draco bytes -> BufferGeometry with position and uv (uv is absent for qt 0 geometry,
 * whose triangles address the atlas implicitly: see implicitTexels). */
export function decodeGeometry(buffer) {
  return new Promise((resolve, reject) => {
    const fail = (e) => reject(new Error(`Could not decode the geometry (Draco): ${e && e.message ? e.message : e}`));
    try {
      dracoLoader().parse(buffer, (geometry) => {
        if (!geometry.getAttribute('position')) {
          fail(new Error('the mesh lacks positions'));
          return;
        }
        resolve(geometry);
      }, fail);
    } catch (e) {
      fail(e);
    }
  });
}

/**
 * Implicit texel addressing (docs/formats.md; geometry without texture coordinates, qt 0):
 * the decoded mesh's triangle k samples texel k of the width x height atlas, row
 * floor(k / width) from the top, column k % width. Returns the geometry unshared (three
 * vertices per triangle, in the decoder's triangle order) with those UVs.
 */
export function implicitTexels(geometry, width, height) {
  const g = geometry.index ? geometry.toNonIndexed() : geometry;
  const n = g.getAttribute('position').count;
  const faces = Math.floor(n / 3);
  if (faces > width * height) {
    throw new Error(`The geometry has ${faces} triangles, more than the ${width}×${height} atlas has texels`);
  }
  const uv = new Float32Array(n * 2);
  for (let k = 0; k < faces; k++) {
    const u = ((k % width) + 0.5) / width;
    const v = 1 - (Math.floor(k / width) + 0.5) / height;
    for (let j = 6 * k; j < 6 * k + 6; j += 2) { uv[j] = u; uv[j + 1] = v; }
  }
  g.setAttribute('uv', new BufferAttribute(uv, 2));
  return g;
}

/** PNG bytes -> ImageBitmap, unpremultiplied, no colour conversion (features live in alpha too). */
export async function decodePNG(buffer, role) {
  try {
    const blob = new Blob([buffer], { type: 'image/png' });
    return await createImageBitmap(blob, {
      premultiplyAlpha: 'none',
      colorSpaceConversion: 'none',
      imageOrientation: 'none',
    });
  } catch (e) {
    throw new Error(`Could not decode the ${role} texture (PNG): ${e.message || e}`);
  }
}

/** MLP JSON bytes -> the MobileNeRF record. */
export function decodeMLP(buffer) {
  let obj;
  try {
    obj = JSON.parse(new TextDecoder().decode(buffer));
  } catch (e) {
    throw new Error(`Could not decode the MLP (JSON): ${e.message}`);
  }
  for (const k of ['0_weights', '0_bias', '1_weights', '1_bias', '2_weights', '2_bias']) {
    if (!(k in obj)) throw new Error(`Could not decode the MLP: it lacks ${k}`);
  }
  return obj;
}
