"""What one browser load measured, and what the server negotiated: the records a run
collects before any statistics (``PageLoad``, ``Scores``, ``LoadRecord``, ``Negotiated``),
and the ``Summary`` of a figure over loads.

Each writes its JSON object with ``to_json`` (keys in the order ``OUT/e2e.json`` has them,
docs/results/e2e.md) and reads it back with ``from_json``.
"""

from __future__ import annotations

import statistics
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

#: a JSON object another component wrote (passed through unchanged)
JSONObject = dict[str, Any]
#: the parts of a load's latency, in the viewer's order (``nerfhub:first-frame``)
PARTS = ("manifest_ms", "download_ms", "decode_ms", "render_ms")


@dataclass(frozen=True)
class Summary:
    """Median, min, max and count of a figure over loads."""

    median: float
    min: float
    max: float
    n: int

    @staticmethod
    def of(values: Sequence[float | None]) -> Summary | None:
        """The summary of the values that are there (``None`` if none is)."""
        vals = [v for v in values if v is not None]
        if not vals:
            return None
        return Summary(statistics.median(vals), min(vals), max(vals), len(vals))

    def to_json(self) -> JSONObject:
        return {"median": self.median, "min": self.min, "max": self.max, "n": self.n}

    @staticmethod
    def from_json(doc: JSONObject | None) -> Summary | None:
        return None if doc is None else Summary(doc["median"], doc["min"], doc["max"], doc["n"])


def median(s: Summary | None) -> float | None:
    return None if s is None else s.median


@dataclass(frozen=True)
class PageLoad:
    """One fresh-context load of the viewer, as the browser measured it (``browser_load``).

    ``parts``: the viewer's latency parts (``PARTS``); ``blobs``: per blob, when it was
    requested, arrived and decoded (ms from the request) and its bytes; ``wire_bytes``: what
    crossed the network for the blobs (JSON ones gzip'd, docs/serving.md)."""

    query: str
    variant: str
    width: int
    rule: str | None
    bytes: int
    wire_bytes: int
    latency_ms: float
    parts: dict[str, float]
    blobs: dict[str, dict[str, float]]
    network_ms: float | None
    fps_events: list[float]
    fps: float | None
    console_errors: list[str]
    #: the first frame's RGB in [0, 1] (not in the JSON)
    frame: NDArray[np.float32] | None = field(default=None, repr=False, compare=False)

    def to_json(self) -> JSONObject:
        return {
            "query": self.query,
            "variant": self.variant,
            "width": self.width,
            "rule": self.rule,
            "bytes": self.bytes,
            "wire_bytes": self.wire_bytes,
            "latency_ms": self.latency_ms,
            "parts": dict(self.parts),
            "blobs": dict(self.blobs),
            "network_ms": self.network_ms,
            "fps_events": list(self.fps_events),
            "fps": self.fps,
            "console_errors": list(self.console_errors),
        }

    @staticmethod
    def from_json(doc: JSONObject) -> PageLoad:
        return PageLoad(
            query=doc["query"],
            variant=doc["variant"],
            width=doc["width"],
            rule=doc["rule"],
            bytes=doc["bytes"],
            wire_bytes=doc["wire_bytes"],
            latency_ms=doc["latency_ms"],
            parts=dict(doc["parts"]),
            blobs=dict(doc["blobs"]),
            network_ms=doc["network_ms"],
            fps_events=list(doc["fps_events"]),
            fps=doc["fps"],
            console_errors=list(doc["console_errors"]),
        )


@dataclass(frozen=True)
class Scores:
    """A frame's quality against the reference frame and, where present, ground truth."""

    psnr_ref_db: float
    ssim_ref: float
    psnr_gt_db: float | None = None
    ssim_gt: float | None = None

    def to_json(self) -> JSONObject:
        out: JSONObject = {"psnr_ref_db": self.psnr_ref_db, "ssim_ref": self.ssim_ref}
        if self.psnr_gt_db is not None:  # no ground truth: no keys (as the report has it)
            out.update(psnr_gt_db=self.psnr_gt_db, ssim_gt=self.ssim_gt)
        return out

    @staticmethod
    def from_json(doc: JSONObject) -> Scores:
        return Scores(
            doc["psnr_ref_db"], doc["ssim_ref"], doc.get("psnr_gt_db"), doc.get("ssim_gt")
        )


@dataclass(frozen=True)
class LoadRecord:
    """A scored load of a run: on ``network``, repetition ``rep``, ``negotiated`` or
    ``pinned`` (the baseline)."""

    load: PageLoad
    scores: Scores
    network: str
    rep: int
    kind: str

    def to_json(self) -> JSONObject:
        return {
            **self.load.to_json(),
            **self.scores.to_json(),
            "network": self.network,
            "rep": self.rep,
            "kind": self.kind,
        }

    @staticmethod
    def from_json(doc: JSONObject) -> LoadRecord:
        return LoadRecord(
            PageLoad.from_json(doc), Scores.from_json(doc), doc["network"], doc["rep"], doc["kind"]
        )


@dataclass(frozen=True)
class Negotiated:
    """What the server chose for one (device class, context): ``GET /scenes/NAME``."""

    variant: str
    width: int
    size_bytes: int
    rule: str | None
    critical_width: int | None = None
    meets_fps: bool | None = None

    def to_json(self) -> JSONObject:
        return {
            "variant": self.variant,
            "width": self.width,
            "size_bytes": self.size_bytes,
            "rule": self.rule,
            "critical_width": self.critical_width,
            "meets_fps": self.meets_fps,
        }

    @staticmethod
    def from_json(doc: JSONObject) -> Negotiated:
        return Negotiated(
            doc["variant"],
            doc["width"],
            doc["size_bytes"],
            doc["rule"],
            doc.get("critical_width"),
            doc.get("meets_fps"),
        )
