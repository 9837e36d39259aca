"""Byte ranges for immutable blobs (RFC 9110 §14): parse ``Range``, frame 206 bodies.

Pure functions, standard library only: the asset handler asks :func:`parse_range` what a
``Range`` header means for a blob of ``size`` bytes, then streams either one slice (with
:func:`content_range`) or a ``multipart/byteranges`` body whose part headers come from
:func:`multipart_parts`, so that every slice itself can go out with ``sendfile``.

Choices where RFC 9110 leaves room (each one is a row of the tests' table):

- An invalid ``Range`` is ignored (200 with the whole blob), never answered with 416 or
  400: §14.2 lets a server ignore it, and a client that sent garbage still gets the bytes.
  "Invalid" means anything outside the ABNF of §14.1.2: another unit, an empty range set,
  ``other-range`` text, ``last-pos < first-pos``, signs, non-ASCII digits, whitespace
  other than OWS around the commas, or a number of more than 19 digits.
- A field longer than 1024 characters, or one whose ranges still number more than 32
  after overlapping and adjacent ones are coalesced, is ignored too (§14.2: a server MAY
  ignore a Range with many small or overlapping ranges; this bounds the parts we frame).
- Several ranges are coalesced when they overlap or touch, and the parts are sent in
  ascending order. §15.3.7.2 asks (SHOULD) for the client's order; we trade that for a
  canonical, bounded part list. Every part still names its bytes in ``Content-Range``.
- A zero-length blob has no byte to send in a 206 (``Content-Range`` cannot name an
  empty range), so a suffix range with a non-zero length, the one form §14.1.2 calls
  satisfiable for it, is ignored (200, empty body); every other range is unsatisfiable.
"""

from __future__ import annotations

import secrets
import string
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import Final

#: Longest ``Range`` field value we parse; longer ones are ignored (§14.2).
MAX_HEADER_LENGTH: Final = 1024
#: Most ranges (after coalescing) we answer with a multipart body; more are ignored (§14.2).
MAX_RANGES: Final = 32
#: Longest decimal number we accept: bounded work; 10**19 bytes is past any blob.
MAX_DIGITS: Final = 19

_DIGITS: Final = frozenset("0123456789")
_OWS: Final = " \t"
_ALNUM: Final = string.ascii_letters + string.digits
#: RFC 9110 §5.6.2 tchar, the characters of a token such as a range unit.
_TCHAR: Final = frozenset(_ALNUM + "!#$%&'*+-.^_`|~")
#: RFC 2046 §5.1.1 bchars that are also tchars, so that the boundary parameter of
#: ``Content-Type`` needs no quoting.
_BOUNDARY_CHARS: Final = frozenset(_ALNUM + "'+-._")

ByteRange = tuple[int, int]
"""A byte range ``(first, last)``, both offsets inclusive, as in ``Content-Range``."""

# A parsed range-spec: ``(first, last or None)`` for an int-range, ``n`` for the suffix ``-n``.
_Spec = tuple[int, int | None] | int


class RangeKind(StrEnum):
    """What a ``Range`` header asks of a blob."""

    #: Serve the whole blob with 200: no header, another unit, invalid, or too many ranges.
    IGNORE = "ignore"
    #: Serve 206 with :attr:`RangeSpec.ranges`.
    SATISFIABLE = "satisfiable"
    #: Serve 416 with ``Content-Range: bytes */size`` (§15.5.17).
    UNSATISFIABLE = "unsatisfiable"


@dataclass(frozen=True, slots=True)
class RangeSpec:
    """The meaning of one ``Range`` field for a blob of a known size."""

    kind: RangeKind
    #: For SATISFIABLE: sorted, disjoint, non-adjacent ranges inside ``[0, size)``.
    ranges: tuple[ByteRange, ...] = ()
    #: Why the header was ignored or unsatisfiable, in words for logs and error bodies.
    reason: str = ""


