"""Conditional and range requests on a blob (RFC 9110 §13-14), decided without a server.

``CASES`` is the spec of ``GET|HEAD /assets/{sha256}``: the server's integration tests
store ``case.blob``, send ``case.method`` with ``case.headers`` and expect ``case.status``,
the ``case.response_headers`` among the response's, and the body named by ``case.ranges``
(a multipart/byteranges body when ``case.multipart``; none for HEAD and 304).
"""

from __future__ import annotations

import base64
import hashlib
from collections.abc import Mapping
from dataclasses import dataclass, field

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from multidict import CIMultiDict

from nerfhub.server.conditional import (
    IMMUTABLE_CACHE_CONTROL,
    Answer,
    EntityTag,
    etag_for,
    evaluate,
    parse_entity_tag,
    parse_entity_tags,
    parse_repr_digest_value,
    strong_match,
    weak_match,
)
from nerfhub.server.ranges import MAX_RANGES, ByteRange

#: The blob most cases serve: 1000 bytes, every value distinct from its neighbours.
BLOB = bytes(i % 251 for i in range(1000))
SHA = hashlib.sha256(BLOB).hexdigest()
ETAG = f'"{SHA}"'
EMPTY_SHA = hashlib.sha256(b"").hexdigest()
EMPTY_ETAG = f'"{EMPTY_SHA}"'
OTHER_ETAG = '"' + "0" * 64 + '"'


def full(etag: str = ETAG) -> dict[str, str]:
    """What a 200 (or a multipart 206) sets."""
    return {"ETag": etag, "Cache-Control": IMMUTABLE_CACHE_CONTROL, "Accept-Ranges": "bytes"}


def single(start: int, end: int, size: int = 1000) -> dict[str, str]:
    """What a single-part 206 sets."""
    return {**full(), "Content-Range": f"bytes {start}-{end}/{size}"}


def not_modified(etag: str = ETAG) -> dict[str, str]:
    """What a 304 sets (RFC 9110 §15.4.5)."""
    return {"ETag": etag, "Cache-Control": IMMUTABLE_CACHE_CONTROL}


def unsatisfiable(size: int = 1000) -> dict[str, str]:
    """What a 416 sets (RFC 9110 §15.5.17)."""
    return {"Content-Range": f"bytes */{size}"}


@dataclass(frozen=True)
class Case:
    """One request on a blob and what must come back."""

    name: str
    method: str
    headers: dict[str, str]
    status: int
    response_headers: dict[str, str] = field(default_factory=dict)
    ranges: tuple[ByteRange, ...] = ()
    multipart: bool = False
    blob: bytes = BLOB

    @property
    def etag(self) -> str:
        return f'"{hashlib.sha256(self.blob).hexdigest()}"'


def spread(n: int) -> str:
    """``bytes=0-0,2-2,...``: n one-byte ranges, none touching."""
    return "bytes=" + ",".join(f"{2 * i}-{2 * i}" for i in range(n))


