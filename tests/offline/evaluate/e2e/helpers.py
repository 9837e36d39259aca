"""A synthetic scene run for the statistics and report tests: two networks, a measured class
that negotiates ``w64`` and a simulated class that negotiates ``w16``, and loads as
``run.run_scene`` records them (no browser)."""

from __future__ import annotations

from pathlib import Path

from nerfhub.offline.evaluate.e2e.config import NetworkConditions, contexts
from nerfhub.offline.evaluate.e2e.devices import DeviceClass, measured_device
from nerfhub.offline.evaluate.e2e.loads import LoadRecord, Negotiated, PageLoad, Scores
from nerfhub.offline.evaluate.e2e.report import report_md
from nerfhub.offline.evaluate.e2e.results import DeviceInfo, E2EReport, ReferenceFrame
from nerfhub.offline.evaluate.e2e.run import scene_report
from nerfhub.offline.evaluate.e2e.scene import SceneRun

SWEEP = "paper-equivalent"
CONDITIONS = {
    "10": NetworkConditions(10.0, 80.0),
    SWEEP: NetworkConditions(8.0, 10.0),
    "550": NetworkConditions(550.0, 10.0),
}


def record(net: str, kind: str, variant: str, width: int, fps: float | None) -> LoadRecord:
    """A load as ``run_scene`` records it (less the frame)."""
    load = PageLoad(
        query=f"scene=s&variant={variant}",
        variant=variant,
        width=width,
        rule="r",
        bytes=1000 if kind == "pinned" else 400,
        wire_bytes=900 if kind == "pinned" else 350,
        latency_ms=900.0 if net == "10" else 300.0,
        parts={"manifest_ms": 20.0, "download_ms": 200.0, "decode_ms": 50.0, "render_ms": 30.0},
        blobs={},
        network_ms=210.0,
        fps_events=[] if fps is None else [fps],
        fps=fps,
        console_errors=[],
    )
    return LoadRecord(load, Scores(30.0, 0.95), net, 0, kind)


def negotiated(variant: str, width: int, meets_fps: bool | None = None) -> Negotiated:
    return Negotiated(variant, width, 400, "r", width, meets_fps)


def scene_run(networks: tuple[str, ...] = ("10", SWEEP)) -> SceneRun:
    """A scene run on ``networks`` whose measured class negotiates ``w64`` and simulated class
    ``w16``; only the sweep network's loads of ``w64`` and of the baseline have fps."""
    lut = {"synthetic": {16: 40.0, 64: 10.0}}
    sim = DeviceClass("sim", "a LUT", simulated=True, source="test", tables=lut)
    dev = measured_device()
    run = SceneRun(
        name="s",
        store=Path("store"),
        catalog={
            "scene": {"type": "synthetic"},
            "widths": [16, 64],
            "baseline": {"size_bytes": 1000},
        },
        networks={n: CONDITIONS[n] for n in networks},
        devices=[dev, sim],
        contexts=contexts(quick=True),
        reps=1,
        reference=ReferenceFrame("w64", 31.0, ("test", 0)),
    )
    for ctx in run.contexts:
        run.negotiation[f"{dev.id}/{ctx.name}"] = negotiated("w64", 64)
        run.negotiation[f"{sim.id}/{ctx.name}"] = negotiated("w16", 16)
    for net in networks:
        # the sweep network: the measured class's variant and the baseline have their window;
        # another network: every load ends at the first frame
        on = net == run.sweep_net
        run.loads += [
            record(net, "negotiated", "w64", 64, 12.0 if on else None),
            record(net, "negotiated", "w16", 16, None),
            record(net, "pinned", "baseline", 16, 20.0 if on else None),
        ]
        if on:
            run.loads += [
                record(net, "negotiated", "w64", 64, 14.0),
                record(net, "pinned", "baseline", 16, 22.0),
            ]
    return run


def report_of(run: SceneRun) -> E2EReport:
    """The report ``run_e2e`` makes of ``run`` (no plots)."""
    scene, head = scene_report(run, None)
    return E2EReport(
        generated="now",
        command="nerfhub bench e2e",
        quick=True,
        reps=run.reps,
        machine={},
        networks=run.networks,
        devices=[DeviceInfo(d.id, d.label, d.simulated, d.source) for d in run.devices],
        headline={run.name: head},
        scenes=[scene],
    )


def markdown(run: SceneRun) -> str:
    return report_md(report_of(run))
