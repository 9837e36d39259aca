// The deferred MobileNeRF renderer, pixel for pixel the reference renderer
// (offline/render/raster.py, offline/render/shading.py, offline/render/reference.py; docs/formats.md,
// "The reference renderer").
//
// Pass 1 rasterizes the mesh into a G-buffer 2x the canvas on each side (three colour
// targets: feat0 texel, feat1 texel, unit view direction + coverage), discarding
// fragments whose feature 0 is 0 before they reach the depth test. Pass 2 averages each
// output pixel's 2x2 samples (empty samples count as 0, the G-buffer being cleared to 0)
// and evaluates the 11 -> W -> W -> 3 MLP, blended with white by coverage.
//
// Choices made to match the reference bit for bit where it matters:
// * texels are fetched with texelFetch at col = floor(u*W), row = floor((1-v)*H)
//   (atlas.py's rule), from textures uploaded with flipY = false, so texture row 0 is the
//   image's top row: no dependence on the GPU's fixed-point nearest sampling;
// * the depth test compares near/d = near * gl_FragCoord.w (the reference keeps the
//   largest 1/d) written to gl_FragDepth in a 32-bit float depth buffer with GREATER, so
//   precision is relative everywhere; the projection has an infinite far plane and
//   clips at near = 1e-3 like the reference (which has no far plane);
// * the view direction is the ray through the sample centre computed from the intrinsics
//   (pixels.block_mean_directions), not an interpolated world position;
// * MLP loops take their bounds from uniforms (docs/facts.md: constant bounds make SwiftShader
//   unroll and compile for minutes) and one program serves every width.
import * as THREE from 'three';

export const NEAR = 1e-3;
export const SUPERSAMPLE = 2;
const N_IN = 11;
const MAX_WIDTH = 64;

const GBUF_VS = /* glsl */ `
precision highp float;
in vec3 position;
in vec2 uv;
uniform mat4 modelViewMatrix;
uniform mat4 projectionMatrix;
out vec2 vUv;
void main() {
  vUv = uv;
  gl_Position = projectionMatrix * (modelViewMatrix * vec4(position, 1.0));
}`;

const GBUF_FS = /* glsl */ `
precision highp float;
precision highp int;
precision highp sampler2D;
uniform sampler2D uFeat0;
uniform sampler2D uFeat1;
uniform ivec2 uAtlasSize;
uniform mat3 uRot;       // camera-to-world rotation
uniform vec4 uIntr;      // fx, fy, cx, cy of the canvas camera (pixels)
uniform float uHeight;   // canvas height (pixels)
uniform float uNear;
in vec2 vUv;
layout(location = 0) out vec4 oFeat0;
layout(location = 1) out vec4 oFeat1;
layout(location = 2) out vec4 oDir;
void main() {
  int col = clamp(int(floor(vUv.x * float(uAtlasSize.x))), 0, uAtlasSize.x - 1);
  int row = clamp(int(floor((1.0 - vUv.y) * float(uAtlasSize.y))), 0, uAtlasSize.y - 1);
  vec4 f0 = texelFetch(uFeat0, ivec2(col, row), 0);
  if (f0.r == 0.0) discard;  // binary alpha: before the depth write
  vec4 f1 = texelFetch(uFeat1, ivec2(col, row), 0);
  // sample centre in canvas pixels, rows down (G-buffer is 2x, origin bottom-left)
  vec2 p = vec2(gl_FragCoord.x * 0.5, uHeight - gl_FragCoord.y * 0.5);
  vec3 dc = vec3((p.x - uIntr.z) / uIntr.x, -(p.y - uIntr.w) / uIntr.y, -1.0);
  oFeat0 = f0;
  oFeat1 = f1;
  oDir = vec4(normalize(uRot * dc), 1.0);
  gl_FragDepth = uNear * gl_FragCoord.w;  // near / depth: larger is closer
}`;

const QUAD_VS = /* glsl */ `
precision highp float;
in vec3 position;
void main() { gl_Position = vec4(position.xy, 0.0, 1.0); }`;

