"""``run_e2e``: the end-to-end benchmark's orchestration (paper §5, Figs. 14-19, 23, 24).

For every scene it starts ``nerfhub serve`` on the scene's store and loads the viewer in
Chromium (``browser``): the simulated classes' LUTs are posted once, every (device class,
context) is negotiated as the viewer asks it, the highest-quality variant's frame is the
reference, and then, per network and repetition, each distinct negotiated variant is loaded
once and the pinned baseline once (first on odd repetitions, last on even ones). The loads'
statistics (``stats``), targets and Markdown (``report``), plots (``plots``) and the store's
training figures make the ``E2EReport``, written to ``OUT/e2e.json`` and ``OUT/e2e.md``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import platform
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from nerfhub import __version__
from nerfhub.errors import InputError
from nerfhub.offline.evaluate.e2e.browser import benchmark_here, browser_load, chromium
from nerfhub.offline.evaluate.e2e.config import (
    NETWORKS,
    PAPER_EQUIVALENT,
    SETTLE_MS,
    E2EConfig,
    NetworkConditions,
    contexts,
    paper_equivalent,
)
from nerfhub.offline.evaluate.e2e.devices import device_classes
from nerfhub.offline.evaluate.e2e.loads import JSONObject, LoadRecord, Negotiated, PageLoad, Scores
from nerfhub.offline.evaluate.e2e.report import report_md, targets
from nerfhub.offline.evaluate.e2e.results import (
    DeviceInfo,
    E2EReport,
    Headline,
    ReferenceFrame,
    SceneReport,
)
from nerfhub.offline.evaluate.e2e.scene import SceneRun, ground_truth
from nerfhub.offline.evaluate.e2e.servers import LUTPoster, get_json, serve
from nerfhub.offline.evaluate.e2e.stats import analysis, headline, points

Log = Callable[[str], None]
#: the dataset view every load opens
VIEW = ("test", 0)


def post_luts(run: SceneRun, base: str, poster: LUTPoster, log: Log) -> None:
    """Each simulated class's LUT, for every width of the scene, posted once."""
    widths = [int(w) for w in run.catalog["widths"]]
    for dev in run.devices:
        if dev.simulated:
            fps = {str(w): round(dev.fps(run.scene_type, w), 3) for w in widths}
            report = {
                "scene_type": run.scene_type,
                "fps": fps,
                "duration_s": 10,
                "canvas": [800, 800],
                "user_agent": f"simulated ({dev.source[:80]})",
            }
            resp = poster.post(base, dev.id, report)
            if not resp.get("accepted", False):
                log(f"  LUT for {dev.id} not accepted: {resp}")


def negotiate(run: SceneRun, base: str) -> None:
    """Every (device, context) negotiated as the viewer asks it (same headers)."""
    for dev in run.devices:
        for ctx in run.contexts:
            m = get_json(
                f"{base}/scenes/{run.name}",
                {
                    "NeRF-Device-Class": dev.id,
                    "NeRF-Quality-Tolerance": f"{ctx.qtol:g}",
                    "NeRF-FPS-Target": f"{ctx.fps:g}",
                },
            )
            run.negotiation[f"{dev.id}/{ctx.name}"] = Negotiated(
                variant=m["variant"]["id"],
                width=int(m["variant"]["width"]),
                size_bytes=int(m["variant"]["size_bytes"]),
                rule=m["decision"].get("rule"),
                critical_width=m["decision"].get("critical_width"),
                meets_fps=m["decision"].get("meets_fps"),
            )


class Scorer:
    """PSNR/SSIM of a load's frame against the reference frame and ground truth; a variant
    renders the same pixels on every load, so each distinct frame is scored once."""

    def __init__(self, ref: NDArray[np.float32], gt: NDArray[np.float32] | None) -> None:
        self.ref, self.gt = ref, gt
        self.seen: dict[bytes, Scores] = {}

    def __call__(self, load: PageLoad) -> Scores:
        from nerfhub.offline.render.metrics import psnr, ssim

        assert load.frame is not None
        frame = load.frame
        key = hashlib.sha256(frame.tobytes()).digest()
        if key not in self.seen:
            ref = (psnr(frame, self.ref), ssim(frame, self.ref))
            gt = (None, None) if self.gt is None else (psnr(frame, self.gt), ssim(frame, self.gt))
            self.seen[key] = Scores(*ref, *gt)
        return self.seen[key]


