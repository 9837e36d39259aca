"""Request context: parsing, validation, bucket normalization, Vary and cache keys."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nerfhub.errors import InputError
from nerfhub.server.context import (
    ACCEPT_CH,
    FPS_BUCKETS,
    TOLERANCE_BUCKETS_DB,
    Context,
    ContextError,
    parse_context,
)

ALL_CONSULTED = [
    "NeRF-Device-Class",
    "NeRF-Quality-Tolerance",
    "NeRF-FPS-Target",
    "Save-Data",
    "Downlink",
    "RTT",
    "ECT",
]


def test_defaults_are_the_papers() -> None:
    ctx = parse_context({}, {})
    assert (ctx.device_class, ctx.tolerance_db, ctx.fps_target) == (None, 0.0, 30)
    assert not ctx.save_data
    assert ctx.network is None


def test_header_names_match_case_insensitively_and_ids_fold() -> None:
    ctx = parse_context({"nerf-device-class": "Pixel-7", "NERF-FPS-TARGET": "60"}, {})
    assert (ctx.device_class, ctx.fps_target) == ("pixel-7", 60)


def test_surrounding_whitespace_is_dropped() -> None:
    assert parse_context({"NeRF-FPS-Target": " 60\t"}, {}).fps_target == 60


def test_query_parameters_win_over_headers() -> None:
    headers = {"NeRF-FPS-Target": "60", "NeRF-Quality-Tolerance": "5", "NeRF-Device-Class": "a"}
    ctx = parse_context(headers, {"fps": "24", "qtol": "1", "device": "b"})
    assert (ctx.fps_target, ctx.tolerance_db, ctx.device_class) == (24, 1.0, "b")


def test_a_header_overridden_by_the_query_is_not_validated() -> None:
    assert parse_context({"NeRF-FPS-Target": "fast"}, {"fps": "30"}).fps_target == 30


@pytest.mark.parametrize(
    ("value", "bucket"),
    [
        ("0", 0.0),
        ("0.4", 0.0),
        ("0.7", 0.5),
        ("1.99", 1.0),
        ("4.999", 3.0),
        ("10", 10.0),
        ("99", 10.0),
    ],
)
def test_tolerance_rounds_down(value: str, bucket: float) -> None:
    assert parse_context({"NeRF-Quality-Tolerance": value}, {}).tolerance_db == bucket


@pytest.mark.parametrize(
    ("value", "bucket"),
    [("0.5", 15), ("15", 15), ("25", 30), ("30", 30), ("30.01", 45), ("61", 90), ("500", 120)],
)
def test_fps_target_rounds_up(value: str, bucket: int) -> None:
    assert parse_context({"NeRF-FPS-Target": value}, {}).fps_target == bucket


@pytest.mark.parametrize(
    ("downlink", "rtt", "expect"),
    [
        ("0", "0", (0.05, 50)),
        ("1.7", "125", (1.0, 200)),
        ("10", "50", (10.0, 50)),
        ("900", "9000", (50.0, 3200)),
    ],
)
def test_network_hints_round_to_the_slower_side(
    downlink: str, rtt: str, expect: tuple[float, int]
) -> None:
    ctx = parse_context({"Downlink": downlink, "RTT": rtt}, {})
    assert (ctx.downlink_mbps, ctx.rtt_ms) == expect


@pytest.mark.parametrize(("value", "bucket"), [("0", 0.25), ("0.5", 0.5), ("3", 2.0), ("64", 8.0)])
def test_device_memory_rounds_down_to_the_spec_values(value: str, bucket: float) -> None:
    assert parse_context({"Device-Memory": value}, {}).device_memory_gib == bucket


def test_save_data_and_ect_tokens_are_case_insensitive() -> None:
    ctx = parse_context({"Save-Data": "On", "ECT": "3G"}, {})
    assert ctx.save_data
    assert ctx.ect == "3g"


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("NeRF-FPS-Target", "0"),
        ("NeRF-FPS-Target", "-30"),
        ("NeRF-FPS-Target", "1e3"),
        ("NeRF-FPS-Target", "inf"),
        ("NeRF-FPS-Target", "nan"),
        ("NeRF-FPS-Target", "1_0"),
        ("NeRF-FPS-Target", "\u0663\u0660"),  # Arabic-Indic digits: float() takes them
        ("NeRF-FPS-Target", "1001"),
        ("NeRF-Quality-Tolerance", "-1"),
        ("NeRF-Quality-Tolerance", "101"),
        ("NeRF-Quality-Tolerance", ""),
        ("NeRF-Device-Class", "my phone"),
        ("NeRF-Device-Class", "-lead"),
        ("NeRF-Device-Class", "\u212a"),  # KELVIN SIGN lower-cases to ASCII "k"
        ("NeRF-Device-Class", "a" * 49),
        ("Save-Data", "yes"),
        ("Downlink", "fast"),
        ("RTT", "1.5"),
        ("ECT", "5g"),
        ("Device-Memory", "-1"),
    ],
)
def test_malformed_values_are_refused_naming_the_field(name: str, value: str) -> None:
    with pytest.raises(ContextError, match=f"header {name}") as info:
        parse_context({name: value}, {})
    assert info.value.field == f"header {name}"
    assert "expected" in str(info.value)


def test_a_malformed_query_parameter_is_named_as_such() -> None:
    with pytest.raises(ContextError, match="query parameter qtol: 'lots'"):
        parse_context({}, {"qtol": "lots"})


def test_context_errors_are_400_input_errors() -> None:
    with pytest.raises(InputError) as info:
        parse_context({"RTT": "soon"}, {})
    assert info.value.http_status == 400


def test_the_echoed_value_is_escaped_and_cut() -> None:
    with pytest.raises(ContextError) as info:
        parse_context({"NeRF-Device-Class": "\n<script>" + "\u00e9" * 1000}, {})
    assert len(info.value.value) <= 40
    assert "\n" not in str(info.value)
    assert "\u00e9" not in str(info.value)


def test_vary_names_every_consulted_header_even_absent_ones() -> None:
    assert parse_context({}, {}).vary_headers() == ALL_CONSULTED


def test_vary_leaves_out_query_overrides_unused_ect_and_device_memory() -> None:
    ctx = parse_context({"Downlink": "5", "RTT": "100", "Device-Memory": "4"}, {"fps": "60"})
    assert ctx.vary_headers() == [
        "NeRF-Device-Class",
        "NeRF-Quality-Tolerance",
        "Save-Data",
        "Downlink",
        "RTT",
    ]


def test_accept_ch_asks_for_the_five_hints() -> None:
    assert ACCEPT_CH == "Save-Data, Downlink, RTT, ECT, Device-Memory"


def test_cache_key_spells_the_buckets() -> None:
    ctx = parse_context({"NeRF-Device-Class": "pixel-7", "Downlink": "7", "RTT": "90"}, {})
    assert ctx.cache_key() == "d=pixel-7;q=0;f=30;s=0;bw=5;rtt=100;ect=-"


def test_cache_key_ignores_what_no_rule_uses() -> None:
    plain = parse_context({"Downlink": "5", "RTT": "100"}, {})
    extra = parse_context({"Downlink": "5", "RTT": "100", "ECT": "4g", "Device-Memory": "8"}, {})
    assert plain.cache_key() == extra.cache_key()


def test_ect_fills_a_missing_network_figure() -> None:
    net = parse_context({"ECT": "2g", "Downlink": "1"}, {}).network
    assert net is not None
    assert (net.rtt_ms, net.downlink_mbps, net.sources) == (1400.0, 1.0, ("Downlink", "ECT"))


def test_context_equality_ignores_where_values_came_from() -> None:
    assert parse_context({"NeRF-FPS-Target": "60"}, {}) == parse_context({}, {"fps": "60"})


# -- properties ---------------------------------------------------------------------------

_NAMES = st.sampled_from(
    [
        "NeRF-Device-Class",
        "NeRF-Quality-Tolerance",
        "NeRF-FPS-Target",
        "Save-Data",
        "Downlink",
        "RTT",
        "ECT",
        "Device-Memory",
        "X-Other",
    ]
)
_VALUES = st.one_of(
    st.text(max_size=60),
    st.text(alphabet="0123456789.-e_ ", max_size=12),
    st.sampled_from(["on", "OFF", "4g", "slow-2g", "pixel-7", "30", "0.5", "1e400"]),
    # huge values, built by repetition (drawing 20k random characters is slow)
    st.builds(lambda s, n: s * n, st.text(min_size=1, max_size=4), st.integers(1000, 5000)),
)
_QUERY = st.dictionaries(st.sampled_from(["device", "qtol", "fps", "variant"]), _VALUES)


@settings(max_examples=300)
@given(headers=st.dictionaries(_NAMES, _VALUES), query=_QUERY)
def test_parse_context_raises_nothing_but_context_error(
    headers: dict[str, str], query: dict[str, str]
) -> None:
    shown = ""
    try:
        parse_context(headers, query)
    except ContextError as exc:
        shown = exc.value
    assert len(shown) <= 40


_FPS_TEXT = st.decimals(min_value="0.001", max_value="1000", places=3).map(str)
_TOL_TEXT = st.decimals(min_value="0", max_value="100", places=3).map(str)
_DOWNLINK_TEXT = st.decimals(min_value="0", max_value="1000", places=2).map(str)


@given(
    fps=_FPS_TEXT,
    tol=_TOL_TEXT,
    downlink=st.none() | _DOWNLINK_TEXT,
    rtt=st.none() | st.integers(0, 10**6).map(str),
    ect=st.none() | st.sampled_from(["slow-2g", "2g", "3g", "4g"]),
    save=st.none() | st.sampled_from(["on", "off"]),
    device=st.none() | st.from_regex(r"[A-Za-z0-9][A-Za-z0-9-]{0,20}", fullmatch=True),
)
def test_normalization_is_idempotent(
    fps: str,
    tol: str,
    downlink: str | None,
    rtt: str | None,
    ect: str | None,
    save: str | None,
    device: str | None,
) -> None:
    given_headers = {"NeRF-FPS-Target": fps, "NeRF-Quality-Tolerance": tol}
    for name, value in (
        ("Downlink", downlink),
        ("RTT", rtt),
        ("ECT", ect),
        ("Save-Data", save),
        ("NeRF-Device-Class", device),
    ):
        if value is not None:
            given_headers[name] = value
    ctx = parse_context(given_headers, {})
    again = parse_context(ctx.headers(), {})
    assert again == ctx
    assert again.cache_key() == ctx.cache_key()
    assert ctx.fps_target in FPS_BUCKETS
    assert ctx.tolerance_db in TOLERANCE_BUCKETS_DB


@given(a=_FPS_TEXT, b=_FPS_TEXT, qa=_TOL_TEXT, qb=_TOL_TEXT)
def test_equal_buckets_give_equal_keys(a: str, b: str, qa: str, qb: str) -> None:
    ca = parse_context({"NeRF-FPS-Target": a, "NeRF-Quality-Tolerance": qa}, {})
    cb = parse_context({}, {"fps": b, "qtol": qb})
    same = (ca.fps_target, ca.tolerance_db) == (cb.fps_target, cb.tolerance_db)
    assert (ca.cache_key() == cb.cache_key()) == same
    assert (ca == cb) == same


def test_a_context_built_directly_derives_its_network() -> None:
    net = Context(downlink_mbps=2.5).network
    assert net is not None
    assert (net.downlink_mbps, net.rtt_ms) == (2.5, 100.0)