const MLP_FS = /* glsl */ `
precision highp float;
precision highp int;
precision highp sampler2D;
uniform sampler2D uG0;
uniform sampler2D uG1;
uniform sampler2D uG2;
uniform sampler2D uW;   // RGBA32F weights, see packWeights()
uniform int uWidth;     // hidden width W
uniform int uQ;         // W / 4 texels per row
uniform int uNIn;       // 11
out vec4 outColor;
void main() {
  ivec2 p = ivec2(gl_FragCoord.xy) * 2;
  ivec2 px = ivec2(1, 0), py = ivec2(0, 1), pxy = ivec2(1, 1);
  vec4 c = (texelFetch(uG2, p, 0) + texelFetch(uG2, p + px, 0)
          + texelFetch(uG2, p + py, 0) + texelFetch(uG2, p + pxy, 0)) * 0.25;
  float cov = c.a;
  if (cov == 0.0) { outColor = vec4(1.0); return; }
  vec4 a = (texelFetch(uG0, p, 0) + texelFetch(uG0, p + px, 0)
          + texelFetch(uG0, p + py, 0) + texelFetch(uG0, p + pxy, 0)) * 0.25;
  vec4 b = (texelFetch(uG1, p, 0) + texelFetch(uG1, p + px, 0)
          + texelFetch(uG1, p + py, 0) + texelFetch(uG1, p + pxy, 0)) * 0.25;
  float x[11];
  x[0] = a.x; x[1] = a.y; x[2] = a.z; x[3] = a.w;
  x[4] = b.x; x[5] = b.y; x[6] = b.z; x[7] = b.w;
  x[8] = c.x; x[9] = c.y; x[10] = c.z;
  vec4 h0[16];
  vec4 h1[16];
  for (int q = 0; q < uQ; q++) {
    vec4 acc = texelFetch(uW, ivec2(q, uNIn), 0);
    for (int i = 0; i < uNIn; i++) acc += x[i] * texelFetch(uW, ivec2(q, i), 0);
    h0[q] = max(acc, vec4(0.0));
  }
  int r1 = uNIn + 1;
  for (int q = 0; q < uQ; q++) h1[q] = texelFetch(uW, ivec2(q, r1 + uWidth), 0);
  for (int k = 0; k < uWidth; k++) {
    float s = h0[k >> 2][k & 3];
    for (int q = 0; q < uQ; q++) h1[q] += s * texelFetch(uW, ivec2(q, r1 + k), 0);
  }
  int r2 = r1 + uWidth + 1;
  vec3 o = texelFetch(uW, ivec2(0, r2 + uWidth), 0).rgb;
  for (int k = 0; k < uWidth; k++) {
    float s = max(h1[k >> 2][k & 3], 0.0);
    o += s * texelFetch(uW, ivec2(0, r2 + k), 0).rgb;
  }
  vec3 rgb = 1.0 / (1.0 + exp(-o));
  outColor = vec4(rgb * cov + (1.0 - cov), 1.0);
}`;

/** Check that the MLP record is an 11 -> W -> W -> 3 network; returns W. */
export function mlpWidth(mlp) {
  const w0 = mlp['0_weights'];
  if (!Array.isArray(w0) || w0.length !== N_IN || !Array.isArray(w0[0])) {
    throw new Error('MLP: 0_weights must be an 11 x W nested list');
  }
  const W = w0[0].length;
  if (W < 4 || W > MAX_WIDTH || W % 4 !== 0) throw new Error(`MLP: unsupported width ${W}`);
  const shape = (a, rows, cols, name) => {
    if (!Array.isArray(a) || a.length !== rows) throw new Error(`MLP: ${name} must have ${rows} rows`);
    if (cols !== null) {
      for (const r of a) {
        if (!Array.isArray(r) || r.length !== cols) throw new Error(`MLP: ${name} rows must have ${cols} values`);
        for (const v of r) if (typeof v !== 'number' || !Number.isFinite(v)) throw new Error(`MLP: ${name} holds a non-number`);
      }
    } else {
      for (const v of a) if (typeof v !== 'number' || !Number.isFinite(v)) throw new Error(`MLP: ${name} holds a non-number`);
    }
  };
  shape(w0, N_IN, W, '0_weights');
  shape(mlp['0_bias'], W, null, '0_bias');
  shape(mlp['1_weights'], W, W, '1_weights');
  shape(mlp['1_bias'], W, null, '1_bias');
  shape(mlp['2_weights'], W, 3, '2_weights');
  shape(mlp['2_bias'], 3, null, '2_bias');
  return W;
}

