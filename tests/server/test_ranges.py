"""Range parsing and multipart/byteranges framing (RFC 9110 §14), without a server."""

from __future__ import annotations

import email.parser
import email.policy
import re

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nerfhub.server.ranges import (
    MAX_HEADER_LENGTH,
    MAX_RANGES,
    ByteRange,
    RangeKind,
    RangeSpec,
    coalesce,
    content_range,
    make_boundary,
    multipart_content_type,
    multipart_length,
    multipart_parts,
    multipart_trailer,
    parse_range,
    unsatisfied_range,
)

IGNORE, SAT, UNSAT = RangeKind.IGNORE, RangeKind.SATISFIABLE, RangeKind.UNSATISFIABLE

#: (id, Range field value or None, blob size, expected kind, expected ranges).
#: The evaluate() table in test_conditional.py repeats the ones a server sees on the wire;
#: this one adds what cannot travel as ASCII and the parser's edges.
PARSE_CASES: list[tuple[str, str | None, int, RangeKind, tuple[ByteRange, ...]]] = [
    ("absent", None, 1000, IGNORE, ()),
    ("first-100", "bytes=0-99", 1000, SAT, ((0, 99),)),
    ("open-ended", "bytes=100-", 1000, SAT, ((100, 999),)),
    ("suffix", "bytes=-500", 1000, SAT, ((500, 999),)),
    ("suffix-longer-than-blob", "bytes=-5000", 1000, SAT, ((0, 999),)),
    ("suffix-zero", "bytes=-0", 1000, UNSAT, ()),
    ("last-past-end-clamped", "bytes=900-5000", 1000, SAT, ((900, 999),)),
    ("first-at-end", "bytes=1000-", 1000, UNSAT, ()),
    ("first-past-end", "bytes=2000-3000", 1000, UNSAT, ()),
    ("last-byte", "bytes=999-999", 1000, SAT, ((999, 999),)),
    ("leading-zeros", "bytes=000-0099", 1000, SAT, ((0, 99),)),
    ("unit-case", "ByTeS=0-9", 1000, SAT, ((0, 9),)),
    ("field-ows", " \tbytes=0-9\t ", 1000, SAT, ((0, 9),)),
    ("two", "bytes=0-9,20-29", 1000, SAT, ((0, 9), (20, 29))),
    ("ows-around-commas", "bytes=0-9 ,\t20-29 , 40-49", 1000, SAT, ((0, 9), (20, 29), (40, 49))),
    ("empty-elements", "bytes=,0-9,, ,20-29,", 1000, SAT, ((0, 9), (20, 29))),
    ("one-of-two-unsatisfiable", "bytes=0-9,2000-", 1000, SAT, ((0, 9),)),
    ("all-unsatisfiable", "bytes=1000-1001,-0", 1000, UNSAT, ()),
    ("overlap-coalesced", "bytes=0-49,25-99", 1000, SAT, ((0, 99),)),
    ("adjacent-coalesced", "bytes=0-9,10-19", 1000, SAT, ((0, 19),)),
    ("contained-coalesced", "bytes=0-99,10-19,50-60", 1000, SAT, ((0, 99),)),
    ("gap-of-one-kept", "bytes=0-9,11-19", 1000, SAT, ((0, 9), (11, 19))),
    ("unordered-sorted", "bytes=50-59,0-9", 1000, SAT, ((0, 9), (50, 59))),
    ("19-digit-first", "bytes=9999999999999999999-", 1000, UNSAT, ()),
    ("19-digit-last", "bytes=0-9999999999999999999", 1000, SAT, ((0, 999),)),
    ("20-digit-first", "bytes=10000000000000000000-", 1000, IGNORE, ()),
    ("20-digit-suffix", "bytes=-10000000000000000000", 1000, IGNORE, ()),
    ("other-unit", "items=0-9", 1000, IGNORE, ()),
    ("no-unit", "=0-9", 1000, IGNORE, ()),
    ("no-equals", "bytes 0-9", 1000, IGNORE, ()),
    ("ows-before-equals", "bytes =0-9", 1000, IGNORE, ()),
    ("ows-after-equals", "bytes= 0-9", 1000, IGNORE, ()),
    ("ows-inside-spec", "bytes=0 - 9", 1000, IGNORE, ()),
    ("empty-set", "bytes=", 1000, IGNORE, ()),
    ("only-commas", "bytes=, ,", 1000, IGNORE, ()),
    ("other-range", "bytes=abc", 1000, IGNORE, ()),
    ("no-dash", "bytes=5", 1000, IGNORE, ()),
    ("double-dash", "bytes=--5", 1000, IGNORE, ()),
    ("three-numbers", "bytes=0-5-9", 1000, IGNORE, ()),
    ("reversed", "bytes=9-0", 1000, IGNORE, ()),
    ("reversed-spoils-the-set", "bytes=0-9,9-0", 1000, IGNORE, ()),
    ("plus-sign", "bytes=+0-9", 1000, IGNORE, ()),
    ("underscore", "bytes=1_0-20", 1000, IGNORE, ()),
    ("arabic-digits", "bytes=\u0660-\u0669", 1000, IGNORE, ()),
    ("superscript-digit", "bytes=0-\u00b9", 1000, IGNORE, ()),
    ("nbsp-not-ows", "bytes=0-9,\u00a020-29", 1000, IGNORE, ()),
    ("semicolon-list", "bytes=0-9;20-29", 1000, IGNORE, ()),
    ("two-units", "bytes=0-9, bytes=20-29", 1000, IGNORE, ()),
    ("empty-blob-int-range", "bytes=0-", 0, UNSAT, ()),
    ("empty-blob-suffix", "bytes=-5", 0, IGNORE, ()),
    ("empty-blob-suffix-zero", "bytes=-0", 0, UNSAT, ()),
    ("empty-blob-mixed", "bytes=0-0,-1", 0, IGNORE, ()),
    ("one-byte-suffix", "bytes=-1", 1, SAT, ((0, 0),)),
]


