// Added after record_events.js for a load without an fps window: it reports back from the
// first frame's own task, while the frame is finished and still on the canvas, before the
// viewer's post-load stretch of continuous frames begins (a page evaluate would wait for a
// gap between those frames, twice).
window.addEventListener('nerfhub:first-frame', () => {
  window.nerfhub.capture().then((shot) => window.__nhReport({
    events: window.__nh,
    timing: window.__nhTiming(),
    manifest: window.nerfhub.manifest,
    shot,
  }), (e) => window.__nhReport({events: window.__nh, error: String(e)}));
}, {once: true});
window.addEventListener('nerfhub:error', () => window.__nhReport({events: window.__nh}),
  {once: true});
