// Added before any page script: records the viewer's events with their time, and gives the
// harness the page's Resource Timing entries (nerfhub.offline.evaluate.e2e.browser).
window.__nh = [];
for (const name of ['nerfhub:first-frame', 'nerfhub:fps', 'nerfhub:error']) {
  window.addEventListener(name, (e) =>
    window.__nh.push({name, t: performance.now(), detail: e.detail}));
}
window.__nhTiming = () => performance.getEntriesByType('resource').map((e) => ({
  name: e.name, startTime: e.startTime, responseEnd: e.responseEnd,
  transferSize: e.transferSize, encodedBodySize: e.encodedBodySize,
}));
