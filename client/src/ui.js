// DOM helpers: readouts, progress, the error box.
const $ = (id) => document.getElementById(id);

export function setText(id, text, value = undefined) {
  const el = $(id);
  if (!el) return;
  el.textContent = text;
  if (value !== undefined) el.dataset.value = String(value);
}

export function formatBytes(n) {
  if (!Number.isFinite(n)) return '–';
  if (n < 1024) return `${n} B`;
  if (n < 1024 * 1024) return `${(n / 1024).toFixed(1)} KiB`;
  return `${(n / 1024 / 1024).toFixed(2)} MiB`;
}

/** The least time between two progress updates, ms: each update is a new frame for the
 * compositor, ~40-100 ms of CPU apiece in this machine's software GPU (SwiftShader), taken
 * from the decoder and the download (2026-12-20); a few updates a second read as smooth. */
export const PROGRESS_EVERY_MS = 250;
let lastProgress = -Infinity;

/** Whether a progress update at `now` (ms) is due, the one before at `last`: the first
 * (nothing received yet), the last (`received` == `total`), or PROGRESS_EVERY_MS after the
 * one before. Pure. */
export function progressDue(now, last, received, total) {
  return received >= total || received === 0 || now - last >= PROGRESS_EVERY_MS;
}

export function showLoad(received, total) {
  const now = performance.now();
  if (!progressDue(now, lastProgress, received, total)) return;
  lastProgress = now;
  const bar = $('load-progress');
  const box = $('loading');
  if (box) box.hidden = false;
  if (bar) {
    bar.max = Math.max(total, 1);
    bar.value = Math.min(received, bar.max);
  }
  setText('load-status', `downloading ${formatBytes(received)} of ${formatBytes(total)}`);
}

export function loadStatus(text) { setText('load-status', text); const box = $('loading'); if (box) box.hidden = false; }

export function hideLoad() { const box = $('loading'); if (box) box.hidden = true; }

/** Show an error in #error (role="alert"); `links`: [{href, text}] listed under it. */
export function showError(message, links = null) {
  const box = $('error');
  if (!box) return;
  box.replaceChildren();
  const p = document.createElement('p');
  p.className = 'error-message';
  p.textContent = message;
  box.append(p);
  if (links) {
    const ul = document.createElement('ul');
    for (const l of links) {
      const li = document.createElement('li');
      const a = document.createElement('a');
      a.href = l.href;
      a.textContent = l.text;
      li.append(a);
      ul.append(li);
    }
    box.append(ul);
  }
  box.hidden = false;
  document.body.classList.add('has-error');
  hideLoad();
}

export function clearError() {
  const box = $('error');
  if (box) { box.hidden = true; box.replaceChildren(); }
  document.body.classList.remove('has-error');
}

export function benchProgress(fraction, text) {
  const bar = $('bench-progress');
  if (bar) { bar.max = 1; bar.value = Math.max(0, Math.min(1, fraction)); }
  setText('bench-status', text);
}
