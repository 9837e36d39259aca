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

/** The blob whose decoding takes longest, fetched alone first (Draco geometry decodes an
 * order of magnitude slower than a PNG, the MLP's JSON is negligible), and the rest. */
export const FIRST_ROLES = ['geometry'];
export const LATER_ROLES = ['feat0', 'feat1', 'mlp'];

/** How many leading bytes of a blob `fetchAssets` hands to `onHead` (a PNG's signature and
 * IHDR chunk, with its width and height, are the first 24). */
export const HEAD_BYTES = 64;

/** The first `n` bytes of `chunks` (Uint8Arrays, in order) as one Uint8Array. */
function concat(chunks, n) {
  const out = new Uint8Array(n);
  let off = 0;
  for (const c of chunks) {
    if (off >= n) break;
    const part = c.byteLength <= n - off ? c : c.subarray(0, n - off);
    out.set(part, off);
    off += part.byteLength;
  }
  return out;
}

/** A PNG's width and height from its first 24 bytes (signature, then the IHDR chunk), or
 * null where they are not a PNG's. Pure. */
export function pngSize(bytes) {
  const sig = [0x89, 0x50, 0x4e, 0x47, 0x0d, 0x0a, 0x1a, 0x0a];
  if (!bytes || bytes.byteLength < 24 || sig.some((b, i) => bytes[i] !== b)) return null;
  if (String.fromCharCode(bytes[12], bytes[13], bytes[14], bytes[15]) !== 'IHDR') return null;
  const view = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
  const width = view.getUint32(16);
  const height = view.getUint32(20);
  return width > 0 && height > 0 ? { width, height } : null;
}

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
 * the latest when the geometry has arrived. `onHead(role, Uint8Array)` is called once per
 * blob with its first HEAD_BYTES bytes (fewer for a smaller blob) as soon as they are in
 * (unverified: a header to plan with, e.g. the atlas size of a PNG). Verifies every blob's sha256;
 * `onBlob(role, ArrayBuffer)` is called as soon as one is verified (the viewer starts
 * decoding it while the others still download) and what it returns is kept. Returns
 * {buffers: {role: ArrayBuffer}, bytes, results: {role: onBlob's answer}, timing: {role:
 * {requested, arrived, decoded}}} (performance.now() when the blob was requested, verified
 * and when onBlob's promise settled well; decoded is absent until then).
 */
export async function fetchAssets(manifest, onProgress = () => {}, onBlob = null, { leadMs = 0, onHead = null } = {}) {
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
    let headed = false;
    const head = () => {
      if (headed || !onHead) return;
      headed = true;
      onHead(role, concat(chunks, Math.min(n, HEAD_BYTES)));
    };
    if (resp.body && resp.body.getReader) {
      const reader = resp.body.getReader();
      for (;;) {
        const { done, value } = await reader.read();
        if (done) break;
        chunks.push(value);
        n += value.byteLength;
        got[role] = n;
        report();
        if (n >= HEAD_BYTES) head();
        if (role === 'geometry') watchGeometry(n);
      }
    } else {
      const buf = new Uint8Array(await resp.arrayBuffer());
      chunks.push(buf);
      n = buf.byteLength;
      got[role] = n;
      report();
    }
    head(); // a blob smaller than HEAD_BYTES, or no streaming body
    if (role === 'geometry') release(); // arrived (or no streaming body): the rest now
    const bytes = concat(chunks, n);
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
    // one worker: a load decodes one geometry, and it must go to the worker that
    // warmDecoders started (a second would start cold: its own WASM instance)
    draco.setWorkerLimit(1);
  }
  return draco;
}

/** One triangle, Draco-encoded (DracoPy 1.x `encode` of (0,0,0), (1,0,0), (0,1,0)): what
 * warmDecoders decodes to start the decoder's worker. */
const WARMUP_DRC = 'RFJBQ08CAgEBAAAAAwEAAQAAAQf/AREB/wAAAQAJAwAAAgABAQADA1UVrSoDBHCBMRAAAAAA/z8AAAAAAAAAAAAAAAAAAAAAgD8O';

