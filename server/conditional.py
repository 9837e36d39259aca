"""Conditional and range requests for immutable blobs (RFC 9110 §13, §14): what to answer.

:func:`evaluate` turns a request's method and header fields into an :class:`Answer`:
the status (200, 206, 304, 412 or 416), the byte ranges of a 206 and the header fields
that go with it. A blob's validator is its strong ETag ``"<sha256>"``; blobs never change,
so there is no ``Last-Modified`` and the date preconditions never apply. Pure functions,
standard library only; the asset handler does the I/O.

Choices where RFC 9110 leaves room (each one is a row of the tests' table):

- A malformed ``If-Match`` (anything outside ``"*" / #entity-tag``, §13.1.1) is a false
  condition, so 412: the client asked us to act only on a representation it names, and
  we cannot tell which one it named.
- A malformed ``If-None-Match`` (§13.1.2) is ignored, as if absent: the worst outcome is
  a full 200 instead of a 304, which costs bytes but never serves a wrong one.
- A malformed ``If-Range`` (§13.1.5) is a false condition, as its step 3 says: 200 full.
- ``HEAD`` ignores ``Range`` (and so ``If-Range``) and answers 200 with the full length:
  §14.2 says a server MUST ignore Range for a method that does not define range
  handling, and GET is the only one that does.
- Methods are case-sensitive (§9.1): ``get`` is not GET, so it gets no range handling
  and a matching ``If-None-Match`` is a 412 for it, as for any method but GET and HEAD.
- A header field sent several times is read as one comma-joined list (§5.3): for the list
  fields that is its meaning; for ``Range`` and ``If-Range`` the joined value is invalid
  and is handled as such (ignored, resp. false).
"""

from __future__ import annotations

import base64
import types
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Final, Literal

from nerfhub.server.ranges import (
    ByteRange,
    RangeKind,
    content_range,
    parse_range,
    unsatisfied_range,
)

#: ``Cache-Control`` of every blob response that may be stored: the bytes never change.
IMMUTABLE_CACHE_CONTROL: Final = "public, max-age=31536000, immutable"

_OWS: Final = " \t"
_HEX: Final = frozenset("0123456789abcdefABCDEF")
#: Methods whose If-None-Match failure is a 304 rather than a 412 (RFC 9110 §13.1.2).
_SAFE_READS: Final = frozenset({"GET", "HEAD"})


@dataclass(frozen=True, slots=True)
class EntityTag:
    """An entity-tag (RFC 9110 §8.8.3): the opaque text between the quotes, and W/."""

    opaque: str
    weak: bool = False

    def __str__(self) -> str:
        return f'{"W/" if self.weak else ""}"{self.opaque}"'


#: The ``*`` of ``If-Match`` / ``If-None-Match``: any current representation.
AnyTag = Literal["*"]


def strong_match(a: EntityTag, b: EntityTag) -> bool:
    """RFC 9110 §8.8.3.2: both strong and their opaque-tags equal, character by character."""
    return not a.weak and not b.weak and a.opaque == b.opaque


def weak_match(a: EntityTag, b: EntityTag) -> bool:
    """RFC 9110 §8.8.3.2: opaque-tags equal, whether or not either is weak."""
    return a.opaque == b.opaque


def parse_entity_tag(text: str) -> EntityTag | None:
    """One entity-tag and nothing else (OWS around it allowed), or None if malformed."""
    value = text.strip(_OWS)
    tag, end = _scan_tag(value, 0)
    return tag if tag is not None and end == len(value) else None


def parse_entity_tags(text: str) -> tuple[EntityTag, ...] | AnyTag | None:
    """``"*" / #entity-tag`` (RFC 9110 §13.1.1-2), or None if the field is malformed.

    An empty list (``""`` or ``", ,"``) is valid and matches nothing (§5.6.1).
    """
    value = text.strip(_OWS)
    if value == "*":
        return "*"
    tags: list[EntityTag] = []
    pos = 0
    # RFC 9110 §5.6.1.2: `[ element ] *( OWS "," OWS [ element ] )`. Scan rather than split:
    # an opaque-tag may itself contain commas (etagc includes %x2C).
    while pos < len(value):
        if value[pos] == ",":
            pos = _skip_ows(value, pos + 1)
            continue
        tag, pos = _scan_tag(value, pos)
        if tag is None:
            return None
        tags.append(tag)
        pos = _skip_ows(value, pos)
        if pos < len(value) and value[pos] != ",":
            return None
    return tuple(tags)