def parse_range(header: str | None, size: int) -> RangeSpec:
    """Interpret a ``Range`` field value (``None`` when absent) for ``size`` bytes.

    Never raises on any header text; raises ``ValueError`` only for a negative ``size``.
    """
    if size < 0:
        raise ValueError(f"size must be >= 0, got {size}")
    if header is None:
        return RangeSpec(RangeKind.IGNORE, reason="no Range header")
    if len(header) > MAX_HEADER_LENGTH:
        return RangeSpec(RangeKind.IGNORE, reason=f"Range longer than {MAX_HEADER_LENGTH}")
    # RFC 9110 §5.5: OWS around a field value is not part of it.
    unit, eq, range_set = header.strip(_OWS).partition("=")
    # RFC 9110 §14.1: range-unit = token, compared case-insensitively; no OWS around "=".
    if not eq or not unit or not set(unit) <= _TCHAR:
        return RangeSpec(RangeKind.IGNORE, reason="Range is not unit=range-set")
    if unit.lower() != "bytes":
        # RFC 9110 §14.2: a server MUST ignore a range unit it does not understand.
        return RangeSpec(RangeKind.IGNORE, reason=f"range unit {unit!r} is not bytes")
    specs = _parse_range_set(range_set)
    if specs is None:
        return RangeSpec(RangeKind.IGNORE, reason="Range is not a valid bytes range-set")
    return _resolve(specs, size)


def _parse_range_set(text: str) -> list[_Spec] | None:
    """The range-specs of a bytes range-set, in order, or None if the set is invalid."""
    specs: list[_Spec] = []
    # RFC 9110 §5.6.1.2: a recipient accepts `[ element ] *( OWS "," OWS [ element ] )`:
    # OWS around the commas and empty elements, but no OWS between "=" and the first one.
    for i, raw in enumerate(text.split(",")):
        element = raw.strip(_OWS)
        if not element:
            continue
        if i == 0 and raw[0] in _OWS:
            return None
        spec = _parse_spec(element)
        if spec is None:
            return None
        specs.append(spec)
    # RFC 9110 §14.1.2: range-set = 1#range-spec; empty elements do not count (§5.6.1).
    return specs or None


def _parse_spec(element: str) -> _Spec | None:
    """One bytes range-spec (RFC 9110 §14.1.2), or None if it is not one."""
    first, dash, last = element.partition("-")
    if not dash:
        return None  # other-range: not a bytes range-spec
    if not first:
        return _parse_int(last)  # suffix-range = "-" suffix-length
    start = _parse_int(first)
    if start is None:
        return None
    if not last:
        return (start, None)  # int-range = first-pos "-" [ last-pos ]
    end = _parse_int(last)
    if end is None or end < start:
        return None  # an int-range with last-pos < first-pos is invalid
    return (start, end)


def _parse_int(text: str) -> int | None:
    """1*DIGIT, ASCII only, at most MAX_DIGITS (``int()`` would accept ``+1``, ``1_0``, ``٣``)."""
    if not text or len(text) > MAX_DIGITS or not set(text) <= _DIGITS:
        return None
    return int(text)


def _resolve(specs: list[_Spec], size: int) -> RangeSpec:
    """Clip the syntactically valid specs to ``size`` and coalesce them (RFC 9110 §14.1.2)."""
    ranges: list[ByteRange] = []
    empty_suffix = False
    for spec in specs:
        if isinstance(spec, int):
            if spec == 0:
                continue  # RFC 9110 §14.1.2: a suffix-range needs a non-zero suffix-length
            if size == 0:
                empty_suffix = True  # satisfiable per §14.1.2, but there is no byte to frame
                continue
            # RFC 9110 §14.1.2: a suffix longer than the representation selects all of it.
            ranges.append((max(size - spec, 0), size - 1))
            continue
        first, last = spec
        if first < size:
            # RFC 9110 §14.1.2: an int-range is satisfiable if first-pos < length; a last-pos
            # at or past the end (or none) means the last byte.
            ranges.append((first, size - 1 if last is None else min(last, size - 1)))
    if not ranges:
        if empty_suffix:
            return RangeSpec(RangeKind.IGNORE, reason="suffix range of an empty blob")
        return RangeSpec(RangeKind.UNSATISFIABLE, reason=f"no range starts inside {size} bytes")
    merged = coalesce(ranges)
    if len(merged) > MAX_RANGES:
        return RangeSpec(RangeKind.IGNORE, reason=f"more than {MAX_RANGES} distinct ranges")
    return RangeSpec(RangeKind.SATISFIABLE, tuple(merged))


