"""Origin mode: catalogs, LUTs and blobs straight from the local content-addressed store.

Every call that touches the disk runs in the default executor, never on the event loop
(docs/conventions.md); prepared catalogs are cached per scene and reused until the scene's
ref changes (checked at most every ``ttl`` seconds, with one ``stat``).

Blobs are verified like the edge verifies its cache (:func:`read_verified`, through
:mod:`nerfhub.cache.verify`): a store file is hashed the first time it is served after
each start and whenever its ``stat`` signature (size, inode, mtime, ctime) changes; a file
that no longer hashes to its name is never served (500
:class:`~nerfhub.cache.verify.BlobCorrupt`, logged and counted as ``corrupt_detected`` in
``/admin/cache``) until it is restored. A large blob's signature is checked on every
request (one ``stat`` beside the ``open`` that serves it); a small one is answered from its
verified bytes in memory and its file re-checked at most every :data:`RECHECK_S` seconds,
only to report a change.
"""

from __future__ import annotations

import asyncio
import logging
import os
import time
from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from nerfhub.cache.catalog import Catalogs
from nerfhub.cache.lut import LUTReport, LUTStore, LUTUpdate
from nerfhub.cache.schema import MEDIA_TYPES, check_scene_name
from nerfhub.cache.store import BlobNotFound, BlobStore, check_sha256
from nerfhub.cache.verify import BlobCorrupt, BlobHasher, chunks
from nerfhub.server.negotiate import PreparedCatalog, prepare

log = logging.getLogger("nerfhub.server.origin")

#: a stat signature: size, inode, mtime and ctime (ns); a change of the bytes changes the ctime
Signature = tuple[int, int, int, int]


@dataclass(frozen=True)
class SceneCatalog:
    """A scene's current catalog, indexed for negotiation."""

    prepared: PreparedCatalog
    sha256: str
    generation: int


@dataclass(frozen=True)
class BlobFile:
    """A complete, verified blob on local disk, ready for sendfile."""

    sha256: str
    path: Path
    size: int
    #: sniffed from the first bytes ("" = not known yet: the server sniffs on open)
    media_type: str = ""
    #: the whole blob in memory, for small blobs (answered without touching the disk)
    data: bytes | None = None
    #: the file's stat signature when its bytes were verified (origin; None: not tracked)
    signature: Signature | None = None


#: blobs up to this size are kept in memory by the origin (MLPs, small textures): a request
#: for one then costs no disk I/O at all (the 2 KiB benchmark path)
SMALL_BLOB = 64 * 1024
#: the origin's in-memory index: entries, and bytes of small blobs held
INDEX_ENTRIES = 65_536
INDEX_BYTES = 64 * 1024 * 1024

# each role's file signature: PNG spec §5.2, Draco's header magic, a JSON object
_MAGIC = (
    (b"\x89PNG\r\n\x1a\n", MEDIA_TYPES["feat0"]),
    (b"DRACO", MEDIA_TYPES["geometry"]),
    (b"{", MEDIA_TYPES["mlp"]),
)


def sniff_media_type(head: bytes) -> str:
    """The media type of a blob from its first bytes (blobs carry no metadata)."""
    for magic, media in _MAGIC:
        if head.startswith(magic):
            return media
    return "application/octet-stream"


def blob_file(sha: str, path: Path, small: int = SMALL_BLOB) -> BlobFile:
    """``path``'s size, media type and, when at most ``small`` bytes, its bytes (blocking:
    run off-loop)."""
    with open(path, "rb") as fh:
        size = os.fstat(fh.fileno()).st_size
        if size <= small:
            data = fh.read()
            return BlobFile(sha, path, len(data), sniff_media_type(data[:8]), data)
        return BlobFile(sha, path, size, sniff_media_type(fh.read(8)))


#: seconds between two checks of a small blob's file (its bytes are served from memory)
RECHECK_S = 1.0


def signature(st: os.stat_result) -> Signature:
    return (st.st_size, st.st_ino, st.st_mtime_ns, st.st_ctime_ns)


