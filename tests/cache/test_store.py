"""The content-addressed blob store: naming, dedup, atomicity, integrity, failure paths."""

from __future__ import annotations

import errno
import hashlib
import os
import re
import stat
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from nerfhub.cache import store as store_module
from nerfhub.cache.store import (
    BlobNotFound,
    BlobStore,
    InvalidBlobName,
    StoreWriteError,
    check_sha256,
)
from nerfhub.cache.verify import BlobCorrupt
from nerfhub.errors import InputError

DATA = b"feature texture bytes"
SHA = hashlib.sha256(DATA).hexdigest()
ABSENT = "0" * 64


@pytest.fixture
def store(tmp_path: Path) -> BlobStore:
    return BlobStore(tmp_path / "store")


def leftovers(store: BlobStore) -> list[str]:
    tmp = store.root / "tmp"
    return sorted(p.name for p in tmp.iterdir()) if tmp.is_dir() else []


def flip_byte(path: Path, offset: int = 0) -> None:
    path.chmod(0o644)
    data = bytearray(path.read_bytes())
    data[offset] ^= 0x01
    path.write_bytes(bytes(data))


# -- put and read ---------------------------------------------------------------------------


def test_put_returns_lowercase_hex_sha256(store: BlobStore) -> None:
    assert store.put(DATA) == SHA


def test_read_returns_the_bytes_put(store: BlobStore) -> None:
    assert store.read(store.put(DATA)) == DATA


def test_empty_blob_round_trips(store: BlobStore) -> None:
    assert store.read(store.put(b""), verify=True) == b""


def test_layout_is_blobs_shard_sha(store: BlobStore) -> None:
    store.put(DATA)
    assert store.path(SHA) == store.root / "blobs" / SHA[:2] / SHA


def test_blob_files_are_read_only(store: BlobStore) -> None:
    store.put(DATA)
    assert stat.S_IMODE(store.path(SHA).stat().st_mode) == 0o444


def test_put_of_existing_blob_writes_nothing(
    store: BlobStore, monkeypatch: pytest.MonkeyPatch
) -> None:
    store.put(DATA)

    def no_temporaries(*args: object, **kwargs: object) -> tuple[int, str]:
        raise AssertionError("a temporary was created for a blob the store already has")

    monkeypatch.setattr(tempfile, "mkstemp", no_temporaries)
    assert store.put(DATA) == SHA


def test_has_size_and_open(store: BlobStore) -> None:
    assert not store.has(SHA)
    store.put(DATA)
    assert store.has(SHA)
    assert SHA in store
    assert store.size(SHA) == len(DATA)
    with store.open(SHA) as fh:
        assert fh.read() == DATA


