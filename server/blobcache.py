"""An edge's blob cache: a ``diskcache.Cache`` of verified blobs, bounded in bytes,
least recently used out first (docs/serving.md § The edge cache).

Every value is a file (``disk_min_file_size=0``, docs/facts.md § diskcache), so a hit is
answered with ``sendfile`` from diskcache's own file. Only verified bytes enter it (a fill
hashes them as they arrive, :mod:`nerfhub.server.fills`), and a file is trusted only while
it is known to match its name: it is hashed the first time it is served after each start
and again whenever its ``stat`` signature (size, inode, mtime, ctime) changes; a file that
no longer matches is dropped (``corrupt_detected``) and the caller fetches it again.

Every method but :meth:`BlobCache.cached` blocks (diskcache, file reads): run them off the
event loop (docs/conventions.md § Never block the event loop).
"""

from __future__ import annotations

import asyncio
import logging
import os
import time
from collections.abc import Iterable
from pathlib import Path

import diskcache

from nerfhub.cache.store import check_sha256
from nerfhub.server.metrics import Metrics
from nerfhub.server.origin import BlobFile, Signature, blob_file, read_verified, signature

log = logging.getLogger("nerfhub.server.edge")

#: a hit answered from the in-memory index refreshes the blob's LRU position this often
TOUCH_INTERVAL_S = 1.0


class BlobCache:
    """The verified blobs in ``folder``, at most ``size_limit`` bytes of them.

    ``counts`` is the edge's counter table (``hits``, ``corrupt_detected``)."""

    def __init__(
        self, folder: Path, *, size_limit: int, metrics: Metrics, counts: dict[str, int]
    ) -> None:
        self.size_limit = size_limit
        self.metrics = metrics
        self.counts = counts
        self.disk = diskcache.Cache(
            str(folder),
            size_limit=size_limit,
            eviction_policy="least-recently-used",
            disk_min_file_size=0,
            # diskcache's own cull drops up to cull_limit LRU rows at once, which can empty a
            # small cache and take the entry just set with it; ``evict`` does it one by one
            cull_limit=0,
        )
        # sha -> (blob, stat signature, last LRU touch) of cache files verified since start;
        # small blobs carry their verified bytes, so a hit on one reads no file
        self.verified: dict[str, tuple[BlobFile, Signature, float]] = {}

    def lookup(self, sha: str) -> BlobFile | None:
        """The verified cache file of ``sha``, or None (a miss; a tampered file is dropped)."""
        known = self.verified.get(sha)
        if known is not None:
            blob, sig, touched = known
            path = blob.path
            try:
                st = path.stat()
            except FileNotFoundError:
                st = None  # evicted since
            if st is not None and signature(st) == sig:
                now = time.monotonic()
                if now - touched > TOUCH_INTERVAL_S:
                    # diskcache moves an entry up the LRU order on ``get``; hits answered
                    # from this index do that at most once a second per blob
                    self.verified[sha] = (blob, sig, now)
                    touch = self.disk.get(sha, default=None, read=True, retry=True)
                    if touch is None:  # evicted between the stat and now
                        self.verified.pop(sha, None)
                        return None
                    touch.close()
                return blob
            self.verified.pop(sha, None)
        try:
            handle = self.disk.get(sha, default=None, read=True, retry=True)
        except (OSError, diskcache.Timeout):
            return None
        if handle is None:
            return None
        with handle:
            path = Path(handle.name)
            st = os.fstat(handle.fileno())
        checked, _ = read_verified(sha, path)
        if checked is None:
            self.counts["corrupt_detected"] += 1
            log.error("cached blob %s does not match its sha256; dropped, fetching again", sha)
            self.disk.delete(sha, retry=True)
            return None
        self.verified[sha] = (checked, signature(st), time.monotonic())
        return checked

    async def cached(self, sha256: str) -> BlobFile | None:
        """:meth:`lookup` off the event loop, counted as a hit when it finds the blob."""
        sha = check_sha256(sha256)
        loop = asyncio.get_running_loop()
        hit = await loop.run_in_executor(None, self.lookup, sha)
        if hit is not None:
            self.counts["hits"] += 1
            self.metrics.inc("nerfhub_cache_hits_total")
        return hit

    def keep(self, sha: str, partial: Path, size: int) -> BlobFile:
        """The verified file ``partial`` (``size`` bytes named ``sha``) into the cache, then
        LRU eviction down to the limit; the blob as a hit will serve it."""
        with open(partial, "rb") as fh:
            self.disk.set(sha, fh, read=True, retry=True)
        self.evict(keep=sha)
        handle = self.disk.get(sha, default=None, read=True, retry=True)
        if handle is None:  # culled at once (the cache is tiny); the partial still has it
            return BlobFile(sha, partial, size)
        with handle:
            path = Path(handle.name)
            st = os.fstat(handle.fileno())
        # the bytes were hashed as they arrived; this only reads what a hit needs
        blob = blob_file(sha, path)
        self.verified[sha] = (blob, signature(st), time.monotonic())
        return blob

    def evict(self, keep: str) -> None:
        """Least recently used entries out, one at a time, until the volume fits the limit
        (never ``keep``, the entry just set)."""
        while self.disk.volume() > self.size_limit:
            rows = self.disk._sql(
                "SELECT key FROM Cache WHERE key != ? ORDER BY access_time LIMIT 1", (keep,)
            ).fetchall()
            if not rows:
                return
            self.disk.delete(rows[0][0], retry=True)
            self.verified.pop(str(rows[0][0]), None)

    def sizes(self) -> dict[str, int]:
        """Each cached blob's size in bytes, leaving the LRU order alone."""
        # diskcache keeps each entry's size in its SQLite table and has no public reader
        # that leaves the LRU order alone (``get`` touches it); read the column directly.
        rows = self.disk._sql("SELECT key, size FROM Cache").fetchall()
        return {str(k): int(s) for k, s in rows}

    def drop(self, keys: Iterable[str] | None) -> tuple[int, int]:
        """``keys`` (every blob when None) out of the cache: how many were held, and their bytes."""
        sizes = self.sizes()
        chosen = list(sizes) if keys is None else [k for k in keys if k in sizes]
        for k in chosen:
            self.disk.delete(k, retry=True)
            self.verified.pop(k, None)
        return len(chosen), sum(sizes[k] for k in chosen)

    def close(self) -> None:
        self.disk.close()
