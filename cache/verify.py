"""Blob verification: a blob's bytes must hash to its name.

Content addressing (docs/formats.md § Store and catalog) makes a blob's name, the lowercase
hex sha256 of its bytes, a promise that the server hands on as a strong ETag and
``Cache-Control: immutable`` (docs/serving.md). Every place that reads bytes it did not
just write checks that promise here, in one way: the store on request (``BlobStore.read``
with ``verify``, ``BlobStore.verify``), the origin on first serving a store file and after
its ``stat`` changes, and the edge on every file of its cache and every body an origin
sends. A :class:`BlobHasher` hashes the bytes as they stream by (constant memory, one
pass beside whatever else reads them); :meth:`BlobHasher.check` raises the one typed
error, :class:`BlobCorrupt`.

Standard library only (the lean server imports this).
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Iterator
from typing import BinaryIO

from nerfhub.errors import NerfhubError

__all__ = [
    "BLOB_NAME",
    "CHUNK_BYTES",
    "BlobCorrupt",
    "BlobHasher",
    "blob_name",
    "chunks",
    "verify_file",
]

#: A blob's name: the lowercase hex sha256 of its bytes (upper case is another string).
BLOB_NAME = re.compile(r"[0-9a-f]{64}")
#: Bytes read per step when a blob is streamed (hashing, copying).
CHUNK_BYTES = 1 << 20


class BlobCorrupt(NerfhubError):  # noqa: N818 (names what happened)
    """Bytes that do not hash to their blob's name (disk damage, a manual edit).

    With ``actual`` (the digest found) the message says how to repair the store; without
    it, a server refusing a file it found corrupt before (and does not hash again until
    the file changes) says that the blob is not served until it is restored.
    """

    http_status = 500
    exit_code = 1

    def __init__(self, sha: str, actual: str | None = None) -> None:
        if actual is None:
            message = (
                f"blob {sha} in the store does not match its sha256; it is not served until "
                "the file is restored (rebuild the scene with nerfhub build, or copy the blob "
                "back)"
            )
        else:
            message = (
                f"blob {sha} is corrupt: its content hashes to {actual} "
                "(remove it and put the original bytes again)"
            )
        super().__init__(message)
        self.sha = sha
        self.actual = actual


def blob_name(data: bytes) -> str:
    """The name of a blob with these bytes: their sha256, 64 lowercase hex digits."""
    return hashlib.sha256(data).hexdigest()


class BlobHasher:
    """The sha256 of bytes as they stream by, held against the name ``sha`` they claim."""

    def __init__(self, sha: str) -> None:
        self.sha = sha
        self._hash = hashlib.sha256()

    def update(self, chunk: bytes) -> None:
        self._hash.update(chunk)  # hashlib releases the GIL on large buffers

    @property
    def actual(self) -> str:
        """The digest of the bytes seen so far."""
        return self._hash.hexdigest()

    @property
    def matches(self) -> bool:
        return self.actual == self.sha

    def check(self) -> None:
        """Raise :class:`BlobCorrupt` unless the bytes seen hash to ``sha``."""
        actual = self.actual
        if actual != self.sha:
            raise BlobCorrupt(self.sha, actual)


def chunks(fh: BinaryIO) -> Iterator[bytes]:
    """The rest of ``fh``, :data:`CHUNK_BYTES` at a time."""
    while chunk := fh.read(CHUNK_BYTES):
        yield chunk


def verify_file(sha: str, fh: BinaryIO) -> None:
    """Hash the rest of ``fh`` (constant memory); raise :class:`BlobCorrupt` on a mismatch."""
    hasher = BlobHasher(sha)
    for chunk in chunks(fh):
        hasher.update(chunk)
    hasher.check()
