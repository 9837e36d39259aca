"""The request context negotiation decides on (``GET /scenes/{name}``, paper §3.2).

The HTTP contract is docs/serving.md § Endpoints.

A viewer states its context in three request headers, or the same three query parameters
(the viewer URL ``/?scene=lego&qtol=1&fps=60`` passes them on):

==========================  =========  ================================================
header                      query      meaning
==========================  =========  ================================================
``NeRF-Device-Class``       ``device`` device class id: ``[a-z0-9][a-z0-9-]{0,47}``,
                                       case-folded; unknown ids are fine (no LUT yet)
``NeRF-Quality-Tolerance``  ``qtol``   quality drop accepted below the baseline, dB ≥ 0
``NeRF-FPS-Target``         ``fps``    frame rate to sustain, fps > 0
==========================  =========  ================================================

When a query parameter and its header are both given, the query parameter wins (the URL is
what the user or page author wrote; a header may be a stale client default), and the
header is then neither read nor validated nor named in ``Vary``.

Chromium's Client Hints (RFC 8942; the server advertises :data:`ACCEPT_CH`) are read too:
``Save-Data`` (``on``/``off``), ``Downlink`` (Mbit/s), ``RTT`` (ms), ``ECT`` (``slow-2g``,
``2g``, ``3g``, ``4g``) and ``Device-Memory`` (GiB).

Every value is validated (anything malformed is a 400 :class:`ContextError` naming the
field, the value, escaped and cut to 40 characters, and the accepted form) and then
NORMALIZED to a few buckets, so that the caches in front of the server (which key on raw
values of ``Vary``'d headers, and on our :meth:`Context.cache_key`) see few distinct
contexts. Each rounding goes to the side that keeps the promise:

- quality tolerance rounds DOWN to :data:`TOLERANCE_BUCKETS_DB` (never accept more loss
  than was tolerated);
- fps target rounds UP to :data:`FPS_BUCKETS` (never render slower than asked; targets
  above 120 are served as 120, the fastest refresh a LUT reliably measures);
- downlink rounds DOWN and RTT rounds UP (assume the slower network);
- device memory rounds down to the spec's powers of two, 0.25 to 8 GiB.

Defaults: 0 dB tolerance and 30 fps, the paper's §5.1 defaults.

``Vary`` (RFC 9110 §12.5.5) must name every header whose value, present OR absent,
selected the response: a response chosen at the default 30 fps because the request had
no ``NeRF-FPS-Target`` must not be served from a cache to a request that has one (RFC 9111
§4.1: an absent field only matches an absent field). So :meth:`Context.vary_headers` lists
the headers negotiation consulted, which is all of them except: those overridden by a
query parameter, ``ECT`` when ``Downlink`` and ``RTT`` are both known (ECT only fills a
missing one), and ``Device-Memory`` (validated and kept for metrics, but no rule uses it).

Standard library only.
"""

from __future__ import annotations

import re
from bisect import bisect_left, bisect_right
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Final

from nerfhub.cache.lut import DEVICE_CLASS, DEVICE_CLASS_RULE
from nerfhub.cache.schema import PSNR_CEILING_DB
from nerfhub.errors import InputError

__all__ = [
    "ACCEPT_CH",
    "DEFAULT_FPS",
    "DEFAULT_TOLERANCE_DB",
    "DEVICE_MEMORY_BUCKETS_GIB",
    "DOWNLINK_BUCKETS_MBPS",
    "ECT_NETWORK",
    "ECT_VALUES",
    "FPS_BUCKETS",
    "HEADER_DEVICE",
    "HEADER_FPS",
    "HEADER_TOLERANCE",
    "RTT_BUCKETS_MS",
    "TOLERANCE_BUCKETS_DB",
    "Context",
    "ContextError",
    "Network",
    "parse_context",
]

HEADER_DEVICE: Final = "NeRF-Device-Class"
HEADER_TOLERANCE: Final = "NeRF-Quality-Tolerance"
HEADER_FPS: Final = "NeRF-FPS-Target"
#: The ``Accept-CH`` response header value (RFC 8942 §3.1) asking Chromium for the hints.
ACCEPT_CH: Final = "Save-Data, Downlink, RTT, ECT, Device-Memory"

