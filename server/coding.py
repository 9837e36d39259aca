"""Content coding of blobs on the wire (RFC 9110 §8.4, §12.5.3): gzip for JSON blobs.

A variant's MLP is JSON text of decimal floats (docs/formats.md), which gzip shrinks well
and a slow link then delivers sooner. PNG and Draco blobs are entropy-coded already (gzip gains
nothing), so only JSON is coded.

The gzip'd bytes are a second *representation* of the same blob (RFC 9110 §3.2, §8.4.1):

- it has its own strong ETag, ``"<sha256>.gz"`` (§8.8.3: a strong validator changes with
  the content coding), and its own ``Repr-Digest`` (RFC 9530 §3: the digest of the
  selected representation, i.e. of the coded bytes); the content stays addressed by the
  blob's sha256, which is what a viewer verifies after its browser decodes the body;
- every response of a codable blob says ``Vary: Accept-Encoding``, the identity ones
  included, so that a shared cache never hands gzip to a client that did not ask for it;
- a request with ``Range`` gets the identity representation: its byte positions are the
  blob's own, which is what resuming clients and the edge expect;
- a request without ``Accept-Encoding`` gets identity too (§12.5.3 would allow any
  coding, but plain ``curl`` and scripts would then receive bytes they cannot read).

The coding is deterministic (level 9, no timestamp, no name), so every server codes a blob
to the same bytes and the coded ETag and digest are the same everywhere. Pure functions
and a bounded memo; the asset handler runs the deflate off the event loop.
"""

from __future__ import annotations

import gzip
import hashlib
import re
from collections import OrderedDict
from dataclasses import dataclass
from typing import Final

#: media types worth coding: text. PNG and Draco are compressed already.
CODABLE_MEDIA: Final = frozenset({"application/json"})
#: larger JSON blobs go out as identity (the memo holds coded bytes in memory)
MAX_CODED_SOURCE: Final = 1 << 20
#: the memo's bound on coded bytes held
MEMO_BYTES: Final = 32 << 20
GZIP_LEVEL: Final = 9
_OWS: Final = " \t"
_TOKEN: Final = re.compile(r"[!#$%&'*+.^_`|~0-9a-z-]+")  # RFC 9110 §5.6.2, lower-cased
_QVALUE: Final = re.compile(r"0(\.[0-9]{0,3})?|1(\.0{0,3})?")


def codable(media_type: str, size: int) -> bool:
    """Whether a blob of this media type and size has a gzip representation."""
    return media_type in CODABLE_MEDIA and 0 < size <= MAX_CODED_SOURCE


def _qvalue(text: str) -> float | None:
    """An RFC 9110 §12.4.2 qvalue (``0``, ``0.5``, ``1.000``), or None if malformed."""
    return float(text.rstrip(".") or "0") if _QVALUE.fullmatch(text) else None


def accept_encoding(field: str | None) -> dict[str, float] | None:
    """The codings of an ``Accept-Encoding`` field value (§12.5.3), lower-cased, with their
    weights (``x-gzip`` read as ``gzip``, §8.4.1.3); None if the field is absent or
    malformed (then identity is sent: a wrong guess must never cost a client its bytes)."""
    if field is None:
        return None
    out: dict[str, float] = {}
    for member in field.split(","):
        member = member.strip(_OWS)
        if not member:
            continue  # §5.6.1: empty list elements are ignored
        name, *params = (p.strip(_OWS) for p in member.split(";"))
        name = name.lower()
        if not _TOKEN.fullmatch(name):
            return None
        q = 1.0
        for p in params:
            key, sep, value = p.partition("=")
            if key.strip(_OWS).lower() != "q" or not sep:
                return None
            parsed = _qvalue(value.strip(_OWS))
            if parsed is None:
                return None
            q = parsed
        out["gzip" if name == "x-gzip" else name] = q
    return out


def wants_gzip(field: str | None) -> bool:
    """Whether a request with this ``Accept-Encoding`` should get the gzip representation:
    gzip acceptable (named, or through ``*``, with q > 0) and weighted at least as high as
    identity (which is acceptable unless ``identity;q=0`` or a ``*;q=0`` not naming it)."""
    codings = accept_encoding(field)
    if not codings:
        return False
    star = codings.get("*")
    q_gzip = codings.get("gzip", star if star is not None else 0.0)
    q_identity = codings.get("identity", star if star is not None else 1.0)
    return q_gzip > 0.0 and q_gzip >= q_identity


def gzip_bytes(data: bytes) -> bytes:
    """``data`` gzip'd, the same bytes on every machine (no mtime, no file name)."""
    return gzip.compress(data, compresslevel=GZIP_LEVEL, mtime=0)


def coded_etag(sha256_hex: str) -> str:
    """The strong ETag of the blob's gzip representation."""
    return f'"{sha256_hex}.gz"'


@dataclass(frozen=True, slots=True)
class Coded:
    """A blob's gzip representation: the coded bytes and their sha256."""

    data: bytes
    sha256: str


class CodedMemo:
    """Coded representations by blob sha256, least recently used out past ``limit`` bytes
    (blobs never change, so an entry never goes stale)."""

    def __init__(self, limit: int = MEMO_BYTES) -> None:
        self.limit = limit
        self.held = 0
        self._entries: OrderedDict[str, Coded] = OrderedDict()

    def get(self, sha256_hex: str) -> Coded | None:
        entry = self._entries.get(sha256_hex)
        if entry is not None:
            self._entries.move_to_end(sha256_hex)
        return entry

    def put(self, sha256_hex: str, coded: Coded) -> None:
        if sha256_hex in self._entries or len(coded.data) > self.limit:
            return
        self._entries[sha256_hex] = coded
        self.held += len(coded.data)
        while self.held > self.limit:
            _, old = self._entries.popitem(last=False)
            self.held -= len(old.data)


def code(data: bytes) -> Coded:
    """The gzip representation of ``data`` (blocking: run it in an executor)."""
    coded = gzip_bytes(data)
    return Coded(coded, hashlib.sha256(coded).hexdigest())