# fmt: off
CASES: list[Case] = [
    # --- No conditions, no Range.
    Case("get-plain", "GET", {}, 200, full()),
    Case("head-plain", "HEAD", {}, 200, full()),
    Case("get-empty-blob", "GET", {}, 200, full(EMPTY_ETAG), blob=b""),
    # --- Single ranges (RFC 9110 §14.1.2).
    Case("range-first-100", "GET", {"Range": "bytes=0-99"}, 206, single(0, 99), ((0, 99),)),
    Case("range-open-ended", "GET", {"Range": "bytes=100-"}, 206, single(100, 999), ((100, 999),)),
    Case("range-whole-as-206", "GET", {"Range": "bytes=0-"}, 206, single(0, 999), ((0, 999),)),
    Case("range-last-byte", "GET", {"Range": "bytes=999-999"}, 206, single(999, 999),
         ((999, 999),)),
    Case("range-suffix", "GET", {"Range": "bytes=-500"}, 206, single(500, 999), ((500, 999),)),
    Case("range-suffix-longer-than-blob", "GET", {"Range": "bytes=-5000"}, 206, single(0, 999),
         ((0, 999),)),
    Case("range-last-past-end-clamped", "GET", {"Range": "bytes=900-5000"}, 206, single(900, 999),
         ((900, 999),)),
    Case("range-leading-zeros", "GET", {"Range": "bytes=000-009"}, 206, single(0, 9), ((0, 9),)),
    Case("range-unit-case-insensitive", "GET", {"Range": "BYTES=0-9"}, 206, single(0, 9),
         ((0, 9),)),
    # --- Unsatisfiable: 416 with Content-Range: bytes */size (§15.5.17).
    Case("range-suffix-zero", "GET", {"Range": "bytes=-0"}, 416, unsatisfiable()),
    Case("range-first-at-end", "GET", {"Range": "bytes=1000-"}, 416, unsatisfiable()),
    Case("range-first-past-end", "GET", {"Range": "bytes=2000-3000"}, 416, unsatisfiable()),
    Case("range-all-unsatisfiable", "GET", {"Range": "bytes=1000-1001,-0"}, 416, unsatisfiable()),
    Case("range-19-digit-first", "GET", {"Range": "bytes=9999999999999999999-"}, 416,
         unsatisfiable()),
    # --- Several ranges: coalesced, sorted; multipart only if more than one is left (§14.6).
    Case("ranges-two", "GET", {"Range": "bytes=0-9,20-29"}, 206, full(), ((0, 9), (20, 29)),
         multipart=True),
    Case("ranges-ows-around-commas", "GET", {"Range": "bytes=0-9 ,\t20-29"}, 206, full(),
         ((0, 9), (20, 29)), multipart=True),
    Case("ranges-empty-elements", "GET", {"Range": "bytes=,0-9,,20-29,"}, 206, full(),
         ((0, 9), (20, 29)), multipart=True),
    Case("ranges-unordered-are-sorted", "GET", {"Range": "bytes=50-59,0-9"}, 206, full(),
         ((0, 9), (50, 59)), multipart=True),
    Case("ranges-one-unsatisfiable-dropped", "GET", {"Range": "bytes=0-9,2000-"}, 206,
         single(0, 9), ((0, 9),)),
    Case("ranges-overlapping-coalesced", "GET", {"Range": "bytes=0-49,25-99"}, 206,
         single(0, 99), ((0, 99),)),
    Case("ranges-adjacent-coalesced", "GET", {"Range": "bytes=0-9,10-19"}, 206, single(0, 19),
         ((0, 19),)),
    Case("ranges-repeated-coalesced", "GET", {"Range": "bytes=" + ",".join(["0-9"] * 50)}, 206,
         single(0, 9), ((0, 9),)),
    Case("ranges-at-limit", "GET", {"Range": spread(MAX_RANGES)}, 206, full(),
         tuple((2 * i, 2 * i) for i in range(MAX_RANGES)), multipart=True),
    Case("ranges-over-limit-ignored", "GET", {"Range": spread(MAX_RANGES + 1)}, 200, full()),
    # --- Invalid Range: ignored, whole blob (§14.2 MAY ignore).
    Case("range-other-unit-ignored", "GET", {"Range": "items=0-9"}, 200, full()),
    Case("range-no-equals-ignored", "GET", {"Range": "bytes 0-9"}, 200, full()),
    Case("range-ows-around-equals-ignored", "GET", {"Range": "bytes = 0-9"}, 200, full()),
    Case("range-empty-set-ignored", "GET", {"Range": "bytes="}, 200, full()),
    Case("range-other-range-ignored", "GET", {"Range": "bytes=abc"}, 200, full()),
    Case("range-reversed-ignored", "GET", {"Range": "bytes=9-0"}, 200, full()),
    Case("range-one-invalid-spoils-all", "GET", {"Range": "bytes=0-9,9-0"}, 200, full()),
    Case("range-plus-sign-ignored", "GET", {"Range": "bytes=+0-9"}, 200, full()),
    Case("range-negative-ignored", "GET", {"Range": "bytes=--5"}, 200, full()),
    Case("range-20-digits-ignored", "GET", {"Range": "bytes=0-10000000000000000000"}, 200, full()),
    Case("range-overlong-ignored", "GET", {"Range": "bytes=" + ",".join(["0-0"] * 300)}, 200,
         full()),
    # --- Empty blob: nothing to frame in a 206 (see nerfhub.server.ranges).
    Case("empty-blob-int-range", "GET", {"Range": "bytes=0-"}, 416, unsatisfiable(0), blob=b""),
    Case("empty-blob-suffix-served-whole", "GET", {"Range": "bytes=-5"}, 200, full(EMPTY_ETAG),
         blob=b""),
    Case("empty-blob-suffix-zero", "GET", {"Range": "bytes=-0"}, 416, unsatisfiable(0), blob=b""),
    # --- Methods: only GET has range handling (§14.2); methods are case-sensitive (§9.1).
    Case("head-ignores-range", "HEAD", {"Range": "bytes=0-9"}, 200, full()),
    Case("head-ignores-unsatisfiable-range", "HEAD", {"Range": "bytes=5000-"}, 200, full()),
    Case("post-ignores-range", "POST", {"Range": "bytes=0-9"}, 200, full()),
    Case("lowercase-get-is-not-get", "get", {"Range": "bytes=0-9"}, 200, full()),
    # --- If-None-Match (§13.1.2): weak comparison; 304 for GET/HEAD, 412 otherwise.
    Case("inm-match", "GET", {"If-None-Match": ETAG}, 304, not_modified()),
    Case("inm-match-head", "HEAD", {"If-None-Match": ETAG}, 304, not_modified()),
    Case("inm-weak-matches", "GET", {"If-None-Match": f"W/{ETAG}"}, 304, not_modified()),
    Case("inm-star", "GET", {"If-None-Match": "*"}, 304, not_modified()),
    Case("inm-in-list", "GET", {"If-None-Match": f'"x", {OTHER_ETAG},{ETAG}'}, 304,
         not_modified()),
    Case("inm-list-ows-and-empties", "GET", {"If-None-Match": f' , "x" ,\t{ETAG} ,'}, 304,
         not_modified()),
    Case("inm-other", "GET", {"If-None-Match": OTHER_ETAG}, 200, full()),
    Case("inm-case-differs", "GET", {"If-None-Match": ETAG.upper()}, 200, full()),
    Case("inm-lowercase-weak-prefix-malformed", "GET", {"If-None-Match": f"w/{ETAG}"}, 200,
         full()),
    Case("inm-unquoted-malformed-ignored", "GET", {"If-None-Match": SHA}, 200, full()),
    Case("inm-junk-in-list-ignored", "GET", {"If-None-Match": f"{ETAG}, junk"}, 200, full()),
    Case("inm-star-in-list-malformed", "GET", {"If-None-Match": f"*, {ETAG}"}, 200, full()),
    Case("inm-empty-matches-nothing", "GET", {"If-None-Match": ""}, 200, full()),
    Case("inm-match-post-412", "POST", {"If-None-Match": ETAG}, 412),
    Case("inm-star-put-412", "PUT", {"If-None-Match": "*"}, 412),
    Case("inm-match-beats-range", "GET", {"If-None-Match": ETAG, "Range": "bytes=0-9"}, 304,
         not_modified()),
    Case("inm-match-beats-unsatisfiable", "GET",
         {"If-None-Match": ETAG, "Range": "bytes=5000-"}, 304, not_modified()),
    Case("inm-other-then-range", "GET", {"If-None-Match": OTHER_ETAG, "Range": "bytes=0-9"}, 206,
         single(0, 9), ((0, 9),)),
    # --- If-Match (§13.1.1): strong comparison; false (or malformed) is 412, first of all.
    Case("im-match", "GET", {"If-Match": ETAG}, 200, full()),
    Case("im-star", "GET", {"If-Match": "*"}, 200, full()),
    Case("im-in-list", "GET", {"If-Match": f"{OTHER_ETAG}, {ETAG}"}, 200, full()),
    Case("im-weak-never-matches", "GET", {"If-Match": f"W/{ETAG}"}, 412),
    Case("im-other", "GET", {"If-Match": OTHER_ETAG}, 412),
    Case("im-malformed-fails", "GET", {"If-Match": SHA}, 412),
    Case("im-empty-fails", "GET", {"If-Match": ""}, 412),
    Case("im-fails-before-inm", "GET", {"If-Match": OTHER_ETAG, "If-None-Match": ETAG}, 412),
    Case("im-fails-before-range", "GET", {"If-Match": OTHER_ETAG, "Range": "bytes=0-9"}, 412),
    Case("im-match-then-inm-match", "GET", {"If-Match": ETAG, "If-None-Match": ETAG}, 304,
         not_modified()),
    Case("im-match-then-range", "GET", {"If-Match": ETAG, "Range": "bytes=0-9"}, 206,
         single(0, 9), ((0, 9),)),
    # --- Dates: no Last-Modified, so If-(Un)Modified-Since are ignored (§13.1.3-4).
    Case("ius-ignored", "GET", {"If-Unmodified-Since": "Sun, 06 Nov 1994 08:49:37 GMT"}, 200,
         full()),
    Case("ims-ignored", "GET", {"If-Modified-Since": "Fri, 01 Jan 2100 00:00:00 GMT"}, 200,
         full()),
    # --- If-Range (§13.1.5): strong comparison; false means the Range is ignored.
    Case("if-range-match", "GET", {"If-Range": ETAG, "Range": "bytes=0-9"}, 206, single(0, 9),
         ((0, 9),)),
    Case("if-range-match-multipart", "GET", {"If-Range": ETAG, "Range": "bytes=0-9,20-29"}, 206,
         full(), ((0, 9), (20, 29)), multipart=True),
    Case("if-range-other", "GET", {"If-Range": OTHER_ETAG, "Range": "bytes=0-9"}, 200, full()),
    Case("if-range-weak-never-matches", "GET", {"If-Range": f"W/{ETAG}", "Range": "bytes=0-9"},
         200, full()),
    Case("if-range-date-never-matches", "GET",
         {"If-Range": "Sun, 06 Nov 1994 08:49:37 GMT", "Range": "bytes=0-9"}, 200, full()),
    Case("if-range-malformed", "GET", {"If-Range": SHA, "Range": "bytes=0-9"}, 200, full()),
    Case("if-range-list-malformed", "GET", {"If-Range": f"{ETAG}, {ETAG}", "Range": "bytes=0-9"},
         200, full()),
    Case("if-range-without-range", "GET", {"If-Range": OTHER_ETAG}, 200, full()),
    Case("if-range-match-unsatisfiable", "GET", {"If-Range": ETAG, "Range": "bytes=5000-"}, 416,
         unsatisfiable()),
    Case("if-range-other-unsatisfiable", "GET", {"If-Range": OTHER_ETAG, "Range": "bytes=5000-"},
         200, full()),
    Case("if-range-head", "HEAD", {"If-Range": ETAG, "Range": "bytes=0-9"}, 200, full()),
    # --- Field names are case-insensitive (RFC 9110 §5.1).
    Case("lowercase-field-names", "GET", {"range": "bytes=0-9", "if-range": ETAG}, 206,
         single(0, 9), ((0, 9),)),
]
# fmt: on