/**
 * Pack the MLP into an RGBA32F texture, Q = W/4 texels wide, 14 + 2W rows:
 * rows 0..10 layer 0 ([in][out], 4 outputs per texel), row 11 its bias; rows 12..11+W
 * layer 1, row 12+W its bias; rows 13+W..12+2W layer 2 (texel 0 = 3 outputs), row 13+2W
 * its bias.
 */
export function packWeights(mlp) {
  const W = mlpWidth(mlp);
  const Q = W / 4;
  const rows = 14 + 2 * W;
  const data = new Float32Array(Q * rows * 4);
  const put = (row, values) => {
    for (let j = 0; j < values.length; j++) data[(row * Q) * 4 + j] = values[j];
  };
  for (let i = 0; i < N_IN; i++) put(i, mlp['0_weights'][i]);
  put(N_IN, mlp['0_bias']);
  const r1 = N_IN + 1;
  for (let k = 0; k < W; k++) put(r1 + k, mlp['1_weights'][k]);
  put(r1 + W, mlp['1_bias']);
  const r2 = r1 + W + 1;
  for (let k = 0; k < W; k++) put(r2 + k, mlp['2_weights'][k]);
  put(r2 + W, mlp['2_bias']);
  const tex = new THREE.DataTexture(data, Q, rows, THREE.RGBAFormat, THREE.FloatType);
  tex.minFilter = THREE.NearestFilter;
  tex.magFilter = THREE.NearestFilter;
  tex.generateMipmaps = false;
  tex.flipY = false;
  tex.colorSpace = THREE.NoColorSpace;
  tex.needsUpdate = true;
  return { texture: tex, width: W };
}

/** He-initialized random MLP of width W (benchmark: the cost does not depend on values). */
export function randomMLP(W, seed = 1) {
  let s = seed >>> 0 || 1;
  const rnd = () => { s = (s * 1664525 + 1013904223) >>> 0; return s / 4294967296; };
  const gauss = () => Math.sqrt(-2 * Math.log(rnd() + 1e-12)) * Math.cos(2 * Math.PI * rnd());
  const mat = (r, c) => Array.from({ length: r }, () => Array.from({ length: c }, () => gauss() * Math.sqrt(2 / r)));
  return {
    '0_weights': mat(N_IN, W), '0_bias': new Array(W).fill(0),
    '1_weights': mat(W, W), '1_bias': new Array(W).fill(0),
    '2_weights': mat(W, 3), '2_bias': [0, 0, 0],
  };
}

/** A feature texture from decoded RGBA8 pixels (ImageBitmap or {data,width,height}). */
export function featureTexture(image) {
  let tex;
  if (image instanceof ImageBitmap) {
    tex = new THREE.Texture(image);
  } else {
    tex = new THREE.DataTexture(image.data, image.width, image.height, THREE.RGBAFormat, THREE.UnsignedByteType);
  }
  tex.format = THREE.RGBAFormat;
  tex.type = THREE.UnsignedByteType;
  tex.flipY = false; // row 0 = image top; the shader applies atlas.py's row = floor((1-v)H)
  tex.premultiplyAlpha = false;
  tex.colorSpace = THREE.NoColorSpace;
  tex.minFilter = THREE.NearestFilter;
  tex.magFilter = THREE.NearestFilter;
  tex.generateMipmaps = false;
  tex.unpackAlignment = 1;
  tex.needsUpdate = true;
  return tex;
}

