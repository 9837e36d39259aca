"""The statistics of a scene's loads (pure): the comparison rows, the headline and where
its latency goes.

A simulated class sees a load with its LUT's render time and fps in place of the measuring
browser's (``device_latency``). A measured class's fps on a network whose loads carry none
(the 5 s window runs on the sweep network only) is that of the same variant's loads on the
sweep network: the window starts at the first frame, after the last byte, so the network
does not enter it.
"""

from __future__ import annotations

from dataclasses import dataclass

from nerfhub.offline.evaluate.e2e.devices import DeviceClass
from nerfhub.offline.evaluate.e2e.loads import LoadRecord, Summary, median
from nerfhub.offline.evaluate.e2e.results import (
    ComparisonRow,
    Headline,
    LatencyAnalysis,
    LatencyParts,
    SideStats,
)
from nerfhub.offline.evaluate.e2e.scene import SceneRun


@dataclass(frozen=True)
class DeviceView:
    """A load's latency, first-frame render time and fps as a device class sees it."""

    latency_ms: float
    render_ms: float | None
    fps: float | None


def device_latency(record: LoadRecord, dev: DeviceClass, scene_type: str) -> DeviceView:
    """A load as ``dev`` sees it: simulated classes take their LUT's render time and fps."""
    load = record.load
    if not dev.simulated:
        return DeviceView(load.latency_ms, load.parts.get("render_ms"), load.fps)
    fps = dev.fps(scene_type, load.width)
    render = 1000.0 / fps
    return DeviceView(load.latency_ms - (load.parts.get("render_ms") or 0.0) + render, render, fps)


def side_stats(
    loads: list[LoadRecord], fps_loads: list[LoadRecord], dev: DeviceClass, scene_type: str
) -> SideStats:
    """One side of a row: ``loads`` summarized, fps from ``fps_loads``."""
    seen = [device_latency(ld, dev, scene_type) for ld in loads]
    fps_seen = [device_latency(ld, dev, scene_type) for ld in fps_loads]

    def part(name: str) -> Summary | None:
        return Summary.of([ld.load.parts.get(name) for ld in loads])

    return SideStats(
        latency_ms=Summary.of([s.latency_ms for s in seen]),
        network_ms=Summary.of([ld.load.network_ms for ld in loads]),
        manifest_ms=part("manifest_ms"),
        download_ms=part("download_ms"),
        decode_ms=part("decode_ms"),
        render_ms=Summary.of([s.render_ms for s in seen]),
        bytes=Summary.of([ld.load.bytes for ld in loads]),
        wire_bytes=Summary.of([ld.load.wire_bytes for ld in loads]),
        fps=Summary.of([s.fps for s in fps_seen]),
        psnr_ref_db=Summary.of([ld.scores.psnr_ref_db for ld in loads]),
        ssim_ref=Summary.of([ld.scores.ssim_ref for ld in loads]),
        psnr_gt_db=Summary.of([ld.scores.psnr_gt_db for ld in loads]),
        ssim_gt=Summary.of([ld.scores.ssim_gt for ld in loads]),
    )


def points(run: SceneRun) -> list[ComparisonRow]:
    """Every (device, context, network): negotiated vs baseline, medians with min-max.

    A measured class's fps on a network whose loads carry none is that of the same
    variant's loads on the sweep network (the negotiated variant's for ``nerfhub``, the
    pinned baseline's for ``baseline``); the row's ``fps_network`` names the network its fps
    was measured on (``None`` for a simulated class, whose fps is its LUT's)."""

    def loads_of(net: str, variant: str | None) -> list[LoadRecord]:
        """The negotiated loads of ``variant`` on ``net``, or its pinned ones (``None``)."""
        return [
            ld
            for ld in run.loads
            if ld.network == net
            and (
                ld.kind == "pinned"
                if variant is None
                else ld.kind == "negotiated" and ld.load.variant == variant
            )
        ]

    out = []
    for dev in run.devices:
        for ctx in run.contexts:
            neg = run.chosen(dev, ctx)
            for net in run.networks:
                if ctx.name != "default" and net != run.sweep_net:
                    continue
                mine, base = loads_of(net, neg.variant), loads_of(net, None)
                fps_net: str | None = None
                fps_mine, fps_base = mine, base
                if not dev.simulated:
                    fps_net = net
                    measured = any(ld.load.fps is not None for ld in (*mine, *base))
                    if not measured and net != run.sweep_net:
                        fps_net = run.sweep_net
                        fps_mine = loads_of(fps_net, neg.variant)
                        fps_base = loads_of(fps_net, None)
                nerfhub = side_stats(mine, fps_mine, dev, run.scene_type)
                baseline = side_stats(base, fps_base, dev, run.scene_type)
                ln, lb = median(nerfhub.latency_ms), median(baseline.latency_ms)
                out.append(
                    ComparisonRow(
                        device=dev.id,
                        simulated=dev.simulated,
                        context=ctx.name,
                        qtol=ctx.qtol,
                        fps_target=ctx.fps,
                        groups=ctx.groups,
                        network=net,
                        variant=neg.variant,
                        width=neg.width,
                        rule=neg.rule,
                        fps_network=fps_net,
                        nerfhub=nerfhub,
                        baseline=baseline,
                        latency_reduction=None if not (ln and lb) else 1.0 - ln / lb,
                    )
                )
    return out


