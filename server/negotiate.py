"""Negotiation: which variant of a scene a request gets (paper §3.2; docs/serving.md).

A pure function of the catalog, the device class's smoothness table and the request's
:class:`~nerfhub.server.context.Context`; no I/O, microseconds per call on a
:class:`PreparedCatalog` (``benchmarks/bench_negotiation.py``,
``benchmarks/results/negotiation.json``).

The paper's rule (``critical-width+quality``):

1. Critical width (§3.2.1): the largest width whose LUT fps for the catalog's scene type
   meets the fps target; if none does, the fastest width. Without a table for the device
   class and scene type (an unknown class, or none given), the narrowest width, which is
   the fastest (fps falls with width, paper Fig. 21), and ``benchmark_wanted`` asks the
   client to run the benchmark. Widths the table lacks are not considered.
2. Quality (§3.2.2): on the critical width's Pareto front (sorted by size), the smallest
   variant whose ``psnr_db`` is at least the baseline's minus the tolerance; if none is,
   the width's best-quality variant (``fallback-best-quality``).

Beyond the paper, when the request carries network hints (``Downlink``, ``RTT``, ``ECT``)
the latency rule (``latency``) minimizes a predicted time to first frame over every width
that meets the fps target (the critical width alone when none does)::

    latency = ROUND_TRIPS · RTT + size · (8 / downlink + DECODE_S_PER_BYTE) + 1 / fps(width)

taking on each width the smallest qualifying variant (within a width the latency grows
with size, so that one is the width's best). The paper's optimality argument (a wider MLP
has the better quality-size trade-off) makes this the critical width's answer most of the
time; the rule catches the fronts where it is not. ``Save-Data: on`` (``save-data``) takes
the smallest qualifying variant over the same widths: bytes first, whatever the latency.
If no variant of those widths qualifies, both fall back to the critical width's best.

``pinned`` (``?variant=``) bypasses all of it: a variant id, ``baseline``, or ``best`` (the
highest-quality variant in the catalog).

The model ignores TCP slow start (a few more round trips for a variant under the
bandwidth-delay product) and shader compilation (milliseconds on a real GPU,
docs/facts.md § Headless Chromium and SwiftShader).
"""

from __future__ import annotations

from bisect import bisect_left
from collections.abc import Mapping
from dataclasses import dataclass
from itertools import accumulate
from typing import Final

from nerfhub.cache.knobs import VARIANT_ID, VARIANT_ID_RULE
from nerfhub.cache.lut import seed_fps
from nerfhub.cache.schema import CatalogDocument, CatalogError, Variant
from nerfhub.errors import InputError
from nerfhub.server.context import Context

__all__ = [
    "DECODE_S_PER_BYTE",
    "PINNED_BASELINE",
    "PINNED_BEST",
    "ROUND_TRIPS",
    "Choice",
    "NegotiationError",
    "PreparedCatalog",
    "VariantNotFound",
    "negotiate",
    "prepare",
]

#: Round trips before the bytes flow: (1) connection setup, or the CORS preflight the
#: NeRF-* headers trigger cross-origin, (2) the manifest, (3) the four blobs, fetched in
#: parallel over one connection.
ROUND_TRIPS: Final = 3
#: Decode cost on a phone-class device, seconds per downloaded byte: about 40 MB/s of
#: compressed input. PNG inflate + unfilter of the feature atlases dominates the bytes
#: (a 4096² RGBA8 atlas is 16.7 Mpixel); Draco
#: decodes slower per byte but is the small share; the MLP JSON is negligible.
DECODE_S_PER_BYTE: Final = 1.0 / 40e6
PINNED_BASELINE: Final = "baseline"
PINNED_BEST: Final = "best"

_LIST_IDS = 4


class NegotiationError(InputError):
    """A request negotiation cannot answer (400), e.g. a malformed pinned variant id."""


class VariantNotFound(NegotiationError):  # noqa: N818 (names what happened)
    """``?variant=ID`` names no variant of the scene (404)."""

    http_status = 404

    def __init__(self, scene: str, vid: str, known: list[str]) -> None:
        shown = ", ".join(known[:_LIST_IDS])
        more = f" and {len(known) - _LIST_IDS} more" if len(known) > _LIST_IDS else ""
        super().__init__(
            f"scene {scene!r} has no variant {vid!r}; pin {PINNED_BASELINE!r}, {PINNED_BEST!r} "
            f"or one of the ids under variants in its catalog ({shown}{more})"
        )
        self.scene = scene
        self.variant_id = vid