/** The hand-built OpenGL projection of pinhole intrinsics, infinite far plane. */
export function projectionFromIntrinsics(cam, near = NEAR) {
  const { fx, fy, cx, cy, width: W, height: H } = cam;
  const m = new THREE.Matrix4();
  // limit far -> infinity of [-(f+n)/(f-n), -2fn/(f-n)] = [-1, -2n]
  m.set(
    2 * fx / W, 0, 1 - 2 * cx / W, 0,
    0, 2 * fy / H, 2 * cy / H - 1, 0,
    0, 0, -1, -2 * near,
    0, 0, -1, 0,
  );
  return m;
}

function c2wMatrix(c2w) {
  const m = new THREE.Matrix4();
  m.set(...c2w[0], ...c2w[1], ...c2w[2], ...(c2w[3] || [0, 0, 0, 1]));
  return m;
}

export class DeferredRenderer {
  /**
   * @param {THREE.WebGLRenderer} renderer a WebGL2 renderer with preserveDrawingBuffer
   */
  constructor(renderer) {
    this.renderer = renderer;
    this.gl = renderer.getContext();
    if (!this.gl.getExtension('EXT_color_buffer_float')) {
      throw new Error('This browser cannot render to float textures (EXT_color_buffer_float is missing); the viewer needs it for its G-buffer.');
    }
    renderer.autoClear = false;
    renderer.setPixelRatio(1);
    this.camera = new THREE.Camera();
    this.camera.matrixAutoUpdate = false;
    this.gbufMaterial = new THREE.RawShaderMaterial({
      glslVersion: THREE.GLSL3,
      vertexShader: GBUF_VS,
      fragmentShader: GBUF_FS,
      uniforms: {
        uFeat0: { value: null }, uFeat1: { value: null },
        uAtlasSize: { value: new THREE.Vector2(1, 1) },
        uRot: { value: new THREE.Matrix3() },
        uIntr: { value: new THREE.Vector4(1, 1, 0, 0) },
        uHeight: { value: 1 },
        uNear: { value: NEAR },
      },
      side: THREE.DoubleSide,
      blending: THREE.NoBlending,
      depthTest: true,
      depthWrite: true,
      depthFunc: THREE.GreaterDepth,
    });
    this.mlpMaterial = new THREE.RawShaderMaterial({
      glslVersion: THREE.GLSL3,
      vertexShader: QUAD_VS,
      fragmentShader: MLP_FS,
      uniforms: {
        uG0: { value: null }, uG1: { value: null }, uG2: { value: null }, uW: { value: null },
        uWidth: { value: 16 }, uQ: { value: 4 }, uNIn: { value: N_IN },
      },
      blending: THREE.NoBlending,
      depthTest: false,
      depthWrite: false,
    });
    const tri = new THREE.BufferGeometry();
    tri.setAttribute('position', new THREE.BufferAttribute(new Float32Array([-1, -1, 0, 3, -1, 0, -1, 3, 0]), 3));
    this.quad = new THREE.Mesh(tri, this.mlpMaterial);
    this.quad.frustumCulled = false;
    this.quadScene = new THREE.Scene();
    this.quadScene.add(this.quad);
    this.scene = new THREE.Scene();
    this.mesh = null;
    this.gbuffer = null;
    this.gbufSize = [0, 0];
    this.mlp = null;
  }

  /** Install a decoded variant: {geometry, feat0, feat1 (textures), mlp (record)}. */
  setVariant({ geometry, feat0, feat1, atlasSize, mlp }) {
    if (this.mesh) {
      this.scene.remove(this.mesh);
      this.mesh.geometry.dispose();
    }
    for (const t of [this.gbufMaterial.uniforms.uFeat0.value, this.gbufMaterial.uniforms.uFeat1.value]) t?.dispose();
    this.mesh = new THREE.Mesh(geometry, this.gbufMaterial);
    this.mesh.frustumCulled = false;
    this.scene.add(this.mesh);
    const u = this.gbufMaterial.uniforms;
    u.uFeat0.value = feat0;
    u.uFeat1.value = feat1;
    u.uAtlasSize.value.set(atlasSize[0], atlasSize[1]);
    this.setMLP(mlp);
  }