#: Paper §5.1: "the quality constraint and smoothness constraints are defaulted to zero
#: and 30 fps".
DEFAULT_TOLERANCE_DB: Final = 0.0
DEFAULT_FPS: Final = 30
#: Quality tolerance buckets (dB), rounded down to. Beyond 10 dB the fronts we build hold
#: nothing new (a width's front spans roughly 5-15 dB).
TOLERANCE_BUCKETS_DB: Final = (0.0, 0.5, 1.0, 2.0, 3.0, 5.0, 10.0)
#: FPS target buckets, rounded up to: film, common refresh rates and their halves.
FPS_BUCKETS: Final = (15, 24, 30, 45, 60, 90, 120)
#: Downlink buckets (Mbit/s), rounded down to (values under 0.05 count as 0.05). Chromium
#: reports at most 10 (a privacy cap); 50 is for non-browser clients on fast links.
DOWNLINK_BUCKETS_MBPS: Final = (0.05, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 50.0)
#: RTT buckets (ms), rounded up to (values over 3200 count as 3200).
RTT_BUCKETS_MS: Final = (50, 100, 200, 400, 800, 1600, 3200)
#: Device-Memory's own values (Device Memory spec §2.1), rounded down to.
DEVICE_MEMORY_BUCKETS_GIB: Final = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0)
ECT_VALUES: Final = ("slow-2g", "2g", "3g", "4g")
#: What an ECT says about the network when Downlink or RTT is missing: (RTT ms, Mbit/s).
#: slow-2g/2g/3g are the Network Information spec's thresholds (RTT at least, downlink at
#: most: the conservative ends); 4g only bounds them by 3g's, so it gets typical LTE
#: figures. The 4g row is also the assumption for a missing value with no ECT at all.
ECT_NETWORK: Final[Mapping[str, tuple[float, float]]] = {
    "slow-2g": (2000.0, 0.05),
    "2g": (1400.0, 0.07),
    "3g": (270.0, 0.7),
    "4g": (100.0, 5.0),
}
MAX_FPS_TARGET: Final = 1000.0

# Strict ASCII number forms: Python's float() would also take "1_0", "inf", "nan", "1e3"
# and non-ASCII digits, none of which a client should send.
_DECIMAL = re.compile(r"[0-9]{1,6}(?:\.[0-9]{1,6})?", re.ASCII)
_INTEGER = re.compile(r"[0-9]{1,7}", re.ASCII)
_DECIMAL_FORM = "a decimal number like 2 or 0.5"
_SHOW_AT_MOST = 40


class ContextError(InputError):
    """A malformed context header or query parameter (400)."""

    def __init__(self, field_name: str, value: str, accepted: str) -> None:
        shown = _show(value)
        super().__init__(f"{field_name}: {shown} is not valid; expected {accepted}")
        #: e.g. ``header NeRF-FPS-Target`` or ``query parameter fps``
        self.field = field_name
        #: the offending value, escaped (``ascii``) and cut to 40 characters
        self.value = shown
        self.accepted = accepted


@dataclass(frozen=True, slots=True)
class Network:
    """The network negotiation assumes: each figure measured (a hint) or assumed (ECT)."""

    rtt_ms: float
    downlink_mbps: float
    #: which hints gave the figures, e.g. ``("Downlink", "RTT")`` or ``("ECT",)``
    sources: tuple[str, ...]


