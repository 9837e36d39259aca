// Evaluated once a load's first frame (and fps window) is over: one round trip, since each
// evaluate waits for a gap between the frames the viewer renders after its first.
async () => ({
  events: window.__nh,
  timing: window.__nhTiming(),
  manifest: window.nerfhub.manifest,
  shot: await window.nerfhub.capture(),
})