def coalesce(ranges: Sequence[ByteRange]) -> list[ByteRange]:
    """Sort and merge overlapping or adjacent inclusive ranges (RFC 9110 §14.2 MAY)."""
    merged: list[ByteRange] = []
    for start, end in sorted(ranges):
        if merged and start <= merged[-1][1] + 1:
            merged[-1] = (merged[-1][0], max(merged[-1][1], end))
        else:
            merged.append((start, end))
    return merged


def content_range(start: int, end: int, size: int) -> str:
    """``Content-Range`` of a 206 part: ``bytes start-end/size`` (RFC 9110 §14.4)."""
    if not 0 <= start <= end < size:
        raise ValueError(f"range {start}-{end} does not lie inside {size} bytes")
    return f"bytes {start}-{end}/{size}"


def unsatisfied_range(size: int) -> str:
    """``Content-Range`` of a 416: ``bytes */size`` (RFC 9110 §14.4, §15.5.17)."""
    if size < 0:
        raise ValueError(f"size must be >= 0, got {size}")
    return f"bytes */{size}"


# --- multipart/byteranges (RFC 9110 §14.6) -------------------------------------------


def make_boundary() -> str:
    """A fresh random boundary: 32 hex digits, 128 bits, so no blob can contain it by plan."""
    return secrets.token_hex(16)


def multipart_content_type(boundary: str) -> str:
    """The response's ``Content-Type`` for a multipart 206 (RFC 9110 §14.6)."""
    _check_boundary(boundary)
    return f"multipart/byteranges; boundary={boundary}"


def multipart_parts(
    ranges: Sequence[ByteRange], size: int, content_type: str, boundary: str
) -> list[tuple[bytes, ByteRange]]:
    """Each part's header bytes with the range whose slice follows it, in order.

    The body is ``head_1, slice_1, head_2, slice_2, ..., multipart_trailer(boundary)``.
    Heads after the first start with the CRLF that ends the previous slice, which RFC 2046
    §5.1.1 makes part of the delimiter; the preamble is empty.
    """
    _check_boundary(boundary)
    if any(not (" " <= c <= "~" or c == "\t") for c in content_type):
        raise ValueError(f"content type {content_type!r} is not a header-safe value")
    parts: list[tuple[bytes, ByteRange]] = []
    for i, (start, end) in enumerate(ranges):
        head = (
            ("\r\n" if i else "") + f"--{boundary}\r\n"
            f"Content-Type: {content_type}\r\n"
            f"Content-Range: {content_range(start, end, size)}\r\n\r\n"
        )
        parts.append((head.encode("ascii"), (start, end)))
    return parts


def multipart_trailer(boundary: str) -> bytes:
    """The close delimiter that ends the body (RFC 2046 §5.1.1), with a final CRLF."""
    _check_boundary(boundary)
    return f"\r\n--{boundary}--\r\n".encode("ascii")


def multipart_length(
    ranges: Sequence[ByteRange], size: int, content_type: str, boundary: str
) -> int:
    """The exact ``Content-Length`` of the whole multipart body."""
    parts = multipart_parts(ranges, size, content_type, boundary)
    body = sum(len(head) + end - start + 1 for head, (start, end) in parts)
    return body + len(multipart_trailer(boundary))


def _check_boundary(boundary: str) -> None:
    # RFC 2046 §5.1.1: 1 to 70 bchars (ours are also tchars, RFC 9110 §5.6.2).
    if not 1 <= len(boundary) <= 70 or not set(boundary) <= _BOUNDARY_CHARS:
        raise ValueError(f"boundary {boundary!r} is not 1-70 token characters")