def run_scene(
    run: SceneRun,
    base: str,
    browser: Any,
    poster: LUTPoster,
    log: Log,
    *,
    bench_here: bool,
    dataset_roots: list[Path],
) -> None:
    """Every load of one scene into ``run`` (its server at ``base``)."""
    if bench_here:
        w, h = (int(x) for x in run.catalog["scene"]["resolution"])
        run.benchmark = benchmark_here(browser, base, run.name, (w, h), log)
    post_luts(run, base, poster, log)
    negotiate(run, base)
    view_q = f"view={VIEW[0]}:{VIEW[1]}&bench=off&settle={SETTLE_MS}"
    best = max(
        (v for vs in run.catalog["variants"].values() for v in vs), key=lambda v: v["psnr_db"]
    )
    log(f"  reference frame: variant {best['id']} ({best['psnr_db']:.2f} dB)")
    ref = browser_load(
        browser, base, f"scene={run.name}&variant={best['id']}&{view_q}", None, fps_window=False
    )
    assert ref.frame is not None
    run.reference = ReferenceFrame(best["id"], best["psnr_db"], VIEW)
    run.gt, run.gt_source = ground_truth(run.catalog, VIEW, dataset_roots)
    if run.gt is not None and run.gt.shape != ref.frame.shape:
        log(f"  ground truth {run.gt.shape} differs from the frame {ref.frame.shape}: skipped")
        run.gt, run.gt_source = None, None
    score = Scorer(ref.frame, run.gt)

    # which contexts to load on which network: the default everywhere, the sweeps on one
    for net, cond in run.networks.items():
        ctxs = [c for c in run.contexts if c.name == "default" or net == run.sweep_net]
        for rep in range(run.reps):
            todo: dict[str, str] = {}  # variant → the query of the first context choosing it
            for dev in run.devices:
                for ctx in ctxs:
                    todo.setdefault(
                        run.chosen(dev, ctx).variant,
                        f"scene={run.name}&qtol={ctx.qtol:g}&fps={ctx.fps:g}"
                        f"&device={dev.id}&{view_q}",
                    )
            jobs = [*todo.items(), ("baseline", f"scene={run.name}&{view_q}&variant=baseline")]
            if rep % 2:
                # odd repetitions load the baseline first: neither side always follows the
                # other
                jobs = [jobs[-1], *jobs[:-1]]
            for vid, query in jobs:
                t = time.monotonic()
                # the fps window starts at the first frame, after the last byte: the network
                # does not enter it, so it runs on the sweep network only (``stats.points``
                # reuses it)
                window = net == run.sweep_net and run.measured_fps_needed(vid)
                load = browser_load(browser, base, query, cond, fps_window=window)
                scores = score(load)
                if vid != "baseline" and load.variant != vid:
                    raise InputError(
                        f"{query}: the viewer negotiated {load.variant}, the server said {vid}"
                    )
                kind = "pinned" if vid == "baseline" else "negotiated"
                # the frame is scored: a run keeps hundreds of loads, not their pixels
                kept = dataclasses.replace(load, frame=None)
                run.loads.append(LoadRecord(kept, scores, net, rep, kind))
                log(
                    f"  {net:>16} rep {rep} {load.variant:>36}: {load.latency_ms:8.0f} ms "
                    f"{load.bytes:>9} B {scores.psnr_ref_db:6.2f} dB "
                    f"{(load.fps or 0):6.2f} fps ({time.monotonic() - t:.0f} s)",
                )


def machine(browser_version: str) -> dict[str, str]:
    """The platform and the versions the report names."""
    from importlib.metadata import PackageNotFoundError, version

    def v(pkg: str) -> str:
        try:
            return version(pkg)
        except PackageNotFoundError:
            return "?"

    return {
        "platform": platform.platform(),
        "cpus": str(os.cpu_count()),
        "python": platform.python_version(),
        "nerfhub": __version__,
        "chromium": browser_version,
        "playwright": v("playwright"),
        "numpy": v("numpy"),
        "matplotlib": v("matplotlib"),
    }


