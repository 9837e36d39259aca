"""The content-addressed blob store: immutable files named by their sha256.

Every encoded file of every variant (Draco geometry, PNG feature textures, MLP JSON) and
every catalog document is a blob here. Naming a blob by the hash of its bytes gives
deduplication (variants share blobs) and lets the server hand out strong ETags and
``Cache-Control: immutable`` (docs/serving.md): a name can never mean other bytes. The
layout and the roles are docs/formats.md § Store and catalog; the check that bytes match
their name is :mod:`nerfhub.cache.verify`.

Layout under ``root``::

    blobs/<sha[:2]>/<sha>   the blob, read-only (0o444)
    tmp/                    temporaries being written (same filesystem, so rename is atomic)

A write goes temporary file → fsync → chmod 0o444 → rename into place → fsync the folder,
so a reader sees the whole blob or no blob, never a prefix. Two writers of the same blob
both rename identical bytes onto the same name; the last rename wins and both succeed.
Any OS failure while writing (a full disk above all) removes the temporary and raises
:class:`StoreWriteError`, leaving the store as it was.

Only the standard library: the lean server imports this (no numpy, no JAX).
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import os
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

from nerfhub.atomic import _fsync_dir
from nerfhub.cache.verify import BLOB_NAME, CHUNK_BYTES, BlobHasher, blob_name, verify_file
from nerfhub.errors import InputError, NerfhubError

__all__ = [
    "BlobNotFound",
    "BlobStore",
    "InvalidBlobName",
    "StoreWriteError",
    "check_sha256",
]

#: A temporary this old belongs to a writer that died; no live write takes an hour.
STALE_TEMPORARY_S = 3600.0
_BLOB_MODE = 0o444


class InvalidBlobName(InputError):  # noqa: N818 (names what happened)
    """A blob name that is not 64 lowercase hex digits (a typo, or a path trick)."""


class BlobNotFound(NerfhubError):  # noqa: N818 (names what happened)
    """The store has no blob of that name."""

    http_status = 404

    def __init__(self, sha: str) -> None:
        # The message may reach an HTTP client, so it names the blob, not the store's path.
        super().__init__(f"blob {sha} is not in the store")
        self.sha = sha


class StoreWriteError(NerfhubError):
    """The operating system refused a write (full disk, quota, permissions); nothing changed."""

    http_status = 507  # RFC 4918 §11.5 Insufficient Storage
    exit_code = 1

    def __init__(self, message: str, *, errno_code: int | None = None) -> None:
        super().__init__(message)
        self.errno = errno_code

    @classmethod
    def from_os_error(cls, root: Path, what: str, exc: OSError) -> StoreWriteError:
        code = exc.errno
        text = exc.strerror or (os.strerror(code) if code is not None else str(exc))
        name = errno.errorcode.get(code, "") if code is not None else ""
        hint = ""
        if code in (errno.ENOSPC, errno.EDQUOT):
            hint = "; free some space (or collect garbage) and try again"
        label = f" [{name}]" if name else ""
        return cls(f"store {root}: could not write {what}: {text}{label}{hint}", errno_code=code)


def check_sha256(text: str) -> str:
    """Return ``text`` if it is a blob name (64 lowercase hex digits), else raise.

    Every path the store builds goes through this, so ``../x``, ``/etc/passwd`` or a name
    with a slash can never reach the filesystem. Upper case is refused rather than folded:
    a blob has exactly one name, which keeps ETags and URLs canonical.
    """
    if not isinstance(text, str) or BLOB_NAME.fullmatch(text) is None:
        raise InvalidBlobName(
            f"invalid blob name {text!r}: expected a sha256 of 64 lowercase hex digits"
        )
    return text


class BlobStore:
    """Immutable blobs under ``root``, named by the lowercase hex sha256 of their bytes."""

    def __init__(self, root: Path | str) -> None:
        self.root = Path(root)
        self._blobs = self.root / "blobs"
        self._tmp = self.root / "tmp"

    def __repr__(self) -> str:
        return f"BlobStore({str(self.root)!r})"

    # -- reading ---------------------------------------------------------------------------

    def _blob_path(self, sha: str) -> Path:
        sha = check_sha256(sha)
        return self._blobs / sha[:2] / sha

    def has(self, sha: str) -> bool:
        return self._blob_path(sha).is_file()

    def __contains__(self, sha: object) -> bool:
        return isinstance(sha, str) and BLOB_NAME.fullmatch(sha) is not None and self.has(sha)

    def path(self, sha: str) -> Path:
        """The blob's file (for sendfile); raises :class:`BlobNotFound` when absent."""
        p = self._blob_path(sha)
        if not p.is_file():
            raise BlobNotFound(sha)
        return p

    def size(self, sha: str) -> int:
        try:
            return self._blob_path(sha).stat().st_size
        except FileNotFoundError:
            raise BlobNotFound(sha) from None

    def open(self, sha: str) -> BinaryIO:
        """The blob opened for binary reading (the caller closes it)."""
        try:
            return self._blob_path(sha).open("rb")
        except FileNotFoundError:
            raise BlobNotFound(sha) from None

    def read(self, sha: str, *, verify: bool = False) -> bytes:
        """The blob's bytes; with ``verify``, re-hash them and raise :class:`BlobCorrupt`."""
        try:
            data = self._blob_path(sha).read_bytes()
        except FileNotFoundError:
            raise BlobNotFound(sha) from None
        if verify:
            hasher = BlobHasher(sha)
            hasher.update(data)
            hasher.check()
        return data

    def verify(self, sha: str) -> None:
        """Re-hash the blob in chunks (constant memory); raise :class:`BlobCorrupt` on mismatch."""
        with self.open(sha) as fh:
            verify_file(sha, fh)

    def blobs(self) -> Iterator[str]:
        """Every blob's name, in sorted order; lazily, one shard folder at a time."""
        if not self._blobs.is_dir():
            return
        for shard in sorted(self._blobs.iterdir()):
            if not shard.is_dir() or len(shard.name) != 2:
                continue
            for entry in sorted(shard.iterdir()):
                name = entry.name
                if BLOB_NAME.fullmatch(name) and name.startswith(shard.name) and entry.is_file():
                    yield name

    def __iter__(self) -> Iterator[str]:
        return self.blobs()

    def total_bytes(self) -> int:
        total = 0
        for sha in self.blobs():
            # A concurrent gc may remove a blob between listing and stat.
            with contextlib.suppress(BlobNotFound):
                total += self.size(sha)
        return total

    # -- writing ---------------------------------------------------------------------------

    def put(self, data: bytes) -> str:
        """Store ``data`` and return its sha256; an existing blob is not written again."""
        sha = blob_name(data)
        if self.has(sha):
            return sha
        with self._temporary(f"blob {sha}") as tmp:
            tmp.write(data)
            tmp.commit(self._blob_path(sha))
        return sha

    def put_file(self, path: Path | str) -> str:
        """Stream a file into the store (hashing while copying) and return its sha256."""
        src_path = Path(path)
        try:
            src = src_path.open("rb")
        except OSError as exc:
            raise InputError(f"{src_path}: cannot read: {exc.strerror or exc}") from exc
        with src, self._temporary(f"a copy of {src_path}") as tmp:
            hasher = hashlib.sha256()
            while chunk := _read_source(src, src_path):
                hasher.update(chunk)
                tmp.write(chunk)
            sha = hasher.hexdigest()
            if self.has(sha):
                tmp.discard()
            else:
                tmp.commit(self._blob_path(sha))
        return sha

    def remove(self, sha: str) -> None:
        """Delete a blob (for gc). Atomic: readers that already opened it keep their bytes.

        Shard folders are kept: removing one could race with a writer about to rename
        into it. The caller (gc) makes sure no catalog still references ``sha``.
        """
        p = self._blob_path(sha)
        try:
            p.unlink()
        except FileNotFoundError:
            raise BlobNotFound(sha) from None
        except OSError as exc:
            raise StoreWriteError.from_os_error(self.root, f"removal of blob {sha}", exc) from exc
        _fsync_dir(p.parent)

    def sweep_temporaries(self, *, max_age_s: float = STALE_TEMPORARY_S) -> int:
        """Remove temporaries older than ``max_age_s`` (left by killed writers); count them.

        Age is the modification time, which every write refreshes, so only a writer that
        has been silent for ``max_age_s`` can lose its temporary (its put then fails cleanly).
        """
        if not self._tmp.is_dir():
            return 0
        cutoff = time.time() - max_age_s
        removed = 0
        for entry in self._tmp.iterdir():
            try:
                if entry.is_file() and entry.stat().st_mtime < cutoff:
                    entry.unlink()
                    removed += 1
            except FileNotFoundError:  # its writer finished, or another sweeper got it
                continue
        return removed

    @contextlib.contextmanager
    def _temporary(self, what: str) -> Iterator[_Temporary]:
        """A fresh temporary in ``tmp/``; any failure removes it and leaves the store unchanged.

        An ``OSError`` in the body becomes :class:`StoreWriteError`; other exceptions (a
        source file that cannot be read, Ctrl-C) propagate unchanged after the cleanup.
        """
        try:
            self._tmp.mkdir(parents=True, exist_ok=True)
            fd, name = tempfile.mkstemp(dir=self._tmp, prefix="put-", suffix=".tmp")
        except OSError as exc:
            raise StoreWriteError.from_os_error(self.root, what, exc) from exc
        tmp = _Temporary(fd, Path(name))
        try:
            yield tmp
        except OSError as exc:
            tmp.discard()
            raise StoreWriteError.from_os_error(self.root, what, exc) from exc
        except BaseException:
            tmp.discard()
            raise


