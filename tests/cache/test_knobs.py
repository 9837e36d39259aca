"""The knobs of paper §3.2.2 Table 1 (``nerfhub.cache.knobs``): ranges, validation, the id."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nerfhub.cache.knobs import KNOB_NAMES, KNOB_RANGES, N_CONFIGS, Knobs
from nerfhub.errors import InputError

EXAMPLE = Knobs(width=16, bd=4, cf=5, cs=1, png_cl=9, qp=11, qt=12, draco_cl=6)

knobs_strategy = st.builds(
    Knobs,
    width=st.integers(1, 4096),
    **{k: st.integers(lo, hi) for k, (lo, hi) in KNOB_RANGES.items()},
)


def test_design_space_is_table_1() -> None:
    assert N_CONFIGS == 8 * 11 * 5 * 10 * 9 * 5 * 7 == 1_386_000
    assert dict(KNOB_RANGES) == {
        "bd": (1, 8),
        "cf": (0, 10),
        "cs": (0, 4),
        "png_cl": (0, 9),
        "qp": (6, 14),
        "qt": (10, 14),
        "draco_cl": (0, 6),
    }


@pytest.mark.parametrize(
    ("name", "value"),
    [(k, v) for k, (lo, hi) in KNOB_RANGES.items() for v in (lo - 1, hi + 1)],
)
def test_each_knob_outside_its_range_is_rejected_by_name(name: str, value: int) -> None:
    lo, hi = KNOB_RANGES[name]
    with pytest.raises(InputError, match=rf"knob {name}={value} .*range {lo}\.\.{hi}"):
        Knobs.from_dict(16, {**EXAMPLE.as_dict(), name: value})


@pytest.mark.parametrize("width", [0, -16, True, 16.0, "16", None])
def test_width_must_be_a_positive_int(width: object) -> None:
    with pytest.raises(InputError, match="width"):
        Knobs.from_dict(width, EXAMPLE.as_dict())  # type: ignore[arg-type]


def test_id_and_record() -> None:
    assert EXAMPLE.id == "w16-bd4-cf5-cs1-pl9-qp11-qt12-dl6"
    assert EXAMPLE.as_dict() == {
        "bd": 4,
        "cf": 5,
        "cs": 1,
        "png_cl": 9,
        "qp": 11,
        "qt": 12,
        "draco_cl": 6,
    }
    from_numpy = Knobs.from_dict(
        np.int64(16), {k: np.int32(v) for k, v in EXAMPLE.as_dict().items()}
    )
    assert from_numpy == EXAMPLE
    assert type(from_numpy.qp) is int


@given(knobs_strategy)
def test_id_and_dict_round_trip(k: Knobs) -> None:
    assert Knobs.from_id(k.id) == k
    assert Knobs.from_dict(k.width, k.as_dict()) == k


@settings(max_examples=300)
@given(st.text(alphabet="w0123456789-bdcfsplqt ", max_size=40))
def test_from_id_accepts_only_canonical_ids(text: str) -> None:
    try:
        k = Knobs.from_id(text)
    except InputError:
        return
    assert k.id == text


@pytest.mark.parametrize(
    "text",
    [
        "",
        "baseline",
        "w16",
        "w16-bd4-cf5-cs1-pl9-qp11-qt12",
        "w16-bd4-cf5-cs1-pl9-qp11-qt12-dl6 ",
        " w16-bd4-cf5-cs1-pl9-qp11-qt12-dl6",
        "W16-BD4-CF5-CS1-PL9-QP11-QT12-DL6",
        "w016-bd4-cf5-cs1-pl9-qp11-qt12-dl6",
        "w16-bd4-cf5-cs1-pl9-qt12-qp11-dl6",
        "w16-bd-4-cf5-cs1-pl9-qp11-qt12-dl6",
        "w16-bd4-cf5-cs1-pl9-qp11-qt12-dl6-x1",
        "w16-bd9-cf5-cs1-pl9-qp11-qt12-dl6",
        "w0-bd4-cf5-cs1-pl9-qp11-qt12-dl6",
        "w١٦-bd4-cf5-cs1-pl9-qp11-qt12-dl6",
        "w" + "9" * 5000 + "-bd4-cf5-cs1-pl9-qp11-qt12-dl6",
    ],
)
def test_garbage_ids_are_rejected(text: str) -> None:
    with pytest.raises(InputError):
        Knobs.from_id(text)


def test_knob_record_must_have_exactly_the_seven_keys() -> None:
    with pytest.raises(InputError, match="exactly the keys"):
        Knobs.from_dict(16, {**EXAMPLE.as_dict(), "width": 16})
    with pytest.raises(InputError, match="exactly the keys"):
        Knobs.from_dict(16, {"bd": 4})


def test_the_id_spells_the_knobs_in_table_order() -> None:
    assert tuple(KNOB_RANGES) == KNOB_NAMES
    assert Knobs.from_dict(16, {k: KNOB_RANGES[k][0] for k in KNOB_NAMES}).id == (
        "w16-bd1-cf0-cs0-pl0-qp6-qt10-dl0"
    )
