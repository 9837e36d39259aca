"""Content coding (``server/coding.py``): Accept-Encoding's grammar and weights, the
deterministic gzip, the memo's bound."""

from __future__ import annotations

import gzip

import pytest

from nerfhub.server.coding import (
    MAX_CODED_SOURCE,
    CodedMemo,
    accept_encoding,
    codable,
    code,
    coded_etag,
    wants_gzip,
)

#: (Accept-Encoding field, whether gzip is sent): RFC 9110 §12.5.3 with its §12.4.2 weights
WANTS = [
    (None, False),  # absent: identity (§12.5.3 allows any coding; plain clients read this)
    ("", False),  # empty: identity only
    ("gzip", True),
    ("gzip, deflate, br, zstd", True),  # what Chromium sends
    ("x-gzip", True),  # §8.4.1.3: x-gzip is gzip
    ("GZIP", True),  # codings are case-insensitive
    (" gzip ; q=0.8 , identity;q=0.5", True),
    ("gzip;q=0", False),  # q=0: not acceptable
    ("gzip;q=0.000", False),
    ("gzip;q=1.000", True),
    ("gzip;q=0.3", False),  # identity (implicitly q=1) is preferred
    ("gzip;q=0.5, identity;q=0.5", True),  # a tie: the smaller representation
    ("identity, gzip;q=0.5", False),
    ("*", True),  # any coding
    ("*;q=0", False),
    ("gzip;q=0.8, *;q=0", True),  # identity excluded through *, gzip named
    ("deflate", False),  # only codings we do not send: identity
    ("identity;q=0", False),  # refuses identity but names no coding we have: identity anyway
    (",, gzip,", True),  # §5.6.1: empty list elements are ignored
    ("gzip;q=2", False),  # malformed weight: the whole field is ignored
    ("gzip;q=1.001", False),
    ("gzip;q=.5", False),
    ("gzip;level=9", False),  # an unknown parameter: malformed
    ('"gzip"', False),  # not a token
    ("gzip deflate", False),
]


@pytest.mark.parametrize(("field", "expected"), WANTS)
def test_wants_gzip(field: str | None, expected: bool) -> None:
    assert wants_gzip(field) is expected


def test_accept_encoding_weights() -> None:
    assert accept_encoding("gzip;q=0.5, br, x-gzip;q=0.2") == {"gzip": 0.2, "br": 1.0}
    assert accept_encoding("identity;Q=0.") == {"identity": 0.0}
    assert accept_encoding("gzip;q=") is None
    assert accept_encoding(None) is None


def test_only_json_of_bounded_size_is_codable() -> None:
    assert codable("application/json", 35_599)
    assert codable("application/json", MAX_CODED_SOURCE)
    assert not codable("application/json", MAX_CODED_SOURCE + 1)
    assert not codable("application/json", 0)
    assert not codable("image/png", 80_000)  # entropy-coded already
    assert not codable("application/vnd.google.draco", 260_000)


def test_coding_is_deterministic_and_round_trips() -> None:
    data = b'{"0_bias":[' + b",".join(b"%.7g" % (i / 7) for i in range(3000)) + b"]}"
    a, b = code(data), code(data)
    assert a == b  # no timestamp: every server codes a blob to the same bytes
    assert gzip.decompress(a.data) == data
    assert len(a.data) < len(data) / 2
    assert coded_etag("ab" * 32) == f'"{"ab" * 32}.gz"'


def test_memo_keeps_its_bound_least_recently_used_out() -> None:
    memo = CodedMemo(limit=60)  # two of the 24-byte entries
    entries = {k: code(bytes([i]) * 40) for i, k in enumerate("abcd")}
    sizes = {k: len(c.data) for k, c in entries.items()}
    memo.put("a", entries["a"])
    memo.put("b", entries["b"])
    assert memo.get("a") is entries["a"]  # a is now the most recent
    for k in "cd":
        memo.put(k, entries[k])
    assert memo.held <= 60
    assert memo.held == sum(sizes[k] for k in "abcd" if memo.get(k) is not None)
    assert memo.get("b") is None  # the least recently used went first
    big = code(bytes(range(256)) * 4)
    memo.put("big", big)  # larger than the whole memo: not held
    assert memo.get("big") is None
