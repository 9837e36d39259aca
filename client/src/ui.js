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
 * compositor, which in a software GPU (SwiftShader) takes CPU from the decoder and the
 * download; a few updates a second read as smooth. */
export const PROGRESS_EVERY_MS = 250;

/** How long a load runs before its indicator (#loading: the status and the progress bar)
 * shows, ms. A load that draws its first frame sooner paints nothing on its way: no
 * indicator flashing on and off, and no compositor frames competing with the decode for the
 * CPU (in SwiftShader each one takes the GPU process tens to hundreds of milliseconds;
 * client/dev/trace_load.py shows them). Loads this short read as
 * immediate; a longer one gets its indicator, then progress every PROGRESS_EVERY_MS. */
export const INDICATOR_AFTER_MS = 400;

// the load in progress: what its indicator says, whether it shows yet
const indicator = { shown: false, timer: null, text: '', received: 0, total: 0, bar: false };
let lastProgress = -Infinity;

/** Whether a progress update at `now` (ms) is due, the one before at `last`: the first
 * (nothing received yet), the last (`received` == `total`), or PROGRESS_EVERY_MS after the
 * one before. Pure. */
export function progressDue(now, last, received, total) {
  return received >= total || received === 0 || now - last >= PROGRESS_EVERY_MS;
}

function paintIndicator() {
  const box = $('loading');
  const bar = $('load-progress');
  if (bar) {
    bar.hidden = !indicator.bar;
    bar.max = Math.max(indicator.total, 1);
    bar.value = Math.min(indicator.received, bar.max);
  }
  setText('load-status', indicator.text);
  if (box) box.hidden = false;
}

/** A load starts, its status `text`: the indicator shows if it is still running
 * INDICATOR_AFTER_MS from now, with what the load has said by then. */
export function beginLoad(text) {
  clearTimeout(indicator.timer);
  Object.assign(indicator, { shown: false, text, received: 0, total: 0, bar: false });
  lastProgress = -Infinity;
  indicator.timer = setTimeout(() => {
    indicator.shown = true;
    lastProgress = performance.now();
    paintIndicator();
  }, INDICATOR_AFTER_MS);
}

/** The load's status is now `text` (painted only once the indicator shows; a progress bar
 * already shown stays, full once the download is). */
export function loadStatus(text) {
  indicator.text = text;
  if (indicator.shown) paintIndicator();
}

/** `received` of the load's `total` bytes are in (painted once the indicator shows, then at
 * most one update per PROGRESS_EVERY_MS, see progressDue). */
export function showLoad(received, total) {
  Object.assign(indicator, {
    text: `downloading ${formatBytes(received)} of ${formatBytes(total)}`,
    received, total, bar: true,
  });
  const now = performance.now();
  if (!indicator.shown || !progressDue(now, lastProgress, received, total)) return;
  lastProgress = now;
  paintIndicator();
}

/** The load is over (its first frame drawn, or it failed): the indicator goes, or never shows. */
export function hideLoad() {
  clearTimeout(indicator.timer);
  indicator.shown = false;
  const box = $('loading');
  if (box) box.hidden = true;
}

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