@dataclass(frozen=True, slots=True)
class _Front:
    """One width's Pareto front, sorted by size, with what the searches need."""

    width: int
    variants: tuple[Variant, ...]
    sizes: tuple[int, ...]
    psnr: tuple[float, ...]
    #: reach[i] = max(psnr[: i + 1]), non-decreasing: the first i with reach[i] ≥ t is
    #: the smallest variant with psnr ≥ t, found by bisection even on a front that is
    #: not strictly Pareto
    reach: tuple[float, ...]
    #: the best-quality variant (the smallest of them on a tie)
    best: int

    def smallest_within(self, threshold: float) -> int:
        """Index of the smallest variant with ``psnr_db ≥ threshold``, or -1."""
        i = bisect_left(self.reach, threshold)
        return i if i < len(self.reach) else -1


@dataclass(frozen=True, slots=True)
class PreparedCatalog:
    """A catalog with its fronts sorted and indexed once (see :func:`prepare`)."""

    name: str
    scene_type: str
    widths: tuple[int, ...]
    baseline: Variant
    fronts: Mapping[int, _Front]
    by_id: Mapping[str, Variant]
    best: Variant
    document: CatalogDocument


@dataclass(frozen=True, slots=True)
class Choice:
    """What negotiation chose, and why."""

    variant: Variant
    width: int
    #: ``critical-width+quality``, ``latency``, ``save-data``, ``pinned`` or
    #: ``fallback-best-quality``
    rule: str
    #: why, in a few short sentences
    reasons: tuple[str, ...]
    #: the LUT's fps for the variant's width, None without a measurement
    predicted_fps: float | None
    #: the variant's PSNR against the reference render (catalog ``psnr_db``)
    predicted_psnr_db: float
    size_bytes: int
    #: predicted time to first frame, None without network hints
    predicted_latency_s: float | None
    #: the client should run the benchmark: the table lacks some of the catalog's widths
    benchmark_wanted: bool
    #: the critical width (paper §3.2.1) of this context, whatever the rule
    critical_width: int
    #: the variant is within the tolerance of the baseline's quality
    meets_quality: bool
    #: its width meets the fps target, None without a measurement
    meets_fps: bool | None


def prepare(catalog: CatalogDocument) -> PreparedCatalog:
    """Index ``catalog`` (a validated document) for :func:`negotiate`: do it once per catalog."""
    fronts: dict[int, _Front] = {}
    for width in catalog["widths"]:
        variants = tuple(sorted(catalog["variants"][str(width)], key=_size))
        if not variants:
            path = f"variants.{width}"
            raise CatalogError(f"{path}: expected at least one variant", path=path)
        psnr = tuple(v["psnr_db"] for v in variants)
        fronts[width] = _Front(
            width=width,
            variants=variants,
            sizes=tuple(v["size_bytes"] for v in variants),
            psnr=psnr,
            reach=tuple(accumulate(psnr, max)),
            best=psnr.index(max(psnr)),
        )
    baseline = catalog["baseline"]
    everything = [baseline, *(v for f in fronts.values() for v in f.variants)]
    return PreparedCatalog(
        name=catalog["name"],
        scene_type=catalog["scene"]["type"],
        widths=tuple(catalog["widths"]),
        baseline=baseline,
        fronts=fronts,
        by_id={v["id"]: v for v in everything},
        best=min(everything, key=lambda v: (-v["psnr_db"], v["size_bytes"])),
        document=catalog,
    )


def negotiate(
    catalog: CatalogDocument | PreparedCatalog,
    lut: Mapping[str, Mapping[int, float]] | None,
    ctx: Context,
    *,
    pinned: str | None = None,
) -> Choice:
    """Choose the variant for ``ctx`` (module docstring).

    ``lut``: the device class's table, ``{scene_type: {width: fps}}``
    (:meth:`nerfhub.cache.lut.LUTStore.table`), or None when the class has none.
    ``pinned``: a variant id, ``baseline`` or ``best``. Raises :class:`VariantNotFound`
    (404) for an unknown id and :class:`NegotiationError` (400) for a malformed one.
    """
    p = catalog if isinstance(catalog, PreparedCatalog) else prepare(catalog)
    table = None if lut is None else lut.get(p.scene_type)
    target = ctx.fps_target

    # Paper §3.2.1: the critical width.
    meeting: list[int] = []
    fastest, fastest_fps, measured = p.widths[0], -1.0, 0
    if table:
        for w in p.widths:
            f = table.get(w)
            if f is None:
                continue
            measured += 1
            if f >= target:
                meeting.append(w)
            if f >= fastest_fps:  # a tie goes to the wider, as the paper keeps the largest
                fastest, fastest_fps = w, f
    benchmark_wanted = measured < len(p.widths)
    if meeting:
        critical = meeting[-1]
        why_width = (
            f"critical width {critical}: the widest whose measured "
            f"{_fps(table, critical)} fps meets the {target} fps target"
        )
    elif measured:
        critical = fastest
        why_width = (
            f"no width reaches {target} fps on this device; the fastest is "
            f"{critical} at {fastest_fps:.3g} fps"
        )
    else:
        critical = p.widths[0]
        who = f"device class {ctx.device_class!r}" if ctx.device_class else "no device class"
        why_width = (
            f"no smoothness table for {who} and {p.scene_type} scenes: the narrowest "
            f"width {critical}, the fastest (benchmark wanted)"
        )

    threshold = p.baseline["psnr_db"] - ctx.tolerance_db
    if pinned is not None:
        chosen, rule = _pinned(p, pinned), "pinned"
        why = f"pinned by ?variant={pinned}"
    else:
        chosen, rule, why = _choose(p, table, ctx, meeting or [critical], critical, threshold)

    width = chosen["width"]
    fps = None if table is None else table.get(width)
    latency = None
    net = ctx.network
    if net is not None:
        latency = (
            ROUND_TRIPS * net.rtt_ms / 1000.0
            + chosen["size_bytes"] * _seconds_per_byte(net.downlink_mbps)
            + 1.0 / _frame_fps(table, width)
        )
    return Choice(
        variant=chosen,
        width=width,
        rule=rule,
        reasons=(why_width, why),
        predicted_fps=fps,
        predicted_psnr_db=chosen["psnr_db"],
        size_bytes=chosen["size_bytes"],
        predicted_latency_s=latency,
        benchmark_wanted=benchmark_wanted,
        critical_width=critical,
        meets_quality=chosen["psnr_db"] >= threshold,
        meets_fps=None if fps is None else fps >= target,
    )