def test_case_names_are_unique_and_headers_travel_as_ascii() -> None:
    assert len({case.name for case in CASES}) == len(CASES)
    for case in CASES:
        for name, value in case.headers.items():
            assert (name + value).isascii()
            assert "\r" not in value
            assert "\n" not in value


@pytest.mark.parametrize("case", CASES, ids=[case.name for case in CASES])
def test_evaluate(case: Case) -> None:
    decision = evaluate(case.method, case.etag, case.headers, len(case.blob))
    assert decision.status == case.status
    assert dict(decision.headers) == case.response_headers
    assert decision.ranges == case.ranges
    assert decision.multipart == case.multipart


@pytest.mark.parametrize(
    "case", [c for c in CASES if c.status in (412, 416)], ids=lambda case: case.name
)
def test_failures_say_why(case: Case) -> None:
    assert evaluate(case.method, case.etag, case.headers, len(case.blob)).reason


def test_repeated_fields_are_one_list() -> None:
    # RFC 9110 §5.3: If-None-Match sent twice means the two lists joined.
    headers = CIMultiDict([("If-None-Match", OTHER_ETAG), ("if-none-match", ETAG)])
    assert evaluate("GET", ETAG, headers, 1000).status == 304


def test_repeated_range_is_invalid_and_ignored() -> None:
    headers = CIMultiDict([("Range", "bytes=0-9"), ("Range", "bytes=20-29")])
    assert evaluate("GET", ETAG, headers, 1000).status == 200