def scene_training(run: SceneRun, *, quick: bool, log: Log) -> JSONObject | None:
    """Figs. 23/24 of the store's own training (``work/NAME/train``), when it is there;
    ``quick`` skips Fig. 24's renders."""
    from nerfhub.offline.evaluate.training_figures import figures
    from nerfhub.offline.publish.build import scene_work

    train_dir = scene_work(run.store, run.name) / "train"
    t = time.monotonic()
    try:
        figs = figures(train_dir, smf=not quick)
    except (OSError, ValueError, KeyError, InputError) as exc:
        log(f"  training figures of {train_dir} skipped: {exc}")
        return None
    if figs is not None:
        log(f"  training figures (Figs. 23, 24) in {time.monotonic() - t:.0f} s")
    return figs


def scene_networks(names: tuple[str, ...], catalog: dict[str, Any]) -> dict[str, NetworkConditions]:
    """The named networks; ``paper-equivalent`` for this scene's baseline bytes."""
    return {
        n: paper_equivalent(catalog["baseline"]["size_bytes"])
        if n == PAPER_EQUIVALENT
        else NETWORKS[n]
        for n in names
    }


def scene_report(run: SceneRun, out: Path | None) -> tuple[SceneReport, dict[str, Headline]]:
    """The report of a finished scene (its plots written to ``out``; none when ``out`` is
    None), and its headline."""
    from nerfhub.offline.evaluate.e2e.plots import scene_plots

    rows = points(run)
    head = headline(run, rows)
    where = analysis(head, rows, run)
    assert run.reference is not None
    plots = (
        []
        if out is None
        else scene_plots(
            run.name,
            rows,
            run.devices,
            list(run.networks),
            run.headline_net,
            run.sweep_net,
            out,
            run.training,
        )
    )
    report = SceneReport(
        name=run.name,
        store=str(run.store),
        type=run.scene_type,
        widths=run.catalog["widths"],
        baseline_bytes=run.catalog["baseline"]["size_bytes"],
        networks=run.networks,
        reference=run.reference,
        ground_truth=run.gt_source,
        negotiation=run.negotiation,
        benchmark_here=run.benchmark,
        headline_network=run.headline_net,
        sweep_network=run.sweep_net,
        targets=targets(run, rows, head, where),
        analysis=where,
        training=run.training,
        points=rows,
        loads=run.loads,
        plots=plots,
    )
    return report, head


def _print(msg: str) -> None:
    print(msg, flush=True)


def run_e2e(config: E2EConfig, log: Log = _print) -> E2EReport:
    """Run the benchmark ``config`` describes; write ``OUT/e2e.json``, ``OUT/e2e.md`` and
    the plots; return the report."""
    devices = device_classes(config.devices)
    out = config.out
    out.mkdir(parents=True, exist_ok=True)
    poster = LUTPoster()
    scenes: list[SceneReport] = []
    heads: dict[str, dict[str, Headline]] = {}
    with chromium(config.chromium, config.chromium_args) as browser:
        browser_version = str(browser.version)
        for store, name in config.scenes:
            log(f"scene {name} (store {store})")
            with serve(store, out / f"serve-{name}.log", config.serve_args) as base:
                catalog = get_json(f"{base}/catalogs/{name}")
                run = SceneRun(
                    name=name,
                    store=store,
                    catalog=catalog,
                    networks=scene_networks(config.networks, catalog),
                    devices=devices,
                    contexts=contexts(config.quick),
                    reps=config.reps,
                )
                run_scene(
                    run,
                    base,
                    browser,
                    poster,
                    log,
                    bench_here=not config.quick,
                    dataset_roots=list(config.dataset_roots),
                )
            run.training = scene_training(run, quick=config.quick, log=log)
            scene, heads[name] = scene_report(run, out)
            scenes.append(scene)
    report = E2EReport(
        generated=datetime.now(UTC).isoformat(timespec="seconds"),
        command=config.command,
        quick=config.quick,
        reps=config.reps,
        machine=machine(browser_version),
        networks=dict(scenes[0].networks) if scenes else {},
        devices=[DeviceInfo(d.id, d.label, d.simulated, d.source) for d in devices],
        headline=heads,
        scenes=scenes,
    )
    (out / "e2e.json").write_text(json.dumps(report.to_json(), indent=1))
    (out / "e2e.md").write_text(report_md(report))
    log(f"wrote {out / 'e2e.json'} and {out / 'e2e.md'}")
    for scene_name, nets in report.headline.items():
        for net, h in nets.items():
            log(f"  {scene_name} {net}: {json.dumps(h.to_json())}")
    return report
