// Cameras in nerfhub's convention (docs/formats.md "Cameras"): c2w 4x4 rows, OpenGL axes
// (looks along -Z, +Y up), pinhole intrinsics in pixels, pixel centres at +0.5; and the
// interactive controls (orbit for 360° scenes, bounded pan / small rotation for
// forward-facing ones).
import * as THREE from 'three';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';

/** A camera record from GET /scenes/NAME/cameras -> the renderer's camera. */
export function fromRecord(rec) {
  return {
    c2w: rec.c2w.map((r) => r.slice()),
    fx: Number(rec.fx), fy: Number(rec.fy), cx: Number(rec.cx), cy: Number(rec.cy),
    width: Number(rec.width), height: Number(rec.height),
  };
}

/** The same camera on a width x height canvas (square pixels, fit by height, centred). */
export function resized(cam, width, height) {
  if (cam.width === width && cam.height === height) return { ...cam };
  const s = height / cam.height;
  return {
    c2w: cam.c2w,
    fx: cam.fx * s, fy: cam.fy * s,
    cx: width / 2 + (cam.cx - cam.width / 2) * s,
    cy: height / 2 + (cam.cy - cam.height / 2) * s,
    width, height,
  };
}

function matrixOf(c2w) {
  const m = new THREE.Matrix4();
  m.set(...c2w[0], ...c2w[1], ...c2w[2], ...(c2w[3] || [0, 0, 0, 1]));
  return m;
}

function rowsOf(m) {
  const e = m.elements; // column-major
  return [0, 1, 2, 3].map((r) => [e[r], e[4 + r], e[8 + r], e[12 + r]]);
}

const col = (c2w, j) => new THREE.Vector3(c2w[0][j], c2w[1][j], c2w[2][j]);

function dominantAxis(v) {
  const a = [Math.abs(v.x), Math.abs(v.y), Math.abs(v.z)];
  const i = a.indexOf(Math.max(...a));
  const out = new THREE.Vector3();
  out.setComponent(i, Math.sign(v.getComponent(i)) || 1);
  return out;
}

/** The mean camera pose of a set of c2w (forward-facing scenes). */
export function meanPose(c2ws) {
  const pos = new THREE.Vector3(), back = new THREE.Vector3(), up = new THREE.Vector3();
  for (const m of c2ws) { pos.add(col(m, 3)); back.add(col(m, 2)); up.add(col(m, 1)); }
  pos.divideScalar(c2ws.length);
  back.normalize();
  const right = new THREE.Vector3().crossVectors(up, back).normalize();
  up.crossVectors(back, right).normalize();
  const m = new THREE.Matrix4().makeBasis(right, up, back).setPosition(pos);
  return rowsOf(m);
}

/**
 * Interactive camera: `get()` is the current camera; `onChange` fires when it moves.
 * Until the user moves it, `get()` is exactly `initial`.
 */
export class ViewControls {
  constructor(dom, initial, { sceneType, cameras, onChange, onStart, onEnd }) {
    this.intr = initial;
    this.current = initial;
    const proxy = new THREE.PerspectiveCamera();
    const m = matrixOf(initial.c2w);
    m.decompose(proxy.position, proxy.quaternion, proxy.scale);
    const forward = col(initial.c2w, 2).negate().normalize();
    let target;
    if (sceneType === 'forward') {
      proxy.up.copy(col(initial.c2w, 1).normalize());
      const pos = col(initial.c2w, 3);
      const dist = 2.0;
      target = pos.clone().addScaledVector(forward, dist);
    } else {
      const ups = new THREE.Vector3();
      for (const c of cameras) ups.add(col(c.c2w, 1));
      proxy.up.copy(dominantAxis(ups.lengthSq() > 0 ? ups : new THREE.Vector3(0, 0, 1)));
      const pos = col(initial.c2w, 3);
      // the point of the view axis closest to the origin: the orbit centre
      const t = Math.max(0.1, -pos.dot(forward));
      target = pos.clone().addScaledVector(forward, t);
    }
    const controls = new OrbitControls(proxy, dom);
    controls.target.copy(target);
    controls.enableDamping = false;
    controls.zoomSpeed = 0.6;
    controls.rotateSpeed = 0.6;
    if (sceneType === 'forward') {
      const off = proxy.position.clone().sub(target);
      const dist = off.length();
      controls.minDistance = dist * 0.5;
      controls.maxDistance = dist * 1.5;
      // azimuth/polar limits around the start, in the controls' up-aligned frame
      const q = new THREE.Quaternion().setFromUnitVectors(proxy.up, new THREE.Vector3(0, 1, 0));
      const sph = new THREE.Spherical().setFromVector3(off.clone().applyQuaternion(q));
      const span = 0.25;
      controls.minAzimuthAngle = sph.theta - span;
      controls.maxAzimuthAngle = sph.theta + span;
      controls.minPolarAngle = Math.max(0.01, sph.phi - span);
      controls.maxPolarAngle = Math.min(Math.PI - 0.01, sph.phi + span);
      controls.screenSpacePanning = true;
      this.panCentre = target.clone();
      this.panLimit = dist * 0.5;
    } else {
      const dist = proxy.position.distanceTo(target);
      controls.minDistance = dist * 0.3;
      controls.maxDistance = dist * 3;
    }
    this.proxy = proxy;
    this.controls = controls;
    this.moved = false;
    controls.addEventListener('change', () => {
      if (this.panCentre) {
        const d = controls.target.clone().sub(this.panCentre);
        if (d.length() > this.panLimit) {
          const fix = d.clone().setLength(d.length() - this.panLimit);
          controls.target.sub(fix);
          proxy.position.sub(fix);
        }
      }
      proxy.updateMatrixWorld(true);
      this.moved = true;
      this.current = { ...this.intr, c2w: rowsOf(proxy.matrixWorld) };
      onChange?.();
    });
    controls.addEventListener('start', () => onStart?.());
    controls.addEventListener('end', () => onEnd?.());
  }

  get() { return this.current; }

  dispose() { this.controls.dispose(); }
}