def test_decision_headers_are_read_only() -> None:
    decision = evaluate("GET", ETAG, {}, 1000)
    with pytest.raises(TypeError):
        decision.headers["ETag"] = "x"  # type: ignore[index]
    assert isinstance(decision, Answer)


@pytest.mark.parametrize("etag", ["abc", 'W/"abc"', '"a b"', ""])
def test_own_etag_must_be_strong(etag: str) -> None:
    with pytest.raises(ValueError, match="ETag"):
        evaluate("GET", etag, {}, 10)


# --- Entity tags (RFC 9110 §8.8.3) ------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "tags"),
    [
        ('"abc"', (EntityTag("abc"),)),
        ('W/"abc"', (EntityTag("abc", weak=True),)),
        ('""', (EntityTag(""),)),
        ('"a,b", W/"c"', (EntityTag("a,b"), EntityTag("c", weak=True))),
        ('\t"a"\t,\t"b"\t', (EntityTag("a"), EntityTag("b"))),
        (",,", ()),
        ("", ()),
        ("*", "*"),
        (" * ", "*"),
        ('"\u00e9"', (EntityTag("\u00e9"),)),  # obs-text
    ],
)
def test_parse_entity_tags(text: str, tags: object) -> None:
    assert parse_entity_tags(text) == tags


