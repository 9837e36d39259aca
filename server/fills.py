"""An edge's fills: blobs copied from the origin into the :class:`BlobCache`, one origin
fetch per blob, verified before anything is kept (docs/serving.md § The edge cache).

* **Coalesced**: the first miss of a blob starts a :class:`Fill`; later misses join it.
* **Verified**: a fill streams the origin's body into a private partial file while hashing
  it; only when the byte count and the sha256 match the blob's name does it enter the
  cache. Nothing unverified is served from, or kept in, the cache.
* **Streamed while it runs**: a reader (:meth:`Fills.stream`) follows the partial file as
  it grows, all but its last byte until the sha256 matched, so a client holding every byte
  of ``Content-Length`` holds the verified blob. If the fill fails (the origin went away,
  or sent other bytes) the reader gets the error, and nothing is kept.
* **Misses remembered**: an origin 404 is remembered for :data:`NEGATIVE_TTL_S` seconds,
  so a hostile run of misses costs one origin fetch each.
"""

from __future__ import annotations

import asyncio
import logging
import os
import secrets
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import aiohttp

from nerfhub.cache.store import BlobNotFound, check_sha256
from nerfhub.cache.verify import BlobHasher
from nerfhub.server.blobcache import BlobCache
from nerfhub.server.metrics import Metrics
from nerfhub.server.origin import BlobFile
from nerfhub.server.upstream import OriginMismatch, OriginUnavailable, Upstream

log = logging.getLogger("nerfhub.server.edge")

#: bytes per read from the origin and per chunk streamed to a client during a fill
CHUNK = 1 << 18
#: seconds an origin 404 for a blob is remembered (hostile misses cost one fetch each)
NEGATIVE_TTL_S = 5.0
NEGATIVE_MAX = 10_000


@dataclass(eq=False)
class Fill:
    """One blob being copied from the origin into the cache (shared by coalesced misses)."""

    sha256: str
    partial: Path
    #: the origin's Content-Length, once its headers arrived
    size: int = -1
    #: bytes written to ``partial`` so far
    written: int = 0
    #: the whole body arrived and its sha256 matched
    verified: bool = False
    #: set when the origin answered 200 and ``partial`` exists (or the fill failed first)
    ready: asyncio.Event = field(default_factory=asyncio.Event)
    #: the fill's end: None while running, then the cached BlobFile or the error
    result: BlobFile | BaseException | None = None
    progress: asyncio.Condition = field(default_factory=asyncio.Condition)
    #: streaming readers holding ``partial`` open (it is removed when the last one leaves)
    readers: int = 0
    waiters: int = 0

    @property
    def failed(self) -> BaseException | None:
        return self.result if isinstance(self.result, BaseException) else None

    async def _notify(self) -> None:
        async with self.progress:
            self.progress.notify_all()

    @property
    def releasable(self) -> int:
        """How many bytes a streaming reader may send: all of them once the sha256 matched,
        else all but the last, so that a client holding every byte of ``Content-Length``
        always holds the verified blob."""
        if self.verified or self.result is not None:
            return self.written
        return max(0, min(self.written, self.size - 1))

    async def wait_past(self, pos: int) -> None:
        """Until more than ``pos`` bytes are releasable, or the fill ended."""
        async with self.progress:
            await self.progress.wait_for(lambda: self.releasable > pos or self.result is not None)


def _write_chunk(fh: IO[bytes], hasher: BlobHasher, chunk: bytes) -> None:
    hasher.update(chunk)
    fh.write(chunk)
    fh.flush()  # readers pread the partial file up to ``written``


