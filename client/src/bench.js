// The smoothness benchmark (paper §3.2.1: "less than one minute for each device"): for
// each model width, render the loaded scene (G-buffer + MLP pass, random weights of that
// width: the cost does not depend on the values) at the benchmark canvas size, each frame
// forced to complete with a 1-pixel readPixels (gl.finish does not wait under
// SwiftShader: docs/facts.md), without the vsync cap; median fps per width; POST /api/lut/{class}.
import * as THREE from 'three';
import { randomMLP } from './renderer.js';

export const BENCH_KEY_PREFIX = 'nerfhub.bench.';
/** Whole run budget (s): widths share it; a width always gets at least MIN_FRAMES. */
export const BUDGET_S = 36;
export const PER_WIDTH_S = 6;
export const MIN_FRAMES = 2;
export const MAX_FRAMES = 240;

export function benchKey(deviceClass) { return BENCH_KEY_PREFIX + deviceClass; }

export function recordedRun(deviceClass) {
  try {
    const s = localStorage.getItem(benchKey(deviceClass));
    return s ? JSON.parse(s) : null;
  } catch { return null; }
}

/** A short browser label for the report ("Chrome 126 Linux"). */
export function userAgentLabel() {
  const ua = navigator.userAgent || '';
  let name = 'browser';
  let m;
  if ((m = /Edg\/(\d+)/.exec(ua))) name = `Edge ${m[1]}`;
  else if ((m = /(?:Chrome|Chromium)\/(\d+)/.exec(ua))) name = `${/Headless/.test(ua) ? 'HeadlessChrome' : 'Chrome'} ${m[1]}`;
  else if ((m = /Firefox\/(\d+)/.exec(ua))) name = `Firefox ${m[1]}`;
  else if ((m = /Version\/(\d+).*Safari/.exec(ua))) name = `Safari ${m[1]}`;
  let os = '';
  if (/Android/.test(ua)) os = 'Android';
  else if (/iPhone|iPad/.test(ua)) os = 'iOS';
  else if (/Windows/.test(ua)) os = 'Windows';
  else if (/Mac OS X/.test(ua)) os = 'macOS';
  else if (/CrOS/.test(ua)) os = 'ChromeOS';
  else if (/Linux/.test(ua)) os = 'Linux';
  return `${name} ${os}`.trim().slice(0, 200);
}

function median(xs) {
  const s = [...xs].sort((a, b) => a - b);
  const n = s.length;
  return n % 2 ? s[(n - 1) / 2] : (s[n / 2 - 1] + s[n / 2]) / 2;
}

const tick = () => new Promise((r) => setTimeout(r, 0));

const nextFrame = () => new Promise((r) => requestAnimationFrame(r));

/**
 * Measure fps per width.
 *
 * With `present`, every frame is drawn to the canvas in an animation-frame loop and timed
 * from the last frame's end to its own, as the viewer's fps readout times the frames a
 * user sees: the compositor's work and the wait for the next animation frame included.
 * Timed offscreen instead (the render and its readback alone), the rates come out about
 * twice what the viewer then shows, and the LUT would promise frame rates no load reaches.
 * @param {object} o
 * @param {import('./renderer.js').DeferredRenderer} o.deferred the viewer's renderer (its
 *   scene is drawn; its MLP is restored afterwards from o.restoreMLP)
 * @param {object} o.camera the viewer camera {c2w, fx, fy, cx, cy, width, height}
 * @param {number[]} o.widths model widths to measure
 * @param {[number, number]} o.size benchmark canvas
 * @param {((w: number, h: number) => (() => void)) | null} o.present sizes the canvas to
 *   the benchmark's and returns what restores it; null times offscreen
 * @param {(fraction: number, text: string) => void} o.onProgress
 * @returns {Promise<{fps: Object<string, number>, duration_s: number, frames: Object<string, number>}>}
 */
export async function measure({ deferred, camera, widths, size, present = null, onProgress = () => {} }) {
  const [bw, bh] = size;
  const sx = bh / camera.height;
  const cam = {
    c2w: camera.c2w,
    fx: camera.fx * sx,
    fy: camera.fy * sx,
    cx: bw / 2 + (camera.cx - camera.width / 2) * sx,
    cy: bh / 2 + (camera.cy - camera.height / 2) * sx,
    width: bw,
    height: bh,
  };
  const target = present ? null : new THREE.WebGLRenderTarget(bw, bh, {
    type: THREE.UnsignedByteType,
    minFilter: THREE.NearestFilter,
    magFilter: THREE.NearestFilter,
    generateMipmaps: false,
    depthBuffer: false,
  });
  const restore = present ? present(bw, bh) : null;
  const t0 = performance.now();
  const deadline = t0 + BUDGET_S * 1000;
  const fps = {};
  const frames = {};
  try {
    onProgress(0, `compiling, ${bw}×${bh}…`);
    await tick();
    deferred.setMLP(randomMLP(widths[0], 1));
    deferred.render(cam, target); // warm-up: program link, G-buffer allocation
    deferred.sync(target);
    for (let k = 0; k < widths.length; k++) {
      const w = widths[k];
      deferred.setMLP(randomMLP(w, 1 + k));
      const left = widths.length - k;
      const slot = Math.max(0, Math.min(PER_WIDTH_S * 1000, (deadline - performance.now()) / left));
      const start = performance.now();
      const rates = [];
      let lastEnd = null;
      for (;;) {
        if (present) await nextFrame();
        const a = performance.now();
        deferred.render(cam, target);
        deferred.sync(target);
        const end = performance.now();
        // presented: end to end (the first frame of a width has no predecessor of its MLP)
        const dt = present ? (lastEnd === null ? null : end - lastEnd) : end - a;
        lastEnd = end;
        if (dt !== null) rates.push(1000 / Math.max(dt, 1e-3));
        const spent = performance.now() - start;
        const shown = rates.length ? median(rates).toFixed(2) : '…';
        onProgress((k + Math.min(1, spent / Math.max(slot, 1))) / widths.length,
          `width ${w}: ${rates.length} frames, ${shown} fps`);
        if (!present) await tick();
        if (rates.length >= MAX_FRAMES) break;
        if (rates.length >= MIN_FRAMES && performance.now() - start >= slot) break;
      }
      fps[String(w)] = Math.min(1000, Math.max(0.001, Number(median(rates).toFixed(3))));
      frames[String(w)] = rates.length;
    }
  } finally {
    target?.dispose();
    restore?.();
  }
  const duration = (performance.now() - t0) / 1000;
  onProgress(1, `done in ${duration.toFixed(1)} s`);
  return { fps, frames, duration_s: Number(duration.toFixed(3)) };
}

/** POST the report; returns {status, response}. */
export async function postReport(deviceClass, report) {
  let resp;
  try {
    resp = await fetch(`/api/lut/${encodeURIComponent(deviceClass)}`, {
      method: 'POST',
      headers: { 'Content-Type': 'application/json' },
      body: JSON.stringify(report),
    });
  } catch (e) {
    throw new Error(`Could not post the benchmark report: ${e.message}`);
  }
  let body = null;
  try { body = await resp.json(); } catch { /* not JSON */ }
  return { status: resp.status, response: body };
}

export function recordRun(deviceClass, entry) {
  try { localStorage.setItem(benchKey(deviceClass), JSON.stringify(entry)); } catch { /* storage disabled */ }
}