def read_verified(
    sha: str, path: Path, small: int = SMALL_BLOB
) -> tuple[BlobFile | None, Signature]:
    """``path`` as :func:`blob_file` gives it, hashed in the same pass (blocking: run
    off-loop): the blob with its stat signature, or None with the signature when the bytes
    do not hash to ``sha``. The origin and the edge verify their files through this."""
    with open(path, "rb") as fh:
        sig = signature(os.fstat(fh.fileno()))
        hasher = BlobHasher(sha)
        head = b""
        kept: list[bytes] | None = [] if sig[0] <= small else None
        for chunk in chunks(fh):
            hasher.update(chunk)
            if not head:
                head = chunk[:8]
            if kept is not None:
                kept.append(chunk)
    if not hasher.matches:
        return None, sig
    data = b"".join(kept) if kept is not None else None
    size = len(data) if data is not None else sig[0]
    return BlobFile(sha, path, size, sniff_media_type(head), data, sig), sig


def _stat_signature(path: Path) -> Signature:
    return signature(os.stat(path))


class BlobIndex:
    """What the origin learned of its immutable blobs: an LRU of :class:`BlobFile`, small
    ones with their bytes. A content-addressed blob never changes, so an entry stays true
    until the blob is removed (``forget``, called when its file has gone)."""

    def __init__(self, entries: int = INDEX_ENTRIES, budget: int = INDEX_BYTES) -> None:
        self.entries = entries
        self.budget = budget
        self.held = 0
        self._lru: OrderedDict[str, BlobFile] = OrderedDict()
        #: sha -> when the entry's file was last found unchanged (time.monotonic())
        self.checked: dict[str, float] = {}

    def get(self, sha: str) -> BlobFile | None:
        blob = self._lru.get(sha)
        if blob is not None:
            self._lru.move_to_end(sha)
        return blob

    def put(self, blob: BlobFile) -> None:
        self.forget(blob.sha256)
        self._lru[blob.sha256] = blob
        self.checked[blob.sha256] = time.monotonic()
        self.held += len(blob.data or b"")
        while len(self._lru) > self.entries or self.held > self.budget:
            _, old = self._lru.popitem(last=False)
            self.checked.pop(old.sha256, None)
            self.held -= len(old.data or b"")

    def forget(self, sha: str) -> None:
        old = self._lru.pop(sha, None)
        self.checked.pop(sha, None)
        if old is not None:
            self.held -= len(old.data or b"")


class Source(Protocol):
    """Where the server's scenes come from: the local store, or an origin (edge mode)."""

    async def scene_names(self) -> list[str]: ...

    async def catalog(self, name: str) -> SceneCatalog: ...

    async def blob(self, sha256: str) -> BlobFile: ...

    def forget(self, sha256: str) -> None:
        """Drop what is known of a blob whose file went away between lookup and read."""

    async def lut(self, device_class: str | None) -> Mapping[str, Mapping[int, float]] | None: ...

    async def add_report(self, report: LUTReport, client: str | None = None) -> LUTUpdate: ...

    async def close(self) -> None: ...


