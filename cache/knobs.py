"""The encoding knobs of a variant (paper §3.2.2, Table 1), their ranges and the variant id.

A variant is one representation encoded with one knob tuple: the MLP ``width`` (fixed per
Pareto front) and the seven Table 1 knobs ``bd cf cs png_cl qp qt draco_cl``. This module
is their one home: the encoder (``nerfhub.offline.encode``) encodes a :class:`Knobs`, the
profiler searches over :data:`KNOB_RANGES`, and the catalog schema validates a variant's
``knobs`` record (:class:`KnobRecord`) against the same ranges. What each knob does to the
bytes is ``nerfhub.offline.encode.encoders``' docstring; the format is docs/formats.md
"Variant encoding".

The variant id spells every knob, ``w16-bd4-cf5-cs1-pl9-qp11-qt12-dl6``: :attr:`Knobs.id`
writes it, :meth:`Knobs.from_id` reads back exactly the ids it writes (no leading zeros,
no reordering), so an id names one tuple and a tuple has one id.

Standard library only (the lean server imports the catalog schema, which imports this).
"""

from __future__ import annotations

import math
import numbers
import re
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, TypedDict

from nerfhub.errors import InputError

__all__ = [
    "BASELINE_ENCODING",
    "IMPLICIT_QT",
    "KNOB_EXTRA",
    "KNOB_NAMES",
    "KNOB_RANGES",
    "N_CONFIGS",
    "VARIANT_ID",
    "VARIANT_ID_RULE",
    "KnobRecord",
    "Knobs",
    "baseline_knobs",
    "check_knob",
    "knob_values",
]

#: The seven Table 1 knobs, in the order the variant id spells them.
KNOB_NAMES = ("bd", "cf", "cs", "png_cl", "qp", "qt", "draco_cl")
# paper §3.2.2, Table 1: the knobs and their inclusive ranges (width is fixed per front)
KNOB_RANGES: Mapping[str, tuple[int, int]] = MappingProxyType(
    {
        "bd": (1, 8),
        "cf": (0, 10),
        "cs": (0, 4),
        "png_cl": (0, 9),
        "qp": (6, 14),
        "qt": (10, 14),
        "draco_cl": (0, 6),
    }
)
#: The ``qt`` value meaning "no texture coordinates": the decoder's triangle k samples
#: texel k (implicit texel addressing, beyond the paper; docs/formats.md).
IMPLICIT_QT = 0
#: Values beyond Table 1, accepted wherever the ranges are.
KNOB_EXTRA: Mapping[str, tuple[int, ...]] = MappingProxyType({"qt": (IMPLICIT_QT,)})
N_CONFIGS = math.prod(hi - lo + 1 for lo, hi in KNOB_RANGES.values())
assert N_CONFIGS == 1_386_000, N_CONFIGS  # paper §3.2.2: "1.386e6 possible configurations"
assert tuple(KNOB_RANGES) == KNOB_NAMES

#: The MobileNeRF baseline's encoding: 8 bits, libpng defaults at zlib level 9 (all filters,
#: default strategy), Draco at the top of Table 1's ranges.
BASELINE_ENCODING: Mapping[str, int] = MappingProxyType(
    {"bd": 8, "cf": 10, "cs": 0, "png_cl": 9, "qp": 14, "qt": 14, "draco_cl": 6}
)

#: What a catalog accepts as a variant id: the knobs' id, or a name such as ``baseline``.
VARIANT_ID_RULE = "1-128 characters from a-z 0-9 -"
VARIANT_ID = re.compile(r"[a-z0-9-]{1,128}", re.ASCII)

_FIELDS = ("width", *KNOB_NAMES)
_PREFIX = {
    "width": "w",
    "bd": "bd",
    "cf": "cf",
    "cs": "cs",
    "png_cl": "pl",
    "qp": "qp",
    "qt": "qt",
    "draco_cl": "dl",
}
_ID_RE = re.compile("-".join(f"{_PREFIX[k]}(?P<{k}>0|[1-9][0-9]*)" for k in _FIELDS), re.ASCII)
_ID_MAX_LEN = 64
_ID_EXAMPLE = "w16-bd4-cf5-cs1-pl9-qp11-qt12-dl6"