  setMLP(mlp) {
    this.mlp?.texture.dispose();
    this.mlp = packWeights(mlp);
    const u = this.mlpMaterial.uniforms;
    u.uW.value = this.mlp.texture;
    u.uWidth.value = this.mlp.width;
    u.uQ.value = this.mlp.width / 4;
  }

  get width() { return this.mlp ? this.mlp.width : 0; }

  ensureGBuffer(w, h) {
    const gw = w * SUPERSAMPLE, gh = h * SUPERSAMPLE;
    if (this.gbuffer && this.gbufSize[0] === gw && this.gbufSize[1] === gh) return this.gbuffer;
    this.gbuffer?.dispose();
    const rt = new THREE.WebGLRenderTarget(gw, gh, {
      count: 3,
      type: THREE.UnsignedByteType,
      format: THREE.RGBAFormat,
      minFilter: THREE.NearestFilter,
      magFilter: THREE.NearestFilter,
      generateMipmaps: false,
      depthBuffer: true,
      stencilBuffer: false,
      colorSpace: THREE.NoColorSpace,
    });
    rt.textures[2].type = THREE.FloatType; // view direction + coverage, RGBA32F
    rt.depthTexture = new THREE.DepthTexture(gw, gh, THREE.FloatType); // DEPTH_COMPONENT32F
    this.gbuffer = rt;
    this.gbufSize = [gw, gh];
    const u = this.mlpMaterial.uniforms;
    u.uG0.value = rt.textures[0];
    u.uG1.value = rt.textures[1];
    u.uG2.value = rt.textures[2];
    return rt;
  }

  /**
   * Render one frame of camera `cam` = {c2w (4x4 rows), fx, fy, cx, cy, width, height}
   * into `target` (null: the canvas, whose drawing buffer must be width x height).
   */
  render(cam, target = null) {
    const r = this.renderer;
    const rt = this.ensureGBuffer(cam.width, cam.height);
    const c2w = c2wMatrix(cam.c2w);
    const camera = this.camera;
    camera.matrix.copy(c2w);
    camera.matrixWorld.copy(c2w);
    camera.matrixWorldInverse.copy(c2w).invert();
    camera.matrixWorldNeedsUpdate = false;
    camera.projectionMatrix.copy(projectionFromIntrinsics(cam));
    camera.projectionMatrixInverse.copy(camera.projectionMatrix).invert();
    const u = this.gbufMaterial.uniforms;
    u.uRot.value.setFromMatrix4(c2w);
    u.uIntr.value.set(cam.fx, cam.fy, cam.cx, cam.cy);
    u.uHeight.value = cam.height;

    // pass 1: G-buffer, cleared to 0 (colour) and 0 (depth: near/d, GREATER)
    r.setRenderTarget(rt);
    r.setViewport(0, 0, rt.width, rt.height);
    r.setClearColor(0x000000, 0);
    r.state.buffers.depth.setMask(true);
    r.state.buffers.depth.setClear(0);
    r.clear(true, true, false);
    r.render(this.scene, camera);

    // pass 2: the MLP per output pixel
    r.setRenderTarget(target);
    r.setViewport(0, 0, cam.width, cam.height);
    r.render(this.quadScene, camera);
  }

  /** Block until the GPU has finished (gl.finish does not wait under SwiftShader: docs/facts.md). */
  sync(target = null) {
    const gl = this.gl;
    this.renderer.setRenderTarget(target);
    const px = new Uint8Array(4);
    gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, px);
    return px;
  }

  /** RGBA8 pixels of `target` (null: canvas), rows top to bottom. */
  readFrame(width, height, target = null) {
    const gl = this.gl;
    this.renderer.setRenderTarget(target);
    const buf = new Uint8Array(width * height * 4);
    gl.readPixels(0, 0, width, height, gl.RGBA, gl.UNSIGNED_BYTE, buf);
    const out = new Uint8Array(buf.length);
    const row = width * 4;
    for (let y = 0; y < height; y++) out.set(buf.subarray((height - 1 - y) * row, (height - y) * row), y * row);
    return out;
  }

  dispose() {
    this.gbuffer?.dispose();
    this.mlp?.texture.dispose();
    this.mesh?.geometry.dispose();
  }
}