@pytest.mark.parametrize(
    ("header", "size", "kind", "ranges"),
    [case[1:] for case in PARSE_CASES],
    ids=[case[0] for case in PARSE_CASES],
)
def test_parse_range(
    header: str | None, size: int, kind: RangeKind, ranges: tuple[ByteRange, ...]
) -> None:
    spec = parse_range(header, size)
    assert (spec.kind, spec.ranges) == (kind, ranges)


def test_ignored_and_unsatisfiable_say_why() -> None:
    assert parse_range("items=0-1", 10).reason
    assert parse_range("bytes=10-", 10).reason


def distinct(n: int) -> str:
    """``bytes=0-0,2-2,...``: n single bytes no two of which touch."""
    return "bytes=" + ",".join(f"{2 * i}-{2 * i}" for i in range(n))


def test_max_ranges_after_coalescing_is_served() -> None:
    spec = parse_range(distinct(MAX_RANGES), 1000)
    assert spec.kind is SAT
    assert len(spec.ranges) == MAX_RANGES


def test_more_ranges_than_allowed_are_ignored() -> None:
    # RFC 9110 §14.2: many small ranges are a denial-of-service pattern; serve 200.
    assert parse_range(distinct(MAX_RANGES + 1), 1000).kind is IGNORE


def test_many_overlapping_ranges_coalesce_to_one() -> None:
    spec = parse_range("bytes=" + ",".join(["0-9"] * 100), 1000)
    assert spec == RangeSpec(SAT, ((0, 9),))


def test_overlong_field_is_ignored() -> None:
    header = "bytes=0-0," + " " * (MAX_HEADER_LENGTH - 10)
    assert len(header) == MAX_HEADER_LENGTH
    assert parse_range(header, 10).kind is SAT
    assert parse_range(header + " ", 10).kind is IGNORE


def test_negative_size_is_a_programming_error() -> None:
    with pytest.raises(ValueError, match="size"):
        parse_range("bytes=0-1", -1)


def test_content_range() -> None:
    assert content_range(0, 99, 1000) == "bytes 0-99/1000"
    assert unsatisfied_range(1000) == "bytes */1000"
    assert unsatisfied_range(0) == "bytes */0"


