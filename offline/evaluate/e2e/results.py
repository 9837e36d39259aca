"""The typed report of ``nerfhub bench e2e`` and its JSON (``OUT/e2e.json``): the
comparison rows, the headline, the targets, the latency analysis, each scene's report and
the whole ``E2EReport``, built on the per-load records of ``loads``.

Each dataclass writes its JSON object with ``to_json`` (keys in the order the report has
always had, so that reports stay comparable: ``benchmarks/results/e2e/``, docs/results/
e2e.md) and reads it back with ``from_json``; ``E2EReport.from_json(doc).to_json() == doc``.
Two parts are other components' documents, carried as they come: a scene's
``benchmark_here`` (the viewer's ``nerfhub:benchmark`` event) and ``training``
(``training_figures.figures``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from nerfhub.offline.evaluate.e2e.config import NetworkConditions
from nerfhub.offline.evaluate.e2e.loads import (
    PARTS,
    JSONObject,
    LoadRecord,
    Negotiated,
    Summary,
)


def _networks(doc: dict[str, Sequence[float]]) -> dict[str, NetworkConditions]:
    return {n: NetworkConditions(c[0], c[1]) for n, c in doc.items()}


def _networks_json(networks: dict[str, NetworkConditions]) -> dict[str, list[float]]:
    """Networks as the report writes them: name → ``[mbps, rtt_ms]``."""
    return {n: [c.mbps, c.rtt_ms] for n, c in networks.items()}


#: the figures of one side of a comparison row, in the report's order
SIDE_FIGURES = (
    "latency_ms",
    "network_ms",
    *PARTS[:3],
    "render_ms",
    "bytes",
    "wire_bytes",
    "fps",
    "psnr_ref_db",
    "ssim_ref",
    "psnr_gt_db",
    "ssim_gt",
)


@dataclass(frozen=True)
class SideStats:
    """One side (nerfhub or the baseline) of a comparison row: a summary per figure."""

    latency_ms: Summary | None
    network_ms: Summary | None
    manifest_ms: Summary | None
    download_ms: Summary | None
    decode_ms: Summary | None
    render_ms: Summary | None
    bytes: Summary | None
    wire_bytes: Summary | None
    fps: Summary | None
    psnr_ref_db: Summary | None
    ssim_ref: Summary | None
    psnr_gt_db: Summary | None
    ssim_gt: Summary | None

    def figure(self, name: str) -> Summary | None:
        """The summary of figure ``name`` (one of ``SIDE_FIGURES``)."""
        if name not in SIDE_FIGURES:
            raise KeyError(name)
        value: Summary | None = getattr(self, name)
        return value

    def to_json(self) -> JSONObject:
        return {k: None if (s := self.figure(k)) is None else s.to_json() for k in SIDE_FIGURES}

    @staticmethod
    def from_json(doc: JSONObject) -> SideStats:
        return SideStats(**{k: Summary.from_json(doc.get(k)) for k in SIDE_FIGURES})


@dataclass(frozen=True)
class ComparisonRow:
    """One (device class, context, network): negotiated vs the baseline (``stats.points``).
    ``fps_network``: where its fps was measured (``None``: a simulated class's LUT)."""

    device: str
    simulated: bool
    context: str
    qtol: float
    fps_target: float
    groups: tuple[str, ...]
    network: str
    variant: str
    width: int
    rule: str | None
    fps_network: str | None
    nerfhub: SideStats
    baseline: SideStats
    latency_reduction: float | None

    def side(self, tag: str) -> SideStats:
        """``nerfhub`` or ``baseline``."""
        return {"nerfhub": self.nerfhub, "baseline": self.baseline}[tag]

    def to_json(self) -> JSONObject:
        return {
            "device": self.device,
            "simulated": self.simulated,
            "context": self.context,
            "qtol": self.qtol,
            "fps_target": self.fps_target,
            "groups": list(self.groups),
            "network": self.network,
            "variant": self.variant,
            "width": self.width,
            "rule": self.rule,
            "fps_network": self.fps_network,
            "nerfhub": self.nerfhub.to_json(),
            "baseline": self.baseline.to_json(),
            "latency_reduction": self.latency_reduction,
        }

    @staticmethod
    def from_json(doc: JSONObject) -> ComparisonRow:
        return ComparisonRow(
            device=doc["device"],
            simulated=doc["simulated"],
            context=doc["context"],
            qtol=doc["qtol"],
            fps_target=doc["fps_target"],
            groups=tuple(doc["groups"]),
            network=doc["network"],
            variant=doc["variant"],
            width=doc["width"],
            rule=doc["rule"],
            fps_network=doc["fps_network"],
            nerfhub=SideStats.from_json(doc["nerfhub"]),
            baseline=SideStats.from_json(doc["baseline"]),
            latency_reduction=doc["latency_reduction"],
        )


@dataclass(frozen=True)
class Headline:
    """The paper's default context on one network, on the class that affords the widest MLP
    (``stats.headline``); drops are the baseline's minus nerfhub's, on ``psnr_basis``."""

    latency_reduction: float | None
    psnr_drop_db: float | None
    ssim_drop: float | None
    psnr_basis: str
    fps: float | None
    baseline_fps: float | None
    fps_network: str | None
    device: str
    variant: str
    width: int
    latency_ms: float | None
    baseline_latency_ms: float | None
    bytes: float | None
    baseline_bytes: float | None
    wire_bytes: float | None
    baseline_wire_bytes: float | None
    size_reduction: float | None
    network: NetworkConditions

    def to_json(self) -> JSONObject:
        return {
            "latency_reduction": self.latency_reduction,
            "psnr_drop_db": self.psnr_drop_db,
            "ssim_drop": self.ssim_drop,
            "psnr_basis": self.psnr_basis,
            "fps": self.fps,
            "baseline_fps": self.baseline_fps,
            "fps_network": self.fps_network,
            "device": self.device,
            "variant": self.variant,
            "width": self.width,
            "latency_ms": self.latency_ms,
            "baseline_latency_ms": self.baseline_latency_ms,
            "bytes": self.bytes,
            "baseline_bytes": self.baseline_bytes,
            "wire_bytes": self.wire_bytes,
            "baseline_wire_bytes": self.baseline_wire_bytes,
            "size_reduction": self.size_reduction,
            "network": {"mbps": self.network.mbps, "rtt_ms": self.network.rtt_ms},
        }

    @staticmethod
    def from_json(doc: JSONObject) -> Headline:
        net = doc["network"]
        return Headline(
            **{k: v for k, v in doc.items() if k != "network"},
            network=NetworkConditions(net["mbps"], net["rtt_ms"]),
        )


@dataclass(frozen=True)
class TargetCheck:
    """One of issue 7's targets: ``ok`` is ``None`` where there is no target or figure;
    ``why`` explains a miss where the harness can."""

    check: str
    target: str
    measured: str
    ok: bool | None
    why: str = ""

    def to_json(self) -> JSONObject:
        return {
            "check": self.check,
            "target": self.target,
            "measured": self.measured,
            "ok": self.ok,
            "why": self.why,
        }

    @staticmethod
    def from_json(doc: JSONObject) -> TargetCheck:
        return TargetCheck(doc["check"], doc["target"], doc["measured"], doc["ok"], doc["why"])


@dataclass(frozen=True)
class LatencyParts:
    """Medians (ms) of the parts of a latency."""

    manifest_ms: float | None
    download_ms: float | None
    decode_ms: float | None
    render_ms: float | None

    def besides_download(self) -> float:
        """The parts that do not shrink with the bytes: manifest, decode, first frame."""
        return sum((x or 0.0) for x in (self.manifest_ms, self.decode_ms, self.render_ms))

    def to_json(self) -> JSONObject:
        return {
            "manifest_ms": self.manifest_ms,
            "download_ms": self.download_ms,
            "decode_ms": self.decode_ms,
            "render_ms": self.render_ms,
        }

    @staticmethod
    def from_json(doc: JSONObject) -> LatencyParts:
        return LatencyParts(*(doc[k] for k in PARTS))


@dataclass(frozen=True)
class LatencyAnalysis:
    """Where the headline's latency goes (``stats.analysis``): the parts of both loads,
    the baseline's download share, and the reduction the bytes alone would allow."""

    nerfhub: LatencyParts
    baseline: LatencyParts
    baseline_download_share: float | None
    size_reduction: float | None
    download_bound: float | None

    def side(self, tag: str) -> LatencyParts:
        return {"nerfhub": self.nerfhub, "baseline": self.baseline}[tag]

    def to_json(self) -> JSONObject:
        return {
            "parts": {"nerfhub": self.nerfhub.to_json(), "baseline": self.baseline.to_json()},
            "baseline_download_share": self.baseline_download_share,
            "size_reduction": self.size_reduction,
            "download_bound": self.download_bound,
        }

    @staticmethod
    def from_json(doc: JSONObject) -> LatencyAnalysis:
        return LatencyAnalysis(
            LatencyParts.from_json(doc["parts"]["nerfhub"]),
            LatencyParts.from_json(doc["parts"]["baseline"]),
            doc["baseline_download_share"],
            doc["size_reduction"],
            doc["download_bound"],
        )


@dataclass(frozen=True)
class ReferenceFrame:
    """The frame quality is measured against: the highest-quality variant at ``view``."""

    variant: str
    psnr_db: float
    view: tuple[str, int]

    def to_json(self) -> JSONObject:
        return {"variant": self.variant, "psnr_db": self.psnr_db, "view": list(self.view)}

    @staticmethod
    def from_json(doc: JSONObject) -> ReferenceFrame:
        return ReferenceFrame(doc["variant"], doc["psnr_db"], (doc["view"][0], doc["view"][1]))


@dataclass(frozen=True)
class DeviceInfo:
    """A device class as the report lists it."""

    id: str
    label: str
    simulated: bool
    source: str

    def to_json(self) -> JSONObject:
        return {
            "id": self.id,
            "label": self.label,
            "simulated": self.simulated,
            "source": self.source,
        }

    @staticmethod
    def from_json(doc: JSONObject) -> DeviceInfo:
        return DeviceInfo(doc["id"], doc["label"], doc["simulated"], doc["source"])


@dataclass(frozen=True)
class SceneReport:
    """Everything one scene's run measured and derived."""

    name: str
    store: str
    type: str
    widths: list[int]
    baseline_bytes: int
    networks: dict[str, NetworkConditions]
    reference: ReferenceFrame
    ground_truth: str | None
    negotiation: dict[str, Negotiated]
    benchmark_here: JSONObject | None
    headline_network: str
    sweep_network: str
    targets: list[TargetCheck]
    analysis: LatencyAnalysis
    training: JSONObject | None
    points: list[ComparisonRow]
    loads: list[LoadRecord]
    plots: list[str]

    def to_json(self) -> JSONObject:
        return {
            "name": self.name,
            "store": self.store,
            "type": self.type,
            "widths": list(self.widths),
            "baseline_bytes": self.baseline_bytes,
            "networks": _networks_json(self.networks),
            "reference": self.reference.to_json(),
            "ground_truth": self.ground_truth,
            "negotiation": {k: n.to_json() for k, n in self.negotiation.items()},
            "benchmark_here": self.benchmark_here,
            "headline_network": self.headline_network,
            "sweep_network": self.sweep_network,
            "targets": [t.to_json() for t in self.targets],
            "analysis": self.analysis.to_json(),
            "training": self.training,
            "points": [p.to_json() for p in self.points],
            "loads": [ld.to_json() for ld in self.loads],
            "plots": list(self.plots),
        }

    @staticmethod
    def from_json(doc: JSONObject) -> SceneReport:
        return SceneReport(
            name=doc["name"],
            store=doc["store"],
            type=doc["type"],
            widths=list(doc["widths"]),
            baseline_bytes=doc["baseline_bytes"],
            networks=_networks(doc["networks"]),
            reference=ReferenceFrame.from_json(doc["reference"]),
            ground_truth=doc["ground_truth"],
            negotiation={k: Negotiated.from_json(n) for k, n in doc["negotiation"].items()},
            benchmark_here=doc["benchmark_here"],
            headline_network=doc["headline_network"],
            sweep_network=doc["sweep_network"],
            targets=[TargetCheck.from_json(t) for t in doc["targets"]],
            analysis=LatencyAnalysis.from_json(doc["analysis"]),
            training=doc["training"],
            points=[ComparisonRow.from_json(p) for p in doc["points"]],
            loads=[LoadRecord.from_json(ld) for ld in doc["loads"]],
            plots=list(doc["plots"]),
        )


#: the layout version of ``e2e.json``
SCHEMA = 2


@dataclass(frozen=True)
class E2EReport:
    """``OUT/e2e.json``: the run, the machine, the device classes, the headline per scene
    and network, and each scene's report."""

    generated: str
    command: str
    quick: bool
    reps: int
    machine: dict[str, str]
    networks: dict[str, NetworkConditions]
    devices: list[DeviceInfo]
    headline: dict[str, dict[str, Headline]]
    scenes: list[SceneReport]
    schema: int = SCHEMA

    def to_json(self) -> JSONObject:
        return {
            "schema": self.schema,
            "generated": self.generated,
            "command": self.command,
            "quick": self.quick,
            "reps": self.reps,
            "machine": dict(self.machine),
            "networks": _networks_json(self.networks),
            "devices": [d.to_json() for d in self.devices],
            "headline": {
                s: {n: h.to_json() for n, h in nets.items()} for s, nets in self.headline.items()
            },
            "scenes": [s.to_json() for s in self.scenes],
        }

    @staticmethod
    def from_json(doc: JSONObject) -> E2EReport:
        return E2EReport(
            schema=doc["schema"],
            generated=doc["generated"],
            command=doc["command"],
            quick=doc["quick"],
            reps=doc["reps"],
            machine=dict(doc["machine"]),
            networks=_networks(doc["networks"]),
            devices=[DeviceInfo.from_json(d) for d in doc["devices"]],
            headline={
                s: {n: Headline.from_json(h) for n, h in nets.items()}
                for s, nets in doc["headline"].items()
            },
            scenes=[SceneReport.from_json(s) for s in doc["scenes"]],
        )
