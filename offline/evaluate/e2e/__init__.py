"""``nerfhub bench e2e``: nerfhub against the MobileNeRF baseline, end to end, in a real
browser over throttled networks (paper §5, Figs. 14-19, 23, 24; docs/results/e2e.md).

For every scene the run starts ``nerfhub serve`` on the scene's store and Debian's Chromium
through Playwright (headless WebGL2 through SwiftShader: docs/facts.md). Every load is a
fresh browser context whose network is throttled with the DevTools protocol and which opens
the viewer at one dataset view with its benchmark off. Per load it records the latency
(request to first rendered frame, the paper's latency) and its parts, the bytes (and those
on the wire), the frame's PSNR/SSIM against the highest-quality variant's frame and the
dataset's ground truth, and, where a measured class needs it, the fps over the 5 s after the
first frame. It writes ``OUT/e2e.json`` (``results.E2EReport``), ``OUT/e2e.md`` and the
plots. Never imported by the server.

The modules, in the order a run uses them:

- ``config``: networks, contexts, the browser's flags, the run's settings (``E2EConfig``);
- ``devices``: the device classes (this browser, measured; packaged LUT files, simulated);
- ``servers``: ``nerfhub serve`` on a store, and the harness's HTTP calls to it;
- ``browser``: Chromium, throttling, one load (its page scripts are ``js/*.js``);
- ``scene``: one scene's run and its ground truth;
- ``run``: the orchestration, ``run_e2e(config) -> E2EReport``;
- ``stats``, ``report``, ``plots``: the statistics, targets and Markdown, and the figures
  (pure functions of the typed ``results``).
"""