class OriginSource:
    def __init__(self, store: Path, *, ttl: float = 2.0, small_blob: int = SMALL_BLOB) -> None:
        self.store = BlobStore(store)
        self.catalogs = Catalogs(self.store)
        self.luts = LUTStore(store)
        self.ttl = ttl
        self.index = BlobIndex()
        self.small_blob = small_blob
        # sha -> the signature of a store file found corrupt (refused without rehashing
        # until the file changes)
        self.corrupt: dict[str, Signature] = {}
        self.counts = {"blobs_verified": 0, "corrupt_detected": 0}
        # device class -> (checked at, table)
        self._luts: dict[str, tuple[float, dict[str, dict[int, float]]]] = {}
        # name -> (ref stat key, checked at, catalog)
        self._cache: dict[str, tuple[tuple[int, int], float, SceneCatalog]] = {}

    async def scene_names(self) -> list[str]:
        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(None, self.catalogs.names)

    def _ref_key(self, name: str) -> tuple[int, int] | None:
        try:
            st = os.stat(self.catalogs.root / f"{name}.json")
        except FileNotFoundError:
            return None
        return (st.st_mtime_ns, st.st_size)

    def _load(self, name: str) -> SceneCatalog:
        entry = self.catalogs.get(name)  # SceneNotFound (404) when unpublished
        return SceneCatalog(prepare(entry.document), entry.sha256, entry.generation)

    async def catalog(self, name: str) -> SceneCatalog:
        name = check_scene_name(name)
        now = time.monotonic()
        cached = self._cache.get(name)
        if cached is not None and now - cached[1] < self.ttl:
            return cached[2]
        loop = asyncio.get_running_loop()
        key = await loop.run_in_executor(None, self._ref_key, name)
        if cached is not None and key == cached[0]:
            self._cache[name] = (cached[0], now, cached[2])
            return cached[2]
        cat = await loop.run_in_executor(None, self._load, name)
        if key is not None:
            self._cache[name] = (key, now, cat)
        return cat

    def _verify(self, sha: str) -> BlobFile:
        """The store file of ``sha``, hashed (blocking: run off-loop)."""
        path = self.store.path(sha)  # BlobNotFound (404)
        bad = self.corrupt.get(sha)
        if bad is not None and _stat_signature(path) == bad:
            raise BlobCorrupt(sha)
        blob, sig = read_verified(sha, path, self.small_blob)
        if blob is None:
            if bad is None:
                self.counts["corrupt_detected"] += 1
                log.error("store blob %s does not match its sha256 (%s); not served", sha, path)
            self.corrupt[sha] = sig
            raise BlobCorrupt(sha)
        self.corrupt.pop(sha, None)
        self.counts["blobs_verified"] += 1
        return blob

    async def blob(self, sha256: str) -> BlobFile:
        sha = check_sha256(sha256)
        known = self.index.get(sha)
        loop = asyncio.get_running_loop()
        if known is not None:
            # small blobs go out from their verified bytes: their file is looked at only
            # now and then; a large one is sent from the file, so it is checked each time
            if known.data is not None and time.monotonic() - self.index.checked[sha] < RECHECK_S:
                return known
            try:
                sig = await loop.run_in_executor(None, _stat_signature, known.path)
            except FileNotFoundError:
                sig = None
            if sig is not None and sig == known.signature:
                self.index.checked[sha] = time.monotonic()
                return known
            self.index.forget(sha)
        try:
            blob = await loop.run_in_executor(None, self._verify, sha)
        except FileNotFoundError:
            raise BlobNotFound(sha) from None
        self.index.put(blob)
        return blob

    async def stats(self) -> dict[str, object]:
        """What ``/admin/cache`` and ``/metrics`` report of an origin's blobs."""
        return {
            **self.counts,
            "indexed": len(self.index.checked),
            "corrupt": sorted(self.corrupt)[:20],
        }

    def forget(self, sha256: str) -> None:
        """Drop what the index knows of a blob whose file has gone (a store sweep)."""
        self.index.forget(sha256)

    async def lut(self, device_class: str | None) -> Mapping[str, Mapping[int, float]] | None:
        if device_class is None:
            return None
        now = time.monotonic()
        cached = self._luts.get(device_class)
        if cached is not None and now - cached[0] < self.ttl:
            return cached[1] or None
        loop = asyncio.get_running_loop()
        table = await loop.run_in_executor(None, self.luts.table, device_class)
        if len(self._luts) > 4096:
            self._luts.clear()
        self._luts[device_class] = (now, table)
        return table or None

    async def add_report(self, report: LUTReport, client: str | None = None) -> LUTUpdate:
        loop = asyncio.get_running_loop()
        update = await loop.run_in_executor(None, self.luts.add, report)
        self._luts.pop(report.device_class, None)  # the next manifest sees the new medians
        return update

    async def close(self) -> None:
        return None