@pytest.mark.parametrize(("start", "end", "size"), [(5, 4, 10), (0, 10, 10), (-1, 2, 10)])
def test_content_range_rejects_ranges_outside_the_blob(start: int, end: int, size: int) -> None:
    with pytest.raises(ValueError, match="inside"):
        content_range(start, end, size)


def test_coalesce() -> None:
    assert coalesce([(5, 9), (0, 4), (20, 30), (25, 26)]) == [(0, 9), (20, 30)]
    assert coalesce([]) == []


# --- Properties of parse_range ----------------------------------------------------------


@settings(deadline=None)
@given(header=st.text(), size=st.integers(0, 2**64))
def test_parse_range_never_raises_on_any_text(header: str, size: int) -> None:
    spec = parse_range(header, size)
    assert isinstance(spec, RangeSpec)


# A range-spec as the model sees it: (first, last or None) or (None, n) for the suffix -n.
Spec = tuple[int | None, int | None]
specs: st.SearchStrategy[Spec] = st.one_of(
    st.builds(
        lambda first, extra: (first, None if extra is None else first + extra),
        st.integers(0, 300),
        st.none() | st.integers(0, 300),
    ),
    st.builds(lambda n: (None, n), st.integers(0, 300)),
)


def render(spec: Spec) -> str:
    first, last = spec
    return f"{'' if first is None else first}-{'' if last is None else last}"


def model(spec: Spec, size: int) -> set[int]:
    """The offsets one spec selects (RFC 9110 §14.1.2), computed the slow, obvious way."""
    first, last = spec
    if first is None:
        n = last or 0
        return set(range(max(size - n, 0), size)) if n else set()
    return set(range(first, size if last is None else min(last + 1, size)))


@settings(deadline=None)
@given(
    chosen=st.lists(specs, min_size=1, max_size=40),
    size=st.integers(1, 400),
    unit=st.sampled_from(["bytes", "BYTES", "Bytes"]),
    sep=st.sampled_from([",", ", ", " ,", "\t,\t", ",,", ", ,"]),
)
def test_satisfiable_ranges_cover_exactly_the_requested_bytes(
    chosen: list[Spec], size: int, unit: str, sep: str
) -> None:
    spec = parse_range(f"{unit}={sep.join(render(s) for s in chosen)}", size)
    wanted = set().union(*(model(s, size) for s in chosen))
    if not wanted:
        assert spec.kind is UNSAT
        return
    if spec.kind is IGNORE:  # only for too many distinct ranges
        assert len(coalesce([(i, i) for i in wanted])) > MAX_RANGES
        return
    assert spec.kind is SAT
    for start, end in spec.ranges:
        assert 0 <= start <= end < size
    for (_, end), (start, _) in zip(spec.ranges, spec.ranges[1:], strict=False):
        assert end + 1 < start  # sorted, disjoint and not even adjacent
    served = set().union(*(range(a, b + 1) for a, b in spec.ranges))
    assert served == wanted


@settings(deadline=None)
@given(
    first=st.integers(0, 10**25),
    last=st.integers(0, 10**25),
    size=st.integers(0, 10**20),
)
def test_huge_numbers_are_bounded(first: int, last: int, size: int) -> None:
    spec = parse_range(f"bytes={first}-{last},-{last}", size)
    if len(str(first)) > 19 or len(str(last)) > 19 or last < first:
        assert spec.kind is IGNORE
    for start, end in spec.ranges:
        assert 0 <= start <= end < size


# --- multipart/byteranges ---------------------------------------------------------------


def test_boundary_is_a_fresh_token() -> None:
    boundaries = {make_boundary() for _ in range(100)}
    assert len(boundaries) == 100
    for boundary in boundaries:
        assert re.fullmatch(r"[0-9A-Za-z'+\-._]{1,70}", boundary)
    assert multipart_content_type("abc") == "multipart/byteranges; boundary=abc"


@pytest.mark.parametrize("boundary", ["", "x" * 71, "has space", 'q"uote', "semi;colon", "a\r\n"])
def test_bad_boundaries_are_refused(boundary: str) -> None:
    with pytest.raises(ValueError, match="boundary"):
        multipart_trailer(boundary)