def find_row(rows: list[ComparisonRow], device: str, context: str, network: str) -> ComparisonRow:
    """The row of ``device`` in ``context`` on ``network``."""
    return next(
        r for r in rows if r.device == device and r.context == context and r.network == network
    )


def headline(run: SceneRun, rows: list[ComparisonRow]) -> dict[str, Headline]:
    """The paper's default context on the device class that affords the widest MLP: the
    widest critical width that meets the fps target (a class where no width meets it, which
    falls back to its fastest, affords none and ranks below), the measured class on a tie."""

    def affords(d: DeviceClass) -> tuple[bool, int, bool]:
        n = run.chosen(d, "default")
        return (n.meets_fps is True, int(n.width), not d.simulated)

    widest = max(run.devices, key=affords)
    ref = run.reference.variant if run.reference is not None else "the reference"
    out = {}
    for net, cond in run.networks.items():
        row = find_row(rows, widest.id, "default", net)
        n, b = row.nerfhub, row.baseline
        gt = median(n.psnr_gt_db) is not None and median(b.psnr_gt_db) is not None
        pkey, skey = ("psnr_gt_db", "ssim_gt") if gt else ("psnr_ref_db", "ssim_ref")
        qn, qb = median(n.figure(pkey)), median(b.figure(pkey))
        sn, sb = median(n.figure(skey)), median(b.figure(skey))
        bn, bb = median(n.bytes), median(b.bytes)
        out[net] = Headline(
            latency_reduction=row.latency_reduction,
            psnr_drop_db=None if qn is None or qb is None else qb - qn,
            ssim_drop=None if sn is None or sb is None else sb - sn,
            psnr_basis="ground truth" if gt else f"frame of {ref}",
            fps=median(n.fps),
            baseline_fps=median(b.fps),
            fps_network=row.fps_network,
            device=widest.id + (" (simulated)" if widest.simulated else ""),
            variant=row.variant,
            width=row.width,
            latency_ms=median(n.latency_ms),
            baseline_latency_ms=median(b.latency_ms),
            bytes=bn,
            baseline_bytes=bb,
            wire_bytes=median(n.wire_bytes),
            baseline_wire_bytes=median(b.wire_bytes),
            size_reduction=None if not (bn and bb) else 1.0 - bn / bb,
            network=cond,
        )
    return out


def analysis(
    head: dict[str, Headline], rows: list[ComparisonRow], run: SceneRun
) -> LatencyAnalysis:
    """Where the headline's latency goes: the parts of both loads, and the reduction the
    bytes alone would allow if download were all of the latency."""
    h = head[run.headline_net]
    row = find_row(rows, h.device.split(" ")[0], "default", run.headline_net)

    def parts(side: SideStats) -> LatencyParts:
        return LatencyParts(
            median(side.manifest_ms),
            median(side.download_ms),
            median(side.decode_ms),
            median(side.render_ms),
        )

    nerfhub, baseline = parts(row.nerfhub), parts(row.baseline)
    lb = h.baseline_latency_ms or 0.0
    dl = baseline.download_ms or 0.0
    return LatencyAnalysis(
        nerfhub=nerfhub,
        baseline=baseline,
        baseline_download_share=None if not lb else dl / lb,
        size_reduction=h.size_reduction,
        # the reduction if every part but the download stayed the baseline's
        download_bound=None if not lb or h.size_reduction is None else dl * h.size_reduction / lb,
    )