def test_put_file_streams_in_chunks(
    store: BlobStore, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(store_module, "CHUNK_BYTES", 7)
    src = tmp_path / "big.bin"
    data = bytes(range(256)) * 5
    src.write_bytes(data)
    sha = store.put_file(src)
    assert sha == hashlib.sha256(data).hexdigest()
    assert store.read(sha) == data
    assert leftovers(store) == []


def test_put_file_of_existing_blob_leaves_no_temporary(store: BlobStore, tmp_path: Path) -> None:
    src = tmp_path / "f.bin"
    src.write_bytes(DATA)
    store.put(DATA)
    assert store.put_file(src) == SHA
    assert leftovers(store) == []
    assert list(store) == [SHA]


def test_put_file_of_missing_source_is_an_input_error(store: BlobStore, tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"nope\.bin"):
        store.put_file(tmp_path / "nope.bin")
    assert list(store) == []


def test_blobs_lists_every_hash_sorted_and_ignores_strays(store: BlobStore) -> None:
    shas = sorted(store.put(bytes([i])) for i in range(5))
    (store.root / "blobs" / "zz").mkdir()
    (store.root / "blobs" / shas[0][:2] / "notes.txt").write_text("x")
    assert list(store.blobs()) == shas
    assert list(store) == shas


def test_total_bytes_sums_blob_sizes(store: BlobStore) -> None:
    store.put(b"abc")
    store.put(b"defgh")
    store.put(b"abc")
    assert store.total_bytes() == 8


def test_an_empty_store_lists_nothing(store: BlobStore) -> None:
    assert list(store) == []
    assert store.total_bytes() == 0


def test_remove_deletes_the_blob(store: BlobStore) -> None:
    store.put(DATA)
    store.remove(SHA)
    assert not store.has(SHA)
    with pytest.raises(BlobNotFound):
        store.remove(SHA)


# -- missing and invalid names --------------------------------------------------------------

READERS: dict[str, Callable[[BlobStore, str], object]] = {
    "path": BlobStore.path,
    "size": BlobStore.size,
    "read": BlobStore.read,
    "open": BlobStore.open,
    "verify": BlobStore.verify,
    "remove": BlobStore.remove,
}


@pytest.mark.parametrize("method", READERS.values(), ids=READERS.keys())
def test_missing_blob_is_not_found_404(store: BlobStore, method: Callable[..., object]) -> None:
    with pytest.raises(BlobNotFound, match=ABSENT) as info:
        method(store, ABSENT)
    assert info.value.http_status == 404


BAD_NAMES = [
    "../x",
    "../" + SHA[3:],
    SHA[:2] + "/" + SHA[3:],
    "/etc/passwd",
    SHA.upper(),
    SHA[:-1],
    SHA + "0",
    "",
    SHA[:63] + "\x00",
    SHA[:63] + "g",
    " " + SHA[1:],
]


@pytest.mark.parametrize("name", BAD_NAMES)
@pytest.mark.parametrize("method", [*READERS.values(), BlobStore.has], ids=[*READERS, "has"])
def test_invalid_names_are_rejected_before_the_filesystem(
    store: BlobStore, method: Callable[..., object], name: str
) -> None:
    with pytest.raises(InvalidBlobName, match=re.escape(repr(name))) as info:
        method(store, name)
    assert info.value.http_status == 400
    assert not store.root.exists()


@given(st.text(max_size=70))
def test_check_sha256_accepts_exactly_64_lowercase_hex(text: str) -> None:
    if re.fullmatch(r"[0-9a-f]{64}", text):
        assert check_sha256(text) == text
    else:
        with pytest.raises(InvalidBlobName):
            check_sha256(text)


@given(st.binary(max_size=64))
def test_any_sha256_hexdigest_is_a_valid_name(data: bytes) -> None:
    sha = hashlib.sha256(data).hexdigest()
    assert check_sha256(sha) == sha


# -- integrity ------------------------------------------------------------------------------


def test_read_with_verify_catches_a_flipped_byte(store: BlobStore) -> None:
    store.put(DATA)
    flip_byte(store.path(SHA), 3)
    with pytest.raises(BlobCorrupt) as info:
        store.read(SHA, verify=True)
    message = str(info.value)
    assert SHA in message
    assert hashlib.sha256(store.read(SHA)).hexdigest() in message


def test_read_without_verify_returns_the_stored_bytes(store: BlobStore) -> None:
    store.put(DATA)
    flip_byte(store.path(SHA))
    assert store.read(SHA) != DATA


def test_verify_catches_a_flipped_byte(store: BlobStore) -> None:
    store.put(DATA)
    store.verify(SHA)
    flip_byte(store.path(SHA), len(DATA) - 1)
    with pytest.raises(BlobCorrupt, match=SHA):
        store.verify(SHA)


# -- failures while writing -----------------------------------------------------------------


def _raise(code: int) -> Callable[..., object]:
    def fail(*args: object, **kwargs: object) -> object:
        raise OSError(code, os.strerror(code))

    return fail


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EDQUOT], ids=["ENOSPC", "EDQUOT"])
@pytest.mark.parametrize("call", ["write", "fsync", "replace"])
def test_a_full_disk_leaves_no_blob_and_no_temporary(
    store: BlobStore, monkeypatch: pytest.MonkeyPatch, call: str, code: int
) -> None:
    monkeypatch.setattr(os, call, _raise(code))
    with pytest.raises(StoreWriteError) as info:
        store.put(DATA)
    monkeypatch.undo()
    err = info.value
    assert err.http_status == 507
    assert err.errno == code
    assert str(store.root) in str(err)
    assert os.strerror(code) in str(err)
    assert not store.has(SHA)
    assert leftovers(store) == []


def test_a_full_disk_during_put_file_leaves_nothing(
    store: BlobStore, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    src = tmp_path / "f.bin"
    src.write_bytes(DATA)
    monkeypatch.setattr(os, "write", _raise(errno.ENOSPC))
    with pytest.raises(StoreWriteError, match="No space left on device"):
        store.put_file(src)
    monkeypatch.undo()
    assert list(store) == []
    assert leftovers(store) == []


def test_no_temporary_can_be_created_is_a_store_write_error(
    store: BlobStore, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(tempfile, "mkstemp", _raise(errno.ENOSPC))
    with pytest.raises(StoreWriteError, match="ENOSPC"):
        store.put(DATA)


def test_a_blob_is_invisible_until_it_is_complete(
    store: BlobStore, monkeypatch: pytest.MonkeyPatch
) -> None:
    real_write = os.write
    seen_during_write: list[bool] = []

    def spying_write(fd: int, data: bytes) -> int:
        seen_during_write.append(store.has(SHA))
        return real_write(fd, data[:5])  # short writes: the store must loop

    monkeypatch.setattr(os, "write", spying_write)
    store.put(DATA)
    assert seen_during_write
    assert not any(seen_during_write)
    assert store.read(SHA, verify=True) == DATA


def test_concurrent_writers_of_one_blob_all_succeed_with_one_file(store: BlobStore) -> None:
    data = os.urandom(1 << 18)
    barrier = threading.Barrier(6)
    results: list[str] = []

    def writer() -> None:
        barrier.wait()
        results.append(store.put(data))

    threads = [threading.Thread(target=writer) for _ in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    sha = hashlib.sha256(data).hexdigest()
    assert results == [sha] * 6
    assert list(store) == [sha]
    assert leftovers(store) == []
    store.verify(sha)


# -- stale temporaries ----------------------------------------------------------------------


def test_sweep_removes_only_temporaries_older_than_an_hour(store: BlobStore) -> None:
    tmp = store.root / "tmp"
    tmp.mkdir(parents=True)
    old, fresh = tmp / "put-old.tmp", tmp / "put-fresh.tmp"
    old.write_bytes(b"half")
    fresh.write_bytes(b"in progress")
    two_hours_ago = time.time() - 7200
    os.utime(old, (two_hours_ago, two_hours_ago))
    assert store.sweep_temporaries() == 1
    assert leftovers(store) == ["put-fresh.tmp"]


def test_sweep_of_a_new_store_is_a_no_op(store: BlobStore) -> None:
    assert store.sweep_temporaries() == 0