/** Fetch the Draco decoder's code (its JS and WASM) now, while the manifest is on its way. */
export function preloadDecoders() {
  try {
    dracoLoader().preload();
  } catch { /* decodeGeometry reports a decoder that cannot load */ }
}

let warming = null;

/**
 * Start the Draco decoder's worker now, while the geometry downloads: decode one triangle,
 * which creates the worker and instantiates its WASM there — otherwise both happen when the
 * geometry has arrived (three's DRACOLoader creates workers at the first parse; a warm
 * decoder decodes a large mesh in about half the time). Call it once the manifest has
 * arrived: earlier, its CPU time slows the page's own start and the manifest request. Once per page; returns a promise of
 * whether the decoder is warm (never rejects: decodeGeometry reports a decoder that cannot load).
 */
export function warmDecoders() {
  if (!warming) {
    try {
      const bin = Uint8Array.from(atob(WARMUP_DRC), (c) => c.charCodeAt(0));
      warming = decodeGeometry(bin.buffer).then(() => true, () => false);
    } catch {
      warming = Promise.resolve(false);
    }
  }
  return warming;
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
 * the decoded mesh's triangle k takes patch slot k of the width x height atlas, whose
 * triangles own patches of `patch` texels a side (the manifest's `patch`). Two triangles
 * share a block of patch rows x (patch + 1) columns, blocks row by row; the even triangle's
 * corners are (a, a), (a + L, a), (a, a + L) in block texels (x right, y down), with
 * a = 1/4, L = patch - 3/4 (a = 1/2, L = 0 for one texel per triangle: texel k), the odd
 * one's reflected through the block centre. Vertex i of a triangle, counted from its
 * smallest index, gets corner i, so a point's texel follows from the triangle's index and
 * its barycentrics. Returns the
 * geometry unshared (three vertices per triangle, in the decoder's order) with those UVs.
 */
export function implicitTexels(geometry, width, height, patch = 1) {
  if (geometry.index) {
    // every triangle starts at its smallest index (orientation kept): the corner its
    // patch's first corner goes to (docs/formats.md, the encoder's canonical_faces)
    const idx = geometry.index.array;
    const turned = new Uint32Array(idx.length);
    for (let t = 0; t < idx.length; t += 3) {
      const a = idx[t], b = idx[t + 1], c = idx[t + 2];
      const r = a <= b && a <= c ? 0 : (b <= c ? 1 : 2);
      turned[t] = idx[t + r]; turned[t + 1] = idx[t + (r + 1) % 3]; turned[t + 2] = idx[t + (r + 2) % 3];
    }
    geometry.setIndex(new BufferAttribute(turned, 1));
  }
  const g = geometry.index ? geometry.toNonIndexed() : geometry;
  const n = g.getAttribute('position').count;
  const faces = Math.floor(n / 3);
  const k = patch;
  if (!Number.isInteger(k) || k < 1) throw new Error(`Invalid texel patch size ${patch}`);
  const perRow = Math.floor(width / (k + 1));
  const capacity = 2 * perRow * Math.floor(height / k);
  if (faces > capacity) {
    throw new Error(`The geometry has ${faces} triangles, more than the ${width}×${height} atlas holds with ${k}×${k}-texel patches (${capacity})`);
  }
  const a = k === 1 ? 0.5 : 0.25;
  const len = k === 1 ? 0 : k - 0.75;
  const even = [a, a, a + len, a, a, a + len];
  const uv = new Float32Array(n * 2);
  for (let t = 0; t < faces; t++) {
    const b = t >> 1;
    const x0 = (b % perRow) * (k + 1);
    const y0 = Math.floor(b / perRow) * k;
    const odd = t & 1;
    for (let i = 0; i < 3; i++) {
      const x = odd ? k + 1 - even[2 * i] : even[2 * i];
      const y = odd ? k - even[2 * i + 1] : even[2 * i + 1];
      uv[6 * t + 2 * i] = (x0 + x) / width;
      uv[6 * t + 2 * i + 1] = 1 - (y0 + y) / height;
    }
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