def _scan_tag(text: str, pos: int) -> tuple[EntityTag | None, int]:
    """The entity-tag starting at ``pos`` and the index after it (None if there is none)."""
    # RFC 9110 §8.8.3: entity-tag = [ %s"W/" ] DQUOTE *etagc DQUOTE; "W/" is case-sensitive.
    weak = text.startswith("W/", pos)
    start = pos + 2 if weak else pos
    if not text.startswith('"', start):
        return None, pos
    end = text.find('"', start + 1)
    if end < 0:
        return None, pos
    opaque = text[start + 1 : end]
    # etagc = %x21 / %x23-7E / obs-text: no controls, no space, no DEL.
    if any(c <= " " or c == "\x7f" for c in opaque):
        return None, pos
    return EntityTag(opaque, weak), end + 1


def _skip_ows(text: str, pos: int) -> int:
    while pos < len(text) and text[pos] in _OWS:
        pos += 1
    return pos


@dataclass(frozen=True, slots=True)
class Answer:
    """How to answer a GET/HEAD of a blob (or whether another method may proceed)."""

    #: 200 (full), 206 (ranges), 304 (not modified), 412 (precondition failed), 416.
    status: int
    #: For 206: sorted, disjoint ranges inside the blob; empty otherwise.
    ranges: tuple[ByteRange, ...] = ()
    #: For 206: whether the body is multipart/byteranges (more than one range).
    multipart: bool = False
    #: Header fields this answer sets (ETag, Cache-Control, Accept-Ranges, Content-Range).
    #: The handler adds Content-Type, Content-Length, Repr-Digest and CORS itself.
    headers: Mapping[str, str] = field(default_factory=lambda: types.MappingProxyType({}))
    #: For 412/416 (and ignored Range / If-Range), why, in words for logs and error bodies.
    reason: str = ""


def evaluate(method: str, etag: str, headers: Mapping[str, str], size: int) -> Answer:
    """Decide the answer to ``method`` on a blob of ``size`` bytes whose ETag is ``etag``.

    ``headers`` is the request's header fields (any key case; a multidict's repeated fields
    are joined). Never raises on any header values; raises ``ValueError`` only if ``etag``
    is not a strong entity-tag or ``size`` is negative.
    """
    current = parse_entity_tag(etag)
    if current is None or current.weak:
        raise ValueError(f"ETag {etag!r} is not a strong entity-tag")
    if size < 0:
        raise ValueError(f"size must be >= 0, got {size}")
    fields = _fields(headers)
    stored = {"ETag": str(current), "Cache-Control": IMMUTABLE_CACHE_CONTROL}

    # RFC 9110 §13.2.2 step 1: If-Match, strong comparison (§13.1.1).
    if_match = fields.get("if-match")
    if if_match is not None and not _if_match(parse_entity_tags(if_match), current):
        return Answer(412, reason="If-Match names no current representation")
    # Step 2: If-Unmodified-Since is ignored: no modification date (§13.1.4).
    # Step 3: If-None-Match, weak comparison (§13.1.2); a malformed one is ignored.
    if_none_match = fields.get("if-none-match")
    if if_none_match is not None and not _if_none_match(parse_entity_tags(if_none_match), current):
        if method in _SAFE_READS:
            # RFC 9110 §15.4.5: a 304 carries the ETag and Cache-Control a 200 would.
            return Answer(304, headers=types.MappingProxyType(stored))
        return Answer(412, reason="If-None-Match matches the current representation")
    # Step 4: If-Modified-Since is ignored: no modification date (§13.1.3).

    full = types.MappingProxyType({**stored, "Accept-Ranges": "bytes"})
    range_field = fields.get("range")
    # RFC 9110 §14.2: GET is the only method with range handling; others ignore Range.
    if method != "GET" or range_field is None:
        return Answer(200, headers=full)
    # Step 5 / §13.1.5: If-Range false means the Range is ignored and the whole blob sent.
    if_range = fields.get("if-range")
    if if_range is not None and not _if_range(if_range, current):
        return Answer(200, headers=full, reason="If-Range does not match; Range ignored")
    spec = parse_range(range_field, size)
    if spec.kind is RangeKind.UNSATISFIABLE:
        # RFC 9110 §15.5.17: a 416 names the current length in Content-Range.
        headers_416 = {"Content-Range": unsatisfied_range(size)}
        return Answer(416, headers=types.MappingProxyType(headers_416), reason=spec.reason)
    if spec.kind is RangeKind.IGNORE:
        return Answer(200, headers=full, reason=f"Range ignored: {spec.reason}")
    if len(spec.ranges) == 1:
        # RFC 9110 §15.3.7.1: a single part carries Content-Range in the response itself.
        (start, end) = spec.ranges[0]
        single = {**full, "Content-Range": content_range(start, end, size)}
        return Answer(206, spec.ranges, headers=types.MappingProxyType(single))
    # RFC 9110 §15.3.7.2: several parts go in multipart/byteranges, each with its own range.
    return Answer(206, spec.ranges, multipart=True, headers=full)