def _choose(
    p: PreparedCatalog,
    table: Mapping[int, float] | None,
    ctx: Context,
    candidates: list[int],
    critical: int,
    threshold: float,
) -> tuple[Variant, str, str]:
    """The variant, rule and reason of an unpinned request (module docstring)."""
    tol = f"{ctx.tolerance_db:g} dB"
    net = ctx.network
    if ctx.save_data or net is not None:
        # Save-Data ranks by bytes; the latency rule by predicted seconds (the round trips
        # are the same for every variant, so they are left out here). Ties: better quality.
        per_byte = 1.0 if ctx.save_data or net is None else _seconds_per_byte(net.downlink_mbps)
        best: tuple[float, float, Variant] | None = None
        for w in candidates:
            front = p.fronts[w]
            i = front.smallest_within(threshold)
            if i < 0:
                continue
            cost = front.sizes[i] * per_byte
            if not ctx.save_data:
                cost += 1.0 / _frame_fps(table, w)
            if best is None or (cost, -front.psnr[i]) < best[:2]:
                best = (cost, -front.psnr[i], front.variants[i])
        if best is not None:
            widths = ", ".join(map(str, candidates))
            if ctx.save_data:
                why = f"Save-Data: the smallest variant within {tol} of the baseline"
                return best[2], "save-data", f"{why} over widths {widths}"
            why = f"the lowest predicted latency within {tol} of the baseline"
            return best[2], "latency", f"{why} over widths {widths}"
    else:
        # Paper §3.2.2: the smallest variant of the critical width's front that qualifies.
        front = p.fronts[critical]
        i = front.smallest_within(threshold)
        if i >= 0:
            v = front.variants[i]
            why = (
                f"the smallest variant of width {critical} within {tol} of the baseline "
                f"({v['psnr_db']:.2f} ≥ {threshold:.2f} dB)"
            )
            return v, "critical-width+quality", why
    front = p.fronts[critical]
    v = front.variants[front.best]
    why = (
        f"no variant within {tol} of the baseline ({p.baseline['psnr_db']:.2f} dB): "
        f"width {critical}'s best quality, {v['psnr_db']:.2f} dB"
    )
    return v, "fallback-best-quality", why


def _pinned(p: PreparedCatalog, pinned: str) -> Variant:
    if pinned == PINNED_BASELINE:
        return p.baseline
    if pinned == PINNED_BEST:
        return p.best
    found = p.by_id.get(pinned)
    if found is not None:
        return found
    if VARIANT_ID.fullmatch(pinned) is None:
        shown = ascii(pinned[:80])
        shown = shown if len(shown) <= 40 else shown[:37] + "..."
        raise NegotiationError(
            f"variant: {shown} is not a variant id ({VARIANT_ID_RULE}), "
            f"{PINNED_BASELINE!r} or {PINNED_BEST!r}"
        )
    raise VariantNotFound(p.name, pinned, [v for v in p.by_id if v != PINNED_BASELINE])


def _seconds_per_byte(downlink_mbps: float) -> float:
    """Transfer plus decode time of one byte."""
    return 8.0 / (downlink_mbps * 1e6) + DECODE_S_PER_BYTE


def _frame_fps(table: Mapping[int, float] | None, width: int) -> float:
    """The fps the first frame is rendered at: measured, else the seed (cache.lut)."""
    fps = None if table is None else table.get(width)
    return seed_fps(width) if fps is None else fps


def _fps(table: Mapping[int, float] | None, width: int) -> str:
    return "?" if table is None else f"{table[width]:.3g}"


def _size(v: Variant) -> int:
    return v["size_bytes"]