@pytest.mark.parametrize(
    "text",
    [
        "abc",
        '"abc',
        'abc"',
        'w/"abc"',
        "W/abc",
        '"a" "b"',
        '"a"x',
        '"a b"',
        '"a\x7f"',
        "**",
        '*, "a"',
        '"a",*',
        'W/ "a"',
    ],
)
def test_malformed_entity_tag_lists(text: str) -> None:
    assert parse_entity_tags(text) is None


def test_parse_entity_tag_takes_exactly_one() -> None:
    assert parse_entity_tag(' W/"x" ') == EntityTag("x", weak=True)
    assert parse_entity_tag('"x", "y"') is None
    assert str(EntityTag("x", weak=True)) == 'W/"x"'


def test_comparison_table_of_rfc_9110_8_8_3_2() -> None:
    w1, w2, s1, s2 = (EntityTag("1", True), EntityTag("2", True), EntityTag("1"), EntityTag("2"))
    assert [strong_match(*p) for p in [(w1, w1), (w1, w2), (w1, s1), (s1, s1)]] == [
        False,
        False,
        False,
        True,
    ]
    assert [weak_match(*p) for p in [(w1, w1), (w1, w2), (w1, s1), (s1, s1)]] == [
        True,
        False,
        True,
        True,
    ]
    assert not strong_match(s1, s2)


# --- Repr-Digest (RFC 9530) --------------------------------------------------------------


def test_repr_digest_is_the_base64_of_the_raw_sha256() -> None:
    expected = base64.b64encode(hashlib.sha256(BLOB).digest()).decode()
    assert parse_repr_digest_value(SHA) == f"sha-256=:{expected}:"
    # The empty string's digest, as RFC 9530 examples write it.
    assert parse_repr_digest_value(EMPTY_SHA) == (
        "sha-256=:47DEQpj8HBSa+/TImW+5JCeuQeRkm5NMpJWZG3hSuFU=:"
    )
    assert etag_for(SHA) == ETAG


@pytest.mark.parametrize("bad", ["", "ab", SHA[:-1] + "g", SHA[:32] + " " + SHA[33:], SHA + "0"])
def test_repr_digest_refuses_what_is_not_a_sha256(bad: str) -> None:
    with pytest.raises(ValueError, match="sha256"):
        parse_repr_digest_value(bad)


# --- Properties -------------------------------------------------------------------------

field_names = st.sampled_from(
    ["Range", "If-Range", "If-Match", "If-None-Match", "If-Modified-Since", "range", "X-Other"]
)
field_values = st.one_of(
    st.text(),
    st.sampled_from([ETAG, f"W/{ETAG}", "*", OTHER_ETAG, "bytes=0-9", "bytes=-0", "bytes=5-"]),
    st.lists(st.sampled_from([ETAG, "W/", '"', ",", " ", "*", "bytes=", "0", "-", "9" * 25])).map(
        "".join
    ),
)
methods = st.sampled_from(["GET", "HEAD", "POST", "get", ""]) | st.text(max_size=8)


@settings(deadline=None)
@given(
    method=methods,
    headers=st.dictionaries(field_names, field_values, max_size=5),
    size=st.integers(0, 2000),
)
def test_evaluate_never_raises_and_stays_consistent(
    method: str, headers: Mapping[str, str], size: int
) -> None:
    decision = evaluate(method, ETAG, headers, size)
    assert decision.status in (200, 206, 304, 412, 416)
    if decision.status == 206:
        assert method == "GET"
        assert decision.ranges
        assert decision.multipart == (len(decision.ranges) > 1)
        assert ("Content-Range" in decision.headers) != decision.multipart
        for start, end in decision.ranges:
            assert 0 <= start <= end < size
    else:
        assert not decision.ranges
        assert not decision.multipart
    if decision.status == 304:
        assert method in ("GET", "HEAD")
    if method == "HEAD":
        assert decision.status in (200, 304, 412)