def test_header_injection_in_content_type_is_refused() -> None:
    with pytest.raises(ValueError, match="content type"):
        multipart_parts([(0, 1)], 10, "image/png\r\nSet-Cookie: x=1", "b")


def test_body_layout_matches_rfc_9110_example() -> None:
    # RFC 9110 §14.6: each part is delimiter, Content-Type, Content-Range, blank line, data;
    # the CRLF after the data belongs to the next delimiter (RFC 2046 §5.1.1).
    parts = multipart_parts([(0, 1), (5, 5)], 8, "application/pdf", "SEP")
    assert parts == [
        (b"--SEP\r\nContent-Type: application/pdf\r\nContent-Range: bytes 0-1/8\r\n\r\n", (0, 1)),
        (
            b"\r\n--SEP\r\nContent-Type: application/pdf\r\nContent-Range: bytes 5-5/8\r\n\r\n",
            (5, 5),
        ),
    ]
    assert multipart_trailer("SEP") == b"\r\n--SEP--\r\n"


def assemble(blob: bytes, ranges: tuple[ByteRange, ...], content_type: str, boundary: str) -> bytes:
    """What the handler streams: each head, then its slice, then the trailer."""
    chunks = []
    for head, (start, end) in multipart_parts(ranges, len(blob), content_type, boundary):
        chunks += [head, blob[start : end + 1]]
    return b"".join([*chunks, multipart_trailer(boundary)])


def split_parts(body: bytes, boundary: str) -> list[tuple[dict[str, str], bytes]]:
    """A strict little multipart/byteranges reader: (headers, data) per part."""
    first, delimiter = f"--{boundary}\r\n".encode(), f"\r\n--{boundary}\r\n".encode()
    trailer = multipart_trailer(boundary)
    assert body.startswith(first)
    assert body.endswith(trailer)
    parts = []
    for raw in body[len(first) : -len(trailer)].split(delimiter):
        head, blank, data = raw.partition(b"\r\n\r\n")
        assert blank
        fields = dict(line.split(": ", 1) for line in head.decode("ascii").split("\r\n"))
        parts.append((fields, data))
    return parts


multi_requests = st.lists(
    st.tuples(st.integers(0, 200), st.integers(0, 200)), min_size=1, max_size=12
).map(lambda pairs: "bytes=" + ",".join(f"{min(p)}-{max(p)}" for p in pairs))


@settings(deadline=None)
@given(blob=st.binary(min_size=1, max_size=300), header=multi_requests)
def test_multipart_body_holds_exactly_the_requested_slices(blob: bytes, header: str) -> None:
    spec = parse_range(header, len(blob))
    if spec.kind is not SAT:
        return
    boundary = make_boundary()
    body = assemble(blob, spec.ranges, "model/gltf-binary", boundary)
    assert multipart_length(spec.ranges, len(blob), "model/gltf-binary", boundary) == len(body)
    parts = split_parts(body, boundary)
    assert len(parts) == len(spec.ranges)
    for (fields, data), (start, end) in zip(parts, spec.ranges, strict=True):
        assert fields == {
            "Content-Type": "model/gltf-binary",
            "Content-Range": f"bytes {start}-{end}/{len(blob)}",
        }
        assert data == blob[start : end + 1]


@settings(deadline=None)
@given(blob=st.binary(min_size=1, max_size=300), header=multi_requests)
def test_stdlib_email_parser_reads_the_body_back(blob: bytes, header: str) -> None:
    spec = parse_range(header, len(blob))
    if spec.kind is not SAT:
        return
    boundary = make_boundary()
    body = assemble(blob, spec.ranges, "application/octet-stream", boundary)
    message = email.parser.BytesParser(policy=email.policy.HTTP).parsebytes(
        f"Content-Type: {multipart_content_type(boundary)}\r\n\r\n".encode() + body
    )
    assert message.is_multipart()
    parts = list(message.iter_parts())
    assert len(parts) == len(spec.ranges)
    for part, (start, end) in zip(parts, spec.ranges, strict=True):
        assert part["Content-Range"] == f"bytes {start}-{end}/{len(blob)}"
        assert part.get_payload(decode=True) == blob[start : end + 1]
