"""Blob verification (``nerfhub.cache.verify``): the one check that bytes match their name."""

from __future__ import annotations

import hashlib
import io

import pytest

from nerfhub.cache import verify as verify_module
from nerfhub.cache.verify import BlobCorrupt, BlobHasher, blob_name, chunks, verify_file
from nerfhub.errors import NerfhubError

DATA = b"draco geometry bytes" * 100
SHA = hashlib.sha256(DATA).hexdigest()


def test_the_name_of_bytes_is_their_sha256() -> None:
    assert blob_name(DATA) == SHA


def test_the_hasher_follows_the_bytes_in_any_chunking() -> None:
    hasher = BlobHasher(SHA)
    for i in range(0, len(DATA), 7):
        hasher.update(DATA[i : i + 7])
    assert hasher.matches
    assert hasher.actual == SHA
    hasher.check()


def test_other_bytes_raise_the_typed_error_with_both_digests() -> None:
    hasher = BlobHasher(SHA)
    hasher.update(DATA[:-1] + b"!")
    assert not hasher.matches
    with pytest.raises(BlobCorrupt) as info:
        hasher.check()
    assert isinstance(info.value, NerfhubError)
    assert info.value.http_status == 500
    assert (info.value.sha, info.value.actual) == (SHA, hasher.actual)
    assert SHA in str(info.value)
    assert hasher.actual in str(info.value)


def test_a_refusal_without_a_digest_says_it_is_not_served() -> None:
    message = str(BlobCorrupt(SHA))
    assert "does not match its sha256" in message
    assert "not served" in message


def test_verify_file_streams_in_chunks(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(verify_module, "CHUNK_BYTES", 5)
    assert [len(c) for c in chunks(io.BytesIO(b"x" * 12))] == [5, 5, 2]
    verify_file(SHA, io.BytesIO(DATA))
    with pytest.raises(BlobCorrupt, match=SHA):
        verify_file(SHA, io.BytesIO(DATA + b"\0"))