class KnobRecord(TypedDict):
    """A variant's knobs as the catalog stores them (``Knobs.as_dict``; width is beside)."""

    bd: int
    cf: int
    cs: int
    png_cl: int
    qp: int
    qt: int
    draco_cl: int


def knob_values(name: str) -> tuple[int, ...]:
    """Every value of a knob: its Table 1 range and ``KNOB_EXTRA``'s, ascending."""
    lo, hi = KNOB_RANGES[name]
    return tuple(sorted({*range(lo, hi + 1), *KNOB_EXTRA.get(name, ())}))


def check_knob(name: str, value: object) -> int:
    """``value`` as the int of knob ``name`` (``width`` or a Table 1 knob), else raise.

    Any integral type passes (numpy's included: profiles index knobs from arrays); a bool
    does not, though Python counts it as an integer.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise InputError(f"knob {name} must be an integer, got {value!r}")
    number = int(value)
    if name == "width":
        if number < 1:
            raise InputError(f"knob width must be a positive MLP width, got {number}")
        return number
    lo, hi = KNOB_RANGES[name]
    if not lo <= number <= hi and number not in KNOB_EXTRA.get(name, ()):
        extra = "".join(f" or {v}" for v in KNOB_EXTRA.get(name, ()))
        raise InputError(
            f"knob {name}={number} is outside its range {lo}..{hi} (paper Table 1){extra}"
        )
    return number


@dataclass(frozen=True)
class Knobs:
    """One variant's encoding (paper §3.2.2, Table 1); ``id`` names it in catalogs and URLs."""

    width: int  #: MLP hidden width (paper §3.1.1); one of the model's widths
    bd: int  #: feature bit depth, 1-8 (paper §3.1.2)
    cf: int  #: PNG row filter, 0-10
    cs: int  #: zlib strategy, 0-4
    png_cl: int  #: zlib level, 0-9
    qp: int  #: Draco position quantization bits, 6-14
    qt: int  #: Draco texture-coordinate quantization bits, 10-14; 0: none (implicit texels)
    draco_cl: int  #: Draco compression level, 0-6

    def __post_init__(self) -> None:
        for name in _FIELDS:
            object.__setattr__(self, name, check_knob(name, getattr(self, name)))

    @property
    def id(self) -> str:
        """``w16-bd4-cf5-cs1-pl9-qp11-qt12-dl6``: canonical, parsed back by ``from_id``."""
        return "-".join(f"{_PREFIX[k]}{getattr(self, k)}" for k in _FIELDS)

    @classmethod
    def from_id(cls, text: str) -> Knobs:
        m = _ID_RE.fullmatch(text) if isinstance(text, str) and len(text) <= _ID_MAX_LEN else None
        if m is None:
            raise InputError(f"{text!r:.80} is not a variant id; expected e.g. {_ID_EXAMPLE}")
        return cls(**{k: int(v) for k, v in m.groupdict().items()})

    @property
    def implicit(self) -> bool:
        """No texture coordinates: the decoder's triangle k samples texel k."""
        return self.qt == IMPLICIT_QT

    def as_dict(self) -> KnobRecord:
        """The seven Table 1 knobs (width is kept by whoever groups variants per width)."""
        return {
            "bd": self.bd,
            "cf": self.cf,
            "cs": self.cs,
            "png_cl": self.png_cl,
            "qp": self.qp,
            "qt": self.qt,
            "draco_cl": self.draco_cl,
        }

    @classmethod
    def from_dict(cls, width: int, d: Mapping[str, Any]) -> Knobs:
        if not isinstance(d, Mapping) or set(d) != set(KNOB_NAMES):
            got = sorted(map(str, d)) if isinstance(d, Mapping) else type(d).__name__
            raise InputError(
                f"knob record must have exactly the keys {list(KNOB_NAMES)}, got {got}"
            )
        return cls(width=width, **{k: d[k] for k in KNOB_NAMES})


def baseline_knobs(width: int) -> Knobs:
    """The MobileNeRF baseline encoding (``BASELINE_ENCODING``) at ``width``."""
    return Knobs.from_dict(width, BASELINE_ENCODING)
