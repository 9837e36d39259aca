"""Negotiation: critical width, quality adaptation, latency / Save-Data rules, pinning."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, cast

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nerfhub.cache.schema import CatalogDocument
from nerfhub.server.context import FPS_BUCKETS, TOLERANCE_BUCKETS_DB, Context
from nerfhub.server.negotiate import (
    DECODE_S_PER_BYTE,
    ROUND_TRIPS,
    Choice,
    NegotiationError,
    VariantNotFound,
    negotiate,
    prepare,
)

LUT = {"synthetic": {16: 120.0, 32: 70.0, 48: 50.0, 64: 35.0}}


def catalog(
    fronts: Mapping[int, Sequence[tuple[int, float]]],
    *,
    baseline_psnr: float = 30.0,
    scene_type: str = "synthetic",
) -> CatalogDocument:
    """A catalog with just what negotiation reads: per width (size, psnr) pairs."""
    widths = sorted(fronts)
    variants: dict[str, list[dict[str, Any]]] = {}
    for w in widths:
        variants[str(w)] = [
            {"id": f"w{w}-{i}", "width": w, "psnr_db": psnr, "size_bytes": size}
            for i, (size, psnr) in enumerate(sorted(fronts[w]))
        ]
    doc = {
        "name": "demo",
        "scene": {"type": scene_type, "resolution": [64, 64]},
        "widths": widths,
        "baseline": {
            "id": "baseline",
            "width": widths[0],
            "psnr_db": baseline_psnr,
            "size_bytes": 10**7,
        },
        "variants": variants,
    }
    return cast(CatalogDocument, doc)


# Width 16 tops out below the baseline; wider widths reach it at larger sizes.
DOC = catalog(
    {
        16: [(100, 25.0), (200, 27.0), (300, 29.0)],
        32: [(150, 26.0), (250, 29.5), (400, 31.0)],
        48: [(180, 27.0), (280, 30.0), (450, 32.0)],
        64: [(220, 28.0), (320, 30.5), (500, 33.0)],
    }
)


def test_the_critical_width_is_the_widest_meeting_the_target() -> None:
    d = negotiate(DOC, LUT, Context(fps_target=45))
    assert (d.critical_width, d.width) == (48, 48)
    assert d.predicted_fps == 50.0
    assert d.meets_fps


def test_when_no_width_meets_the_target_the_fastest_is_taken() -> None:
    d = negotiate(DOC, {"synthetic": {16: 100.0, 32: 70.0}}, Context(fps_target=120))
    assert (d.critical_width, d.meets_fps) == (16, False)
    assert "no width reaches 120 fps" in d.reasons[0]


def test_without_a_lut_the_narrowest_width_and_a_benchmark_request() -> None:
    d = negotiate(DOC, None, Context(device_class="new-phone", tolerance_db=10.0))
    assert (d.width, d.benchmark_wanted, d.predicted_fps, d.meets_fps) == (16, True, None, None)
    assert "'new-phone'" in d.reasons[0]


def test_a_lut_for_the_other_scene_type_counts_as_none() -> None:
    d = negotiate(DOC, {"forward": LUT["synthetic"]}, Context(tolerance_db=10.0))
    assert (d.width, d.benchmark_wanted) == (16, True)


def test_a_lut_missing_a_width_still_wants_a_benchmark() -> None:
    d = negotiate(DOC, {"synthetic": {16: 120.0, 32: 70.0}}, Context())
    assert (d.critical_width, d.benchmark_wanted) == (32, True)


def test_quality_takes_the_smallest_variant_within_the_tolerance() -> None:
    d = negotiate(DOC, LUT, Context(fps_target=60, tolerance_db=1.0))
    assert d.variant["id"] == "w32-1"  # 29.5 dB ≥ 30 − 1, 250 bytes
    assert (d.rule, d.meets_quality) == ("critical-width+quality", True)


def test_the_tolerance_is_relative_to_the_baseline() -> None:
    doc = catalog({32: [(150, 26.0), (250, 29.5)]}, baseline_psnr=27.0)
    assert negotiate(doc, LUT, Context(fps_target=60)).variant["id"] == "w32-1"
    assert negotiate(doc, LUT, Context(fps_target=60, tolerance_db=1.0)).variant["id"] == "w32-0"


def test_when_nothing_qualifies_the_best_quality_of_the_width() -> None:
    d = negotiate(DOC, LUT, Context(fps_target=120))
    assert (d.rule, d.variant["id"], d.meets_quality) == ("fallback-best-quality", "w16-2", False)


def test_save_data_takes_the_smallest_qualifying_over_widths_meeting_fps() -> None:
    d = negotiate(DOC, LUT, Context(fps_target=30, tolerance_db=0.5, save_data=True))
    assert (d.rule, d.variant["id"]) == ("save-data", "w32-1")  # 250 < 280 < 320 bytes


def test_the_latency_rule_predicts_time_to_first_frame() -> None:
    ctx = Context(fps_target=45, tolerance_db=0.5, downlink_mbps=1.0, rtt_ms=100)
    d = negotiate(DOC, LUT, ctx)
    assert (d.rule, d.variant["id"]) == ("latency", "w32-1")
    size = d.size_bytes
    expect = ROUND_TRIPS * 0.1 + size * (8 / 1e6 + DECODE_S_PER_BYTE) + 1 / 70.0
    assert d.predicted_latency_s == pytest.approx(expect)


def test_on_a_fast_link_the_faster_first_frame_can_win() -> None:
    doc = catalog({16: [(100_000, 30.0)], 64: [(99_000, 30.0)]})
    lut = {"synthetic": {16: 1000.0, 64: 30.0}}
    slow = negotiate(doc, lut, Context(downlink_mbps=0.05, rtt_ms=50))
    fast = negotiate(doc, lut, Context(downlink_mbps=50.0, rtt_ms=50))
    assert (slow.width, fast.width) == (64, 16)


def test_without_network_hints_there_is_no_latency_figure() -> None:
    assert negotiate(DOC, LUT, Context()).predicted_latency_s is None


@pytest.mark.parametrize(
    ("pin", "vid"), [("w48-2", "w48-2"), ("baseline", "baseline"), ("best", "w64-2")]
)
def test_pinning_returns_that_variant(pin: str, vid: str) -> None:
    d = negotiate(DOC, LUT, Context(), pinned=pin)
    assert (d.rule, d.variant["id"]) == ("pinned", vid)


def test_an_unknown_pinned_id_is_a_404_naming_it() -> None:
    with pytest.raises(VariantNotFound, match=r"no variant 'w99-1'.*baseline") as info:
        negotiate(DOC, LUT, Context(), pinned="w99-1")
    assert info.value.http_status == 404


def test_a_malformed_pinned_id_is_a_400() -> None:
    with pytest.raises(NegotiationError, match="not a variant id") as info:
        negotiate(DOC, LUT, Context(), pinned="../../etc\n")
    assert info.value.http_status == 400


def test_a_prepared_catalog_decides_as_the_document() -> None:
    ctx = Context(fps_target=45, tolerance_db=2.0)
    assert negotiate(prepare(DOC), LUT, ctx) == negotiate(DOC, LUT, ctx)


def test_prepare_sorts_a_front_given_out_of_order() -> None:
    doc = catalog({16: [(100, 25.0), (300, 29.0)]})
    doc["variants"]["16"].reverse()
    assert negotiate(doc, LUT, Context(tolerance_db=2.0)).variant["id"] == "w16-1"


# -- properties ---------------------------------------------------------------------------


@st.composite
def catalogs(draw: st.DrawFn) -> CatalogDocument:
    widths = draw(st.lists(st.sampled_from([8, 16, 32, 48, 64, 96]), min_size=1, unique=True))
    point = st.tuples(st.integers(1, 10**7), st.floats(10.0, 45.0))
    fronts = {w: draw(st.lists(point, min_size=1, max_size=8)) for w in widths}
    return catalog(
        fronts,
        baseline_psnr=draw(st.floats(15.0, 40.0)),
        scene_type=draw(st.sampled_from(["synthetic", "forward"])),
    )


@st.composite
def luts(draw: st.DrawFn) -> dict[str, dict[int, float]] | None:
    table = draw(
        st.dictionaries(st.sampled_from([8, 16, 32, 48, 64, 96, 128]), st.floats(1.0, 300.0))
    )
    return draw(
        st.sampled_from([None, {"synthetic": table}, {"synthetic": table, "forward": table}])
    )


contexts = st.builds(
    Context,
    tolerance_db=st.sampled_from(TOLERANCE_BUCKETS_DB),
    fps_target=st.sampled_from(FPS_BUCKETS),
    save_data=st.booleans(),
    downlink_mbps=st.none() | st.sampled_from([0.05, 1.0, 10.0, 50.0]),
    rtt_ms=st.none() | st.sampled_from([50, 400]),
)


def _variants(doc: CatalogDocument) -> list[dict[str, Any]]:
    return [cast(dict[str, Any], v) for vs in doc["variants"].values() for v in vs]


def _table(doc: CatalogDocument, lut: Mapping[str, Mapping[int, float]] | None) -> dict[int, float]:
    table = (lut or {}).get(doc["scene"]["type"], {})
    return {w: f for w, f in table.items() if w in doc["widths"]}


def _decide(doc: CatalogDocument, lut: Any, ctx: Context) -> Choice:
    return negotiate(prepare(doc), lut, ctx)


@settings(max_examples=100)
@given(doc=catalogs(), lut=luts(), ctx=contexts)
def test_the_choice_is_a_variant_of_the_catalog(
    doc: CatalogDocument, lut: Any, ctx: Context
) -> None:
    d = _decide(doc, lut, ctx)
    assert d.variant in _variants(doc)
    assert d.width == d.variant["width"]


@settings(max_examples=100)
@given(doc=catalogs(), lut=luts(), ctx=contexts)
def test_quality_is_met_whenever_the_critical_width_can_meet_it(
    doc: CatalogDocument, lut: Any, ctx: Context
) -> None:
    d = _decide(doc, lut, ctx)
    threshold = doc["baseline"]["psnr_db"] - ctx.tolerance_db
    if any(v["psnr_db"] >= threshold for v in doc["variants"][str(d.critical_width)]):
        assert d.variant["psnr_db"] >= threshold
        assert d.meets_quality


@settings(max_examples=100)
@given(doc=catalogs(), lut=luts(), ctx=contexts)
def test_fps_is_met_whenever_some_width_meets_it(
    doc: CatalogDocument, lut: Any, ctx: Context
) -> None:
    d = _decide(doc, lut, ctx)
    table = _table(doc, lut)
    meeting = [w for w, f in table.items() if f >= ctx.fps_target]
    if meeting:
        assert table[d.width] >= ctx.fps_target
        assert d.critical_width == max(meeting)
    if not table:
        assert (d.width, d.benchmark_wanted) == (min(doc["widths"]), True)


@settings(max_examples=100)
@given(doc=catalogs(), lut=luts(), ctx=contexts, more=st.sampled_from(TOLERANCE_BUCKETS_DB))
def test_a_larger_tolerance_never_gives_a_larger_variant(
    doc: CatalogDocument, lut: Any, ctx: Context, more: float
) -> None:
    strict = Context(tolerance_db=min(ctx.tolerance_db, more), fps_target=ctx.fps_target)
    loose = Context(tolerance_db=max(ctx.tolerance_db, more), fps_target=ctx.fps_target)
    prepared = prepare(doc)
    small = negotiate(prepared, lut, loose)
    assert small.size_bytes <= negotiate(prepared, lut, strict).size_bytes


@settings(max_examples=100)
@given(doc=catalogs(), lut=luts(), ctx=contexts, data=st.data())
def test_pinned_always_returns_the_pinned_one(
    doc: CatalogDocument, lut: Any, ctx: Context, data: st.DataObject
) -> None:
    vid = data.draw(st.sampled_from([v["id"] for v in _variants(doc)] + ["baseline"]))
    assert negotiate(doc, lut, ctx, pinned=vid).variant["id"] == vid


@settings(max_examples=100)
@given(doc=catalogs(), lut=luts(), ctx=contexts)
def test_the_default_rule_is_the_smallest_qualifying_variant_of_the_critical_width(
    doc: CatalogDocument, lut: Any, ctx: Context
) -> None:
    ctx = Context(tolerance_db=ctx.tolerance_db, fps_target=ctx.fps_target)
    d = _decide(doc, lut, ctx)
    threshold = doc["baseline"]["psnr_db"] - ctx.tolerance_db
    front = doc["variants"][str(d.critical_width)]
    ok = [v for v in front if v["psnr_db"] >= threshold]
    if ok:
        assert d.size_bytes == min(v["size_bytes"] for v in ok)
    else:
        assert d.predicted_psnr_db == max(v["psnr_db"] for v in front)


@settings(max_examples=100)
@given(doc=catalogs(), lut=luts(), ctx=contexts)
def test_the_latency_rule_finds_the_lowest_predicted_latency(
    doc: CatalogDocument, lut: Any, ctx: Context
) -> None:
    d = _decide(doc, lut, ctx)
    if d.rule != "latency":
        return
    prepared = prepare(doc)
    threshold = doc["baseline"]["psnr_db"] - ctx.tolerance_db
    rivals = [
        negotiate(prepared, lut, ctx, pinned=v["id"]).predicted_latency_s
        for v in _variants(doc)
        if v["psnr_db"] >= threshold and v["width"] in _meeting(doc, lut, ctx)
    ]
    assert d.predicted_latency_s is not None
    assert all(d.predicted_latency_s <= r + 1e-9 for r in rivals if r is not None)


def _meeting(doc: CatalogDocument, lut: Any, ctx: Context) -> set[int]:
    table = _table(doc, lut)
    meeting = {w for w, f in table.items() if f >= ctx.fps_target}
    return meeting or {_decide(doc, lut, ctx).critical_width}