class Fills:
    """The fills from ``upstream`` into ``cache``, their partial files in ``partials``.

    ``counts`` is the edge's counter table (``misses``, ``coalesced``, ``origin_fetches``,
    ``origin_errors``)."""

    def __init__(
        self,
        upstream: Upstream,
        cache: BlobCache,
        partials: Path,
        *,
        metrics: Metrics,
        counts: dict[str, int],
    ) -> None:
        self.upstream = upstream
        self.cache = cache
        self.partials = partials
        self.metrics = metrics
        self.counts = counts
        #: sha256 -> its fill, while it runs
        self.running: dict[str, Fill] = {}
        #: sha256 -> when the origin last answered 404 for it
        self.missing: dict[str, float] = {}

    def _join(self, sha: str) -> Fill | None:
        """The running fill of ``sha``, a new one, or None if it was kept meanwhile."""
        fill = self.running.get(sha)
        if fill is not None:
            self.counts["coalesced"] += 1
            return fill
        if sha in self.cache.verified:  # a fill ended while the caller looked in the cache
            return None
        seen = self.missing.get(sha)
        if seen is not None and time.monotonic() - seen < NEGATIVE_TTL_S:
            raise BlobNotFound(sha)
        self.counts["misses"] += 1
        self.metrics.inc("nerfhub_cache_misses_total")
        partial = self.partials / f"{sha}.{secrets.token_hex(4)}.part"
        fill = Fill(sha, partial)
        self.running[sha] = fill
        self.upstream.spawn(self._run(fill), name=f"fill {sha[:12]}")
        return fill

    async def _run(self, fill: Fill) -> None:
        loop = asyncio.get_running_loop()
        up = self.upstream
        fh: IO[bytes] | None = None
        try:
            self.counts["origin_fetches"] += 1
            self.metrics.inc("nerfhub_origin_fetches_total")
            try:
                # identity: the blob's own bytes, hashed and counted against its size
                # (a gzip'd JSON blob would come back decoded and longer than its length)
                async with up.session.get(
                    f"{up.url}/assets/{fill.sha256}",
                    headers={**up.headers(), "Accept-Encoding": "identity"},
                ) as r:
                    if r.status == 404:
                        self._remember_missing(fill.sha256)
                        raise BlobNotFound(fill.sha256)
                    if r.status != 200:
                        raise OriginUnavailable(
                            f"origin answered {r.status} to GET /assets/{fill.sha256}"
                        )
                    size = r.content_length
                    if size is None:
                        raise OriginMismatch("origin sent a blob without Content-Length")
                    limit = self.cache.size_limit
                    if size > limit // 2:
                        raise OriginUnavailable(
                            f"blob {fill.sha256} ({size} bytes) is larger than half the edge "
                            f"cache ({limit} bytes); raise --cache-size"
                        )
                    fill.size = size
                    fh = await loop.run_in_executor(None, open, fill.partial, "wb")
                    fill.ready.set()
                    hasher = BlobHasher(fill.sha256)
                    async for chunk in r.content.iter_chunked(CHUNK):
                        if fill.written + len(chunk) > size:
                            raise OriginMismatch(f"origin sent more than {size} bytes")
                        await loop.run_in_executor(None, _write_chunk, fh, hasher, chunk)
                        fill.written += len(chunk)
                        await fill._notify()
            except (aiohttp.ClientError, TimeoutError) as exc:
                raise OriginUnavailable(
                    f"origin transfer of {fill.sha256} failed after {fill.written} bytes: {exc}"
                ) from None
            if fill.written != size:
                raise OriginMismatch(f"origin sent {fill.written} of {size} bytes")
            if not hasher.matches:
                raise OriginMismatch(
                    f"origin sent bytes with sha256 {hasher.actual} for blob {fill.sha256}"
                )
            fill.verified = True
            await fill._notify()
            await loop.run_in_executor(None, fh.close)
            fh = None
            blob = await loop.run_in_executor(
                None, self.cache.keep, fill.sha256, fill.partial, fill.written
            )
            fill.result = blob
        except asyncio.CancelledError as exc:
            fill.result = OriginUnavailable("the edge is shutting down")
            raise exc
        except BaseException as exc:  # delivered to every waiter and streaming reader
            fill.result = exc
            if not isinstance(exc, BlobNotFound):
                self.counts["origin_errors"] += 1
                log.warning("fill of %s failed: %s", fill.sha256, exc)
        finally:
            # out of ``running`` before the first await: a waiter woken meanwhile sees the
            # result, and its client's next request must start a new fill, not join this one
            del self.running[fill.sha256]
            if fh is not None:
                await loop.run_in_executor(None, fh.close)
            fill.ready.set()
            await fill._notify()
            if fill.readers == 0:
                await loop.run_in_executor(None, self._drop_partial, fill)

    @staticmethod
    def _drop_partial(fill: Fill) -> None:
        fill.partial.unlink(missing_ok=True)

    def _remember_missing(self, sha: str) -> None:
        if len(self.missing) >= NEGATIVE_MAX:
            self.missing.clear()
        self.missing[sha] = time.monotonic()

    async def fill(self, sha256: str) -> Fill | None:
        """None when ``sha256`` is cached; else the running fill (started if needed), once
        the origin has answered (raises the fill's error if it failed before any byte)."""
        sha = check_sha256(sha256)
        while True:
            if await self.cache.cached(sha) is not None:
                return None
            fill = self._join(sha)
            if fill is not None:
                break
        fill.readers += 1  # hold the partial file for the caller
        try:
            await fill.ready.wait()
        except BaseException:
            self._release(fill)
            raise
        if fill.failed is not None:
            self._release(fill)
            raise fill.failed
        return fill

    def _release(self, fill: Fill) -> None:
        fill.readers -= 1
        if fill.readers == 0 and fill.result is not None:
            self._drop_partial(fill)  # an unlink: cheap enough on the loop

    async def blob(self, sha256: str) -> BlobFile:
        """The blob, complete and verified: from the cache, or after its fill."""
        sha = check_sha256(sha256)
        while True:
            hit = await self.cache.cached(sha)
            if hit is not None:
                return hit
            fill = self._join(sha)
            if fill is not None:
                break
        fill.waiters += 1
        try:
            async with fill.progress:
                await fill.progress.wait_for(lambda: fill.result is not None)
        finally:
            fill.waiters -= 1
        if isinstance(fill.result, BaseException):
            raise fill.result
        assert fill.result is not None
        return fill.result

    async def stream(self, fill: Fill, write: Callable[[bytes], Any]) -> int:
        """Copy ``fill``'s bytes to ``write`` as they arrive; raises if the fill fails."""
        loop = asyncio.get_running_loop()
        fh = await loop.run_in_executor(None, open, fill.partial, "rb")
        pos = 0
        try:
            while True:
                if fill.failed is not None:
                    raise fill.failed
                if pos < fill.releasable:
                    n = min(CHUNK, fill.releasable - pos)
                    chunk = await loop.run_in_executor(None, os.pread, fh.fileno(), n, pos)
                    await write(chunk)
                    pos += len(chunk)
                    continue
                if fill.result is not None:
                    return pos
                await fill.wait_past(pos)
        finally:
            fh.close()
            self._release(fill)
