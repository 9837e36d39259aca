// The device class: a stable short id for "this kind of device" (the LUT's key, sent as
// NeRF-Device-Class) and a readable label. Derived from the WebGL renderer string,
// navigator.hardwareConcurrency, navigator.deviceMemory, the platform and the screen.
export const STORAGE_KEY = 'nerfhub.device';
export const DEVICE_CLASS = /^[a-z0-9][a-z0-9-]{0,47}$/;

/** The unmasked GPU renderer string (WEBGL_debug_renderer_info, falling back to RENDERER). */
export function rendererString(gl) {
  if (!gl) return 'unknown';
  try {
    const ext = gl.getExtension('WEBGL_debug_renderer_info');
    if (ext) {
      const s = gl.getParameter(ext.UNMASKED_RENDERER_WEBGL);
      if (s) return String(s);
    }
  } catch { /* fall through */ }
  try {
    return String(gl.getParameter(gl.RENDERER) || 'unknown');
  } catch {
    return 'unknown';
  }
}

/** "ANGLE (Google, Vulkan 1.3.0 (SwiftShader Device (Subzero) (0x0000C0DE)), SwiftShader driver)" -> "SwiftShader Device Subzero". */
export function gpuFamily(renderer) {
  let s = String(renderer || 'unknown');
  const angle = /^ANGLE \((.*)\)$/.exec(s);
  if (angle) {
    // split the top-level comma list: vendor, renderer, driver
    const parts = [];
    let depth = 0, cur = '';
    for (const ch of angle[1]) {
      if (ch === '(') depth++;
      if (ch === ')') depth--;
      if (ch === ',' && depth === 0) { parts.push(cur.trim()); cur = ''; } else cur += ch;
    }
    parts.push(cur.trim());
    s = parts.length >= 2 ? parts[1] : parts[0];
  }
  s = s
    .replace(/\(0x[0-9a-f]+\)/gi, ' ')
    .replace(/\b(Direct3D1[01]|D3D1[01]|vs_\d_\d|ps_\d_\d|OpenGL( ES)?( Engine)?|Metal Renderer:?)\b/gi, ' ')
    .replace(/\bVulkan [\d.]+/gi, ' ')
    .replace(/\((TM|R)\)/gi, ' ')
    .replace(/[()]/g, ' ')
    .replace(/\s+/g, ' ')
    .trim();
  return s || 'unknown';
}

function slug(s, max) {
  const out = String(s).toLowerCase().replace(/[^a-z0-9]+/g, '-').replace(/^-+|-+$/g, '');
  return out.slice(0, max).replace(/-+$/g, '') || 'gpu';
}

function platformName() {
  const uaPlatform = (navigator.userAgentData && navigator.userAgentData.platform) || navigator.platform || '';
  const ua = navigator.userAgent || '';
  const p = `${uaPlatform} ${ua}`.toLowerCase();
  if (/android/.test(p)) return 'android';
  if (/iphone|ipad|ios/.test(p)) return 'ios';
  if (/cros/.test(p)) return 'cros';
  if (/mac/.test(p)) return 'mac';
  if (/win/.test(p)) return 'win';
  if (/linux/.test(p)) return 'linux';
  return 'other';
}

/** Compute the class of this device: {id, label, renderer, cores, memory, platform, screen}. */
export function computeDeviceClass(gl) {
  const renderer = rendererString(gl);
  const family = gpuFamily(renderer);
  const cores = Number(navigator.hardwareConcurrency) || 0;
  const memory = Number(navigator.deviceMemory) || 0;
  const platform = platformName();
  const sw = (window.screen && window.screen.width) || 0;
  const sh = (window.screen && window.screen.height) || 0;
  const side = Math.max(sw, sh);
  const suffix = `-${platform}-c${cores}-m${memory}-${side}`;
  const id = `${slug(family, 48 - suffix.length)}${suffix}`;
  const label = `${family} · ${platform} · ${cores || '?'} cores · ${memory || '?'} GB · ${sw}×${sh}`;
  return { id, label, renderer, cores, memory, platform, screen: [sw, sh] };
}

/**
 * The device class to use: `override` (?device=) when given, else the one kept in
 * localStorage, else a freshly computed one (then kept).
 */
export function deviceClass(gl, override = null) {
  const info = computeDeviceClass(gl);
  if (override) {
    const id = String(override).toLowerCase();
    if (!DEVICE_CLASS.test(id)) {
      throw new Error(`device=${override}: a device class id is 1-48 characters from a-z 0-9 -, starting with a letter or digit`);
    }
    return { ...info, id, label: `${id} (set by the URL) · ${info.label}`, overridden: true };
  }
  let kept = null;
  try { kept = localStorage.getItem(STORAGE_KEY); } catch { /* storage disabled */ }
  if (kept && DEVICE_CLASS.test(kept)) return { ...info, id: kept };
  try { localStorage.setItem(STORAGE_KEY, info.id); } catch { /* storage disabled */ }
  return info;
}