@dataclass(frozen=True, slots=True)
class Context:
    """A normalized request context. Build it with :func:`parse_context`.

    Two contexts are equal when their buckets are; ``vary`` (where each value came from)
    does not take part. Constructing one directly is for tests and trusted callers: the
    fields are taken as they are.
    """

    #: lower-case device class id, or None when the request named none
    device_class: str | None = None
    #: quality tolerance below the baseline, dB (a :data:`TOLERANCE_BUCKETS_DB` value)
    tolerance_db: float = DEFAULT_TOLERANCE_DB
    #: frame-rate target (a :data:`FPS_BUCKETS` value)
    fps_target: int = DEFAULT_FPS
    #: ``Save-Data: on``
    save_data: bool = False
    #: Downlink hint, Mbit/s (a :data:`DOWNLINK_BUCKETS_MBPS` value), or None
    downlink_mbps: float | None = None
    #: RTT hint, ms (an :data:`RTT_BUCKETS_MS` value), or None
    rtt_ms: int | None = None
    #: ECT hint, or None
    ect: str | None = None
    #: Device-Memory hint, GiB (a :data:`DEVICE_MEMORY_BUCKETS_GIB` value), or None
    device_memory_gib: float | None = None
    #: the request headers negotiation consulted, for ``Vary`` (module docstring)
    vary: tuple[str, ...] = field(default=(), compare=False)
    #: the network the hints describe, or None when no hint was sent (derived)
    network: Network | None = field(init=False, compare=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "network", _network(self.downlink_mbps, self.rtt_ms, self.ect))

    def vary_headers(self) -> list[str]:
        """The header names for the response's ``Vary`` (module docstring)."""
        return list(self.vary)

    def uses_ect(self) -> bool:
        """Whether ECT takes part in the decision (it fills a missing Downlink or RTT)."""
        return self.ect is not None and (self.downlink_mbps is None or self.rtt_ms is None)

    def cache_key(self) -> str:
        """The normalized context as text, e.g. ``d=pixel-7;q=0.5;f=30;s=0;bw=5;rtt=100;ect=-``.

        Exactly the fields negotiation uses: Device-Memory is left out, ECT is ``-``
        unless it fills a missing Downlink or RTT.
        """
        return (
            f"d={self.device_class or '-'};q={self.tolerance_db:g};f={self.fps_target};"
            f"s={int(self.save_data)};bw={_opt(self.downlink_mbps)};rtt={_opt(self.rtt_ms)};"
            f"ect={self.ect if self.uses_ect() else '-'}"
        )

    def headers(self) -> dict[str, str]:
        """The normalized context as request headers (what an edge forwards to its origin).

        ``parse_context(ctx.headers(), {}) == ctx`` for every parsed ``ctx``.
        """
        out = {
            HEADER_TOLERANCE: f"{self.tolerance_db:g}",
            HEADER_FPS: str(self.fps_target),
        }
        if self.device_class is not None:
            out[HEADER_DEVICE] = self.device_class
        if self.save_data:
            out["Save-Data"] = "on"
        if self.downlink_mbps is not None:
            out["Downlink"] = f"{self.downlink_mbps:g}"
        if self.rtt_ms is not None:
            out["RTT"] = str(self.rtt_ms)
        if self.ect is not None:
            out["ECT"] = self.ect
        if self.device_memory_gib is not None:
            out["Device-Memory"] = f"{self.device_memory_gib:g}"
        return out


def parse_context(headers: Mapping[str, str], query: Mapping[str, str]) -> Context:
    """Validate and normalize a request's context (module docstring).

    ``headers``: the request headers; names match case-insensitively (RFC 9110 §5.1), the
    first of repeated fields counts, surrounding whitespace is dropped (§5.5).
    ``query``: the URL's query parameters (exact, lower-case names).
    Raises :class:`ContextError` (400) for the first malformed value.
    """
    lower: dict[str, str] = {}
    for name, value in headers.items():
        lower.setdefault(name.lower(), value)
    vary: list[str] = []

    def pick(param: str, header: str) -> tuple[str, str] | None:
        if param in query:
            return f"query parameter {param}", query[param]
        vary.append(header)
        value = lower.get(header.lower())
        return None if value is None else (f"header {header}", value.strip(" \t"))

    device = pick("device", HEADER_DEVICE)
    tolerance = pick("qtol", HEADER_TOLERANCE)
    fps = pick("fps", HEADER_FPS)

    def hint(name: str) -> tuple[str, str] | None:
        value = lower.get(name.lower())
        return None if value is None else (f"header {name}", value.strip(" \t"))

    save_data = hint("Save-Data")
    downlink = hint("Downlink")
    rtt = hint("RTT")
    ect = hint("ECT")
    memory = hint("Device-Memory")
    vary += ["Save-Data", "Downlink", "RTT"]
    if downlink is None or rtt is None:
        vary.append("ECT")  # consulted to fill the gap, so its absence counts too
    return Context(
        device_class=None if device is None else _device_class(*device),
        tolerance_db=DEFAULT_TOLERANCE_DB if tolerance is None else _tolerance(*tolerance),
        fps_target=DEFAULT_FPS if fps is None else _fps(*fps),
        save_data=False if save_data is None else _save_data(*save_data),
        downlink_mbps=None if downlink is None else _downlink(*downlink),
        rtt_ms=None if rtt is None else _rtt(*rtt),
        ect=None if ect is None else _ect(*ect),
        device_memory_gib=None if memory is None else _device_memory(*memory),
        vary=tuple(vary),
    )