class _Temporary:
    """One temporary file being filled; it becomes a blob on commit, or vanishes."""

    def __init__(self, fd: int, path: Path) -> None:
        self._fd: int | None = fd
        self.path = path

    def write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            view = view[os.write(self._require_fd(), view) :]

    def commit(self, final: Path) -> None:
        """Make the temporary the blob at ``final``: durable first, visible second."""
        fd = self._require_fd()
        os.fsync(fd)
        # Read-only before it becomes visible, so no reader ever sees a writable blob.
        os.fchmod(fd, _BLOB_MODE)
        self._close()
        if not final.parent.is_dir():
            final.parent.mkdir(parents=True, exist_ok=True)
            _fsync_dir(final.parent.parent)
        # POSIX rename is atomic; a concurrent writer of the same blob renames identical
        # bytes onto the same name, so whichever rename lands last, the blob is whole.
        os.replace(self.path, final)
        _fsync_dir(final.parent)

    def discard(self) -> None:
        """Close and delete the temporary; safe to call twice or after a failed commit."""
        with contextlib.suppress(OSError):
            self._close()
        # A temporary that cannot be removed is harmless: names in tmp/ are never read, and
        # sweep_temporaries() collects it later.
        with contextlib.suppress(OSError):
            self.path.unlink()

    def _require_fd(self) -> int:
        if self._fd is None:
            raise ValueError(f"{self.path}: temporary already closed")
        return self._fd

    def _close(self) -> None:
        # Forget the descriptor before closing: its number may be reused by another thread
        # at once, and closing it a second time would close someone else's file.
        fd, self._fd = self._fd, None
        if fd is not None:
            os.close(fd)


def _read_source(src: BinaryIO, path: Path) -> bytes:
    # Reading the source is the caller's problem, not the store's: an InputError, not a 507.
    try:
        return src.read(CHUNK_BYTES)
    except OSError as exc:
        raise InputError(f"{path}: cannot read: {exc.strerror or exc}") from exc