def _fields(headers: Mapping[str, str]) -> dict[str, str]:
    """The request fields we read, by lower-case name, repeated ones comma-joined (§5.3)."""
    wanted = {"if-match", "if-none-match", "if-range", "range"}
    fields: dict[str, str] = {}
    for name, value in headers.items():
        key = name.lower()
        if key in wanted:
            fields[key] = f"{fields[key]}, {value}" if key in fields else value
    return fields


def _if_match(tags: tuple[EntityTag, ...] | AnyTag | None, current: EntityTag) -> bool:
    # RFC 9110 §13.1.1: "*" is true when a current representation exists (the blob does);
    # otherwise true if any listed tag strongly matches. A malformed field is false.
    if tags == "*":
        return True
    return tags is not None and any(strong_match(tag, current) for tag in tags)


def _if_none_match(tags: tuple[EntityTag, ...] | AnyTag | None, current: EntityTag) -> bool:
    # RFC 9110 §13.1.2: "*" is false when a current representation exists; otherwise false
    # if any listed tag weakly matches. A malformed field is ignored, i.e. true.
    if tags == "*":
        return False
    return tags is None or not any(weak_match(tag, current) for tag in tags)


def _if_range(value: str, current: EntityTag) -> bool:
    # RFC 9110 §13.1.5: an entity-tag validator matches by strong comparison (a weak tag
    # never does); an HTTP-date needs a Last-Modified, which blobs lack; anything else is
    # false. So only our exact strong tag keeps the Range.
    tag = parse_entity_tag(value)
    return tag is not None and strong_match(tag, current)


def none_match(if_none_match: str | None, etag: str) -> bool:
    """Whether an ``If-None-Match`` field value matches ``etag`` (weak comparison, RFC 9110
    §13.1.2): the 304 test for the server's small non-blob responses (manifests, catalogs)."""
    if if_none_match is None:
        return False
    tags = parse_entity_tags(if_none_match)
    opaque = etag.strip('"')
    return tags == "*" or (isinstance(tags, tuple) and any(t.opaque == opaque for t in tags))


def etag_for(sha256_hex: str) -> str:
    """The strong ETag of the blob with this sha256: ``"<sha256>"`` (RFC 9110 §8.8.3)."""
    _check_sha256(sha256_hex)
    return f'"{sha256_hex}"'


def parse_repr_digest_value(sha256_hex: str) -> str:
    """The ``Repr-Digest`` value for the blob with this sha256 (RFC 9530 §3).

    ``sha-256=:<base64 of the 32 raw digest bytes>:``, a Structured Fields dictionary whose
    value is a byte sequence (RFC 8941 §3.3.5).
    """
    _check_sha256(sha256_hex)
    digest = bytes.fromhex(sha256_hex)
    return f"sha-256=:{base64.b64encode(digest).decode('ascii')}:"


def _check_sha256(sha256_hex: str) -> None:
    # bytes.fromhex alone would accept spaces; demand exactly 64 hex digits.
    if len(sha256_hex) != 64 or not set(sha256_hex) <= _HEX:
        raise ValueError(f"{sha256_hex!r} is not a sha256 in hex")