# -- one parser per field ---------------------------------------------------------------------


def _device_class(where: str, value: str) -> str:
    # isascii first: str.lower() maps some non-ASCII letters (U+212A KELVIN SIGN) to ASCII.
    folded = value.lower() if value.isascii() else value
    if DEVICE_CLASS.fullmatch(folded) is None:
        raise ContextError(where, value, f"a device class id: {DEVICE_CLASS_RULE}")
    return folded


def _tolerance(where: str, value: str) -> float:
    accepted = f"a quality tolerance in dB from 0 to {PSNR_CEILING_DB:g}, {_DECIMAL_FORM}"
    db = _decimal(where, value, accepted)
    if db > PSNR_CEILING_DB:
        raise ContextError(where, value, accepted)
    return TOLERANCE_BUCKETS_DB[bisect_right(TOLERANCE_BUCKETS_DB, db) - 1]


def _fps(where: str, value: str) -> int:
    accepted = f"a frame rate above 0 and at most {MAX_FPS_TARGET:g}, {_DECIMAL_FORM}"
    fps = _decimal(where, value, accepted)
    if not 0.0 < fps <= MAX_FPS_TARGET:
        raise ContextError(where, value, accepted)
    return FPS_BUCKETS[min(bisect_left(FPS_BUCKETS, fps), len(FPS_BUCKETS) - 1)]


def _save_data(where: str, value: str) -> bool:
    token = value.lower() if value.isascii() else value
    if token not in ("on", "off"):
        raise ContextError(where, value, "on or off")
    return token == "on"


def _downlink(where: str, value: str) -> float:
    mbps = _decimal(where, value, f"a bandwidth in Mbit/s, {_DECIMAL_FORM}")
    return DOWNLINK_BUCKETS_MBPS[max(bisect_right(DOWNLINK_BUCKETS_MBPS, mbps) - 1, 0)]


def _rtt(where: str, value: str) -> int:
    if _INTEGER.fullmatch(value) is None:
        raise ContextError(where, value, "a round-trip time in whole milliseconds, like 100")
    ms = int(value)
    return RTT_BUCKETS_MS[min(bisect_left(RTT_BUCKETS_MS, ms), len(RTT_BUCKETS_MS) - 1)]


def _ect(where: str, value: str) -> str:
    token = value.lower() if value.isascii() else value
    if token not in ECT_VALUES:
        raise ContextError(where, value, f"one of {', '.join(ECT_VALUES)}")
    return token


def _device_memory(where: str, value: str) -> float:
    gib = _decimal(where, value, f"a memory size in GiB, {_DECIMAL_FORM}")
    buckets = DEVICE_MEMORY_BUCKETS_GIB
    return buckets[max(bisect_right(buckets, gib) - 1, 0)]


def _decimal(where: str, value: str, accepted: str) -> float:
    if _DECIMAL.fullmatch(value) is None:
        raise ContextError(where, value, accepted)
    return float(value)


def _network(downlink: float | None, rtt: int | None, ect: str | None) -> Network | None:
    if downlink is None and rtt is None and ect is None:
        return None
    assumed_rtt, assumed_downlink = ECT_NETWORK[ect or "4g"]
    sources = tuple(
        name for name, known in (("Downlink", downlink), ("RTT", rtt)) if known is not None
    )
    if ect is not None and (downlink is None or rtt is None):
        sources += ("ECT",)
    return Network(
        rtt_ms=assumed_rtt if rtt is None else float(rtt),
        downlink_mbps=assumed_downlink if downlink is None else downlink,
        sources=sources,
    )


def _opt(value: float | None) -> str:
    return "-" if value is None else f"{value:g}"


def _show(value: str) -> str:
    # ascii() escapes control and non-ASCII characters, so the text is safe in any body.
    text = ascii(value[: _SHOW_AT_MOST * 2])
    return text if len(text) <= _SHOW_AT_MOST else text[: _SHOW_AT_MOST - 3] + "..."
