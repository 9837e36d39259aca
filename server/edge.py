"""Edge mode: catalogs, LUTs and blobs pulled from an origin nerfhub server.

The deployment is docs/deploy.md; the HTTP side is docs/serving.md § The edge cache.

Blobs live in a ``diskcache.Cache`` with a byte limit and least-recently-used eviction;
every value is a file (``disk_min_file_size=0``, docs/facts.md § diskcache), so a hit is
answered with ``sendfile`` from diskcache's own file. What keeps the edge honest:

* **One origin fetch per blob** however many requests miss at once: the first miss starts
  a :class:`Fill`; later misses join it (request coalescing).
* **Nothing unverified is served from, or kept in, the cache**: a fill streams the origin's
  body into a private partial file while hashing it; only when the byte count and the
  sha256 match the blob's name does it enter the cache. A plain ``GET`` that arrives while
  the fill runs is answered at once with a chunked body that follows the partial file; if
  the fill then fails (the origin went away, or sent other bytes), that response is cut
  off (the client sees a truncated chunked body, never a clean end) and nothing is kept.
* **Tampering is detected**: a cached file is hashed the first time it is served after
  each start, and again whenever its ``stat`` signature (size, inode, mtime, ctime)
  changes; a file that no longer matches its name is dropped and fetched again.
* **Catalogs and LUTs are revalidated by ETag** once ``catalog_ttl_s`` has passed; when the
  origin cannot be reached the last good copy is served (stale-if-error), and the last
  catalog of each scene is kept on disk so that a restarted edge can serve it too.

LUT reports are forwarded to the origin, which keeps the one table every edge reads.
"""

from __future__ import annotations

import asyncio
import json
import logging
import os
import secrets
import time
from collections.abc import Callable, Coroutine, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import aiohttp
import diskcache

from nerfhub.atomic import atomic_write_bytes
from nerfhub.cache.catalog import SceneNotFound
from nerfhub.cache.lut import LUTReport, LUTUpdate, SceneLUT, check_device_class, report_json
from nerfhub.cache.schema import (
    CatalogError,
    canonical_bytes,
    catalog_blobs,
    check_scene_name,
    validate_catalog,
)
from nerfhub.cache.store import BlobNotFound, check_sha256
from nerfhub.cache.verify import BlobHasher, blob_name
from nerfhub.errors import InputError, NerfhubError
from nerfhub.server.metrics import Metrics
from nerfhub.server.negotiate import prepare
from nerfhub.server.origin import (
    BlobFile,
    SceneCatalog,
    Signature,
    blob_file,
    read_verified,
    signature,
)
from nerfhub.server.settings import Settings

log = logging.getLogger("nerfhub.server.edge")

#: bytes per read from the origin and per chunk streamed to a client during a fill
CHUNK = 1 << 18
#: seconds an origin 404 for a blob is remembered (hostile misses cost one fetch each)
NEGATIVE_TTL_S = 5.0
NEGATIVE_MAX = 10_000
#: a hit answered from the in-memory index refreshes the blob's LRU position this often
TOUCH_INTERVAL_S = 1.0
#: concurrent origin fetches of one warm command
WARM_CONCURRENCY = 4
#: the header the origin sends with a catalog's generation number
GENERATION_HEADER = "NeRF-Catalog-Generation"


class OriginUnavailable(NerfhubError):  # noqa: N818 (names what happened)
    """The origin could not be reached, or answered with an error, and nothing cached helps."""

    http_status = 502


class OriginMismatch(NerfhubError):  # noqa: N818 (names what happened)
    """The origin sent bytes that are not what their name says (a hash or length mismatch)."""

    http_status = 502


class NotInEdgeMode(NerfhubError):  # noqa: N818 (names what happened)
    http_status = 409


# -- fills --------------------------------------------------------------------------------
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


@dataclass
class _Remote:
    """A catalog or LUT as last fetched from the origin."""

    etag: str | None
    checked: float
    value: Any
    stale: bool = False


def _write_chunk(fh: IO[bytes], hasher: BlobHasher, chunk: bytes) -> None:
    hasher.update(chunk)
    fh.write(chunk)
    fh.flush()  # readers pread the partial file up to ``written``


class EdgeSource:
    """The :class:`~nerfhub.server.origin.Source` of edge mode (module docstring)."""

    def __init__(self, settings: Settings, metrics: Metrics | None = None) -> None:
        assert settings.origin is not None
        assert settings.cache_dir is not None
        self.origin = settings.origin.rstrip("/")
        self.root = settings.cache_dir
        self.ttl = settings.catalog_ttl_s
        self.metrics = metrics or Metrics()
        self.size_limit = settings.cache_size
        self.token = settings.origin_token
        self.root.mkdir(parents=True, exist_ok=True)
        self.partials = self.root / "partial"
        self.saved = self.root / "catalogs"
        for folder in (self.partials, self.saved):
            folder.mkdir(exist_ok=True)
        for leftover in self.partials.iterdir():  # a crash mid-fill leaves these; never served
            leftover.unlink(missing_ok=True)
        self.cache = diskcache.Cache(
            str(self.root / "blobs"),
            size_limit=settings.cache_size,
            eviction_policy="least-recently-used",
            disk_min_file_size=0,
            # diskcache's own cull drops up to cull_limit LRU rows at once, which can empty a
            # small cache and take the entry just set with it; ``_evict`` does it one by one
            cull_limit=0,
        )
        self.session = aiohttp.ClientSession(
            timeout=aiohttp.ClientTimeout(
                total=None, connect=settings.origin_timeout_s, sock_read=settings.origin_timeout_s
            ),
            raise_for_status=False,
            headers={"User-Agent": "nerfhub-edge"},
        )
        self.fills: dict[str, Fill] = {}
        self.tasks: set[asyncio.Task[Any]] = set()
        # sha -> (blob, stat signature, last LRU touch) of cache files verified since start;
        # small blobs carry their verified bytes, so a hit on one reads no file
        self.verified: dict[str, tuple[BlobFile, Signature, float]] = {}
        self.missing: dict[str, float] = {}
        self.catalogs: dict[str, _Remote] = {}
        self.names: _Remote | None = None
        self.luts: dict[str, _Remote] = {}
        self.remote_fetches: dict[str, asyncio.Task[Any]] = {}
        self.counts: dict[str, int] = dict.fromkeys(
            (
                "hits",
                "misses",
                "coalesced",
                "origin_fetches",
                "origin_errors",
                "corrupt_detected",
                "stale_served",
                "evicted_on_read",
            ),
            0,
        )

    # -- catalogs and LUTs -------------------------------------------------------------
    def _headers(self, etag: str | None = None) -> dict[str, str]:
        headers = {}
        if etag:
            headers["If-None-Match"] = etag
        if self.token:
            headers["Authorization"] = f"Bearer {self.token}"
        return headers

    async def _coalesced(self, key: str, make: Callable[[], Coroutine[Any, Any, Any]]) -> Any:
        """One origin request per ``key`` at a time; every caller gets its result. The
        request runs in its own task, so a caller that goes away cancels nothing."""
        task = self.remote_fetches.get(key)
        if task is None:
            task = asyncio.create_task(make(), name=f"origin {key}")
            self.remote_fetches[key] = task
            self.tasks.add(task)
            task.add_done_callback(lambda _: self.remote_fetches.pop(key, None))
            task.add_done_callback(self.tasks.discard)
        return await asyncio.shield(task)

    async def scene_names(self) -> list[str]:
        cached = self.names
        if cached is not None and time.monotonic() - cached.checked < self.ttl:
            names: list[str] = cached.value
            return names
        fetched: list[str] = await self._coalesced("names", self._refresh_names)
        return fetched

    async def _refresh_names(self) -> list[str]:
        try:
            async with self.session.get(f"{self.origin}/catalogs", headers=self._headers()) as r:
                if r.status != 200:
                    raise OriginUnavailable(f"origin answered {r.status} to GET /catalogs")
                doc = await r.json()
            names = sorted(check_scene_name(s["name"]) for s in doc["scenes"])
        except (
            aiohttp.ClientError,
            TimeoutError,
            OriginUnavailable,
            ValueError,
            KeyError,
            TypeError,
        ) as exc:
            self.counts["origin_errors"] += 1
            known = sorted(set(self.catalogs) | set(await self._saved_names()))
            if self.names is not None or known:
                self.counts["stale_served"] += 1
                return sorted(set(known) | set(self.names.value if self.names else ()))
            raise OriginUnavailable(f"origin {self.origin} unreachable: {exc}") from None
        self.names = _Remote(etag=None, checked=time.monotonic(), value=names)
        return names

    async def _saved_names(self) -> list[str]:
        loop = asyncio.get_running_loop()

        def names() -> list[str]:
            return sorted(p.stem for p in self.saved.glob("*.json"))

        return await loop.run_in_executor(None, names)

    async def catalog(self, name: str) -> SceneCatalog:
        name = check_scene_name(name)
        cached = self.catalogs.get(name)
        if cached is not None and time.monotonic() - cached.checked < self.ttl:
            value: SceneCatalog = cached.value
            return value
        result: SceneCatalog = await self._coalesced(
            f"catalog:{name}", lambda: self._refresh_catalog(name)
        )
        return result

    async def _refresh_catalog(self, name: str) -> SceneCatalog:
        cached = self.catalogs.get(name)
        if cached is None:
            cached = await self._load_saved(name)
        url = f"{self.origin}/catalogs/{name}"
        try:
            async with self.session.get(
                url, headers=self._headers(cached.etag if cached else None)
            ) as r:
                if r.status == 304 and cached is not None:
                    cached.checked, cached.stale = time.monotonic(), False
                    self.catalogs[name] = cached
                    value: SceneCatalog = cached.value
                    return value
                if r.status == 404:
                    self.catalogs.pop(name, None)
                    await self._forget_saved(name)
                    raise SceneNotFound(name, sorted(self.catalogs))
                if r.status != 200:
                    raise OriginUnavailable(f"origin answered {r.status} to GET /catalogs/{name}")
                body = await r.read()
                etag = r.headers.get("ETag", "")
                generation = int(r.headers.get(GENERATION_HEADER, "0") or 0)
        except (aiohttp.ClientError, TimeoutError, OriginUnavailable, ValueError) as exc:
            self.counts["origin_errors"] += 1
            if cached is not None:
                # stale-if-error: the last good catalog, checked again after the ttl
                self.counts["stale_served"] += 1
                self.metrics.inc("nerfhub_stale_catalogs_total", scene=name)
                cached.checked, cached.stale = time.monotonic(), True
                self.catalogs[name] = cached
                stale: SceneCatalog = cached.value
                return stale
            raise OriginUnavailable(
                f"cannot fetch catalog {name!r} from origin {self.origin}: {exc}"
            ) from None
        cat = self._parse_catalog(name, body, etag, generation)
        remote = _Remote(etag=etag, checked=time.monotonic(), value=cat)
        self.catalogs[name] = remote
        await self._save(name, cat)
        return cat

    def _parse_catalog(self, name: str, body: bytes, etag: str, generation: int) -> SceneCatalog:
        sha = blob_name(body)
        if etag.strip('"') != sha:
            raise OriginMismatch(
                f"origin sent catalog {name!r} whose sha256 {sha} differs from its ETag {etag}"
            )
        try:
            doc = validate_catalog(json.loads(body))
        except (ValueError, CatalogError) as exc:
            raise OriginMismatch(f"origin sent an invalid catalog {name!r}: {exc}") from None
        if doc["name"] != name:
            raise OriginMismatch(f"origin sent catalog {doc['name']!r} for {name!r}")
        return SceneCatalog(prepare(doc), sha, generation)

    async def _save(self, name: str, cat: SceneCatalog) -> None:
        payload = json.dumps(
            {"sha256": cat.sha256, "generation": cat.generation, "document": cat.prepared.document}
        ).encode()
        loop = asyncio.get_running_loop()
        await loop.run_in_executor(None, atomic_write_bytes, self.saved / f"{name}.json", payload)

    async def _forget_saved(self, name: str) -> None:
        loop = asyncio.get_running_loop()
        await loop.run_in_executor(None, (self.saved / f"{name}.json").unlink, True)

    async def _load_saved(self, name: str) -> _Remote | None:
        loop = asyncio.get_running_loop()

        def load() -> _Remote | None:
            try:
                raw = json.loads((self.saved / f"{name}.json").read_bytes())
                body = canonical_bytes(raw["document"])
                cat = self._parse_catalog(name, body, raw["sha256"], int(raw["generation"]))
            except FileNotFoundError:
                return None
            except (ValueError, KeyError, TypeError, NerfhubError) as exc:
                log.warning("ignoring the saved catalog of %s: %s", name, exc)
                return None
            return _Remote(etag=f'"{cat.sha256}"', checked=0.0, value=cat)

        return await loop.run_in_executor(None, load)

    async def lut(self, device_class: str | None) -> Mapping[str, Mapping[int, float]] | None:
        if device_class is None:
            return None
        dclass = check_device_class(device_class)
        cached = self.luts.get(dclass)
        if cached is not None and time.monotonic() - cached.checked < self.ttl:
            table: Mapping[str, Mapping[int, float]] | None = cached.value
            return table
        result: Mapping[str, Mapping[int, float]] | None = await self._coalesced(
            f"lut:{dclass}", lambda: self._refresh_lut(dclass)
        )
        return result

    async def _refresh_lut(self, dclass: str) -> Mapping[str, Mapping[int, float]] | None:
        cached = self.luts.get(dclass)
        try:
            async with self.session.get(
                f"{self.origin}/api/lut/{dclass}",
                headers=self._headers(cached.etag if cached is not None else None),
            ) as r:
                if r.status == 304 and cached is not None:
                    cached.checked = time.monotonic()
                    value: Mapping[str, Mapping[int, float]] | None = cached.value
                    return value
                if r.status != 200:
                    raise OriginUnavailable(f"origin answered {r.status} to GET /api/lut/{dclass}")
                doc = await r.json()
                etag = r.headers.get("ETag")
            tables = {
                str(t): {int(w): float(f) for w, f in row.items()}
                for t, row in doc["tables"].items()
            }
        except (aiohttp.ClientError, TimeoutError, OriginUnavailable, ValueError, KeyError) as exc:
            self.counts["origin_errors"] += 1
            if cached is not None:
                self.counts["stale_served"] += 1
                cached.checked = time.monotonic()
                stale: Mapping[str, Mapping[int, float]] | None = cached.value
                return stale
            log.warning("no LUT for %s (origin: %s); negotiating with the seed table", dclass, exc)
            return None
        self.luts[dclass] = _Remote(etag=etag, checked=time.monotonic(), value=tables or None)
        return tables or None

    async def add_report(self, report: LUTReport, client: str | None = None) -> LUTUpdate:
        """Forward ``report`` to the origin, which keeps the table every edge reads."""
        headers = self._headers()
        if client:
            headers["X-Forwarded-For"] = client
        url = f"{self.origin}/api/lut/{report.device_class}"
        try:
            async with self.session.post(url, json=report_json(report), headers=headers) as r:
                doc = await r.json(content_type=None)
                status = r.status
        except (aiohttp.ClientError, TimeoutError, ValueError) as exc:
            raise OriginUnavailable(f"cannot forward the report to {self.origin}: {exc}") from None
        if status == 429:
            raise OriginUnavailable("the origin is rate-limiting this edge's LUT reports")
        if status not in (200, 422) or "accepted" not in doc:
            message = doc.get("error", {}).get("message", f"status {status}")
            err = NerfhubError(f"origin refused the report: {message}")
            err.http_status = status if 400 <= status < 500 else 502
            raise err
        self.luts.pop(report.device_class, None)  # read the new medians next time
        return LUTUpdate(
            accepted=bool(doc["accepted"]),
            reason=str(doc["reason"]),
            table=SceneLUT(
                fps={int(w): float(f) for w, f in doc["table"].items()},
                samples={int(w): int(n) for w, n in doc["samples"].items()},
                reports=int(doc.get("reports", 0)),
                rejected=int(doc.get("rejected", 0)),
                updated=str(doc.get("updated", "")),
            ),
        )

    # -- blobs ---------------------------------------------------------------------------
    def _lookup(self, sha: str) -> BlobFile | None:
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
                    touch = self.cache.get(sha, default=None, read=True, retry=True)
                    if touch is None:  # evicted between the stat and now
                        self.verified.pop(sha, None)
                        return None
                    touch.close()
                return blob
            self.verified.pop(sha, None)
        try:
            handle = self.cache.get(sha, default=None, read=True, retry=True)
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
            self.cache.delete(sha, retry=True)
            return None
        self.verified[sha] = (checked, signature(st), time.monotonic())
        return checked

    async def cached(self, sha256: str) -> BlobFile | None:
        sha = check_sha256(sha256)
        loop = asyncio.get_running_loop()
        hit = await loop.run_in_executor(None, self._lookup, sha)
        if hit is not None:
            self.counts["hits"] += 1
            self.metrics.inc("nerfhub_cache_hits_total")
        return hit

    def _fill(self, sha: str) -> Fill | None:
        """The running fill of ``sha``, a new one, or None if it was kept meanwhile."""
        fill = self.fills.get(sha)
        if fill is not None:
            self.counts["coalesced"] += 1
            return fill
        if sha in self.verified:  # a fill ended while the caller looked in the cache
            return None
        seen = self.missing.get(sha)
        if seen is not None and time.monotonic() - seen < NEGATIVE_TTL_S:
            raise BlobNotFound(sha)
        self.counts["misses"] += 1
        self.metrics.inc("nerfhub_cache_misses_total")
        partial = self.partials / f"{sha}.{secrets.token_hex(4)}.part"
        fill = Fill(sha, partial)
        self.fills[sha] = fill
        task = asyncio.create_task(self._run_fill(fill), name=f"fill {sha[:12]}")
        self.tasks.add(task)
        task.add_done_callback(self.tasks.discard)
        return fill

    async def _run_fill(self, fill: Fill) -> None:
        loop = asyncio.get_running_loop()
        fh: IO[bytes] | None = None
        try:
            self.counts["origin_fetches"] += 1
            self.metrics.inc("nerfhub_origin_fetches_total")
            try:
                # identity: the blob's own bytes, hashed and counted against its size
                # (a gzip'd JSON blob would come back decoded and longer than its length)
                async with self.session.get(
                    f"{self.origin}/assets/{fill.sha256}",
                    headers={**self._headers(), "Accept-Encoding": "identity"},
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
                    if size > self.size_limit // 2:
                        raise OriginUnavailable(
                            f"blob {fill.sha256} ({size} bytes) is larger than half the edge "
                            f"cache ({self.size_limit} bytes); raise --cache-size"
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
            blob = await loop.run_in_executor(None, self._keep, fill)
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
            if fh is not None:
                await loop.run_in_executor(None, fh.close)
            del self.fills[fill.sha256]
            fill.ready.set()
            await fill._notify()
            if fill.readers == 0:
                await loop.run_in_executor(None, self._drop_partial, fill)

    def _evict(self, keep: str) -> None:
        """Least recently used entries out, one at a time, until the volume fits the limit
        (never ``keep``, the entry just set)."""
        while self.cache.volume() > self.size_limit:
            rows = self.cache._sql(
                "SELECT key FROM Cache WHERE key != ? ORDER BY access_time LIMIT 1", (keep,)
            ).fetchall()
            if not rows:
                return
            self.cache.delete(rows[0][0], retry=True)
            self.verified.pop(str(rows[0][0]), None)

    def _keep(self, fill: Fill) -> BlobFile:
        with open(fill.partial, "rb") as fh:
            self.cache.set(fill.sha256, fh, read=True, retry=True)
        self._evict(keep=fill.sha256)
        handle = self.cache.get(fill.sha256, default=None, read=True, retry=True)
        if handle is None:  # culled at once (the cache is tiny); the partial still has it
            return BlobFile(fill.sha256, fill.partial, fill.written)
        with handle:
            path = Path(handle.name)
            st = os.fstat(handle.fileno())
        # the bytes were hashed as they arrived; this only reads what a hit needs
        blob = blob_file(fill.sha256, path)
        self.verified[fill.sha256] = (blob, signature(st), time.monotonic())
        return blob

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
            if await self.cached(sha) is not None:
                return None
            fill = self._fill(sha)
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
            hit = await self.cached(sha)
            if hit is not None:
                return hit
            fill = self._fill(sha)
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

    # -- administration ------------------------------------------------------------------
    def _sizes(self) -> dict[str, int]:
        # diskcache keeps each entry's size in its SQLite table and has no public reader
        # that leaves the LRU order alone (``get`` touches it); read the column directly.
        rows = self.cache._sql("SELECT key, size FROM Cache").fetchall()
        return {str(k): int(s) for k, s in rows}

    async def stats(self) -> dict[str, Any]:
        loop = asyncio.get_running_loop()
        sizes = await loop.run_in_executor(None, self._sizes)
        scenes: dict[str, dict[str, int]] = {}
        for name, remote in sorted(self.catalogs.items()):
            blobs = catalog_blobs(remote.value.prepared.document)
            held = [s for s in blobs if s in sizes]
            scenes[name] = {
                "blobs": len(blobs),
                "entries": len(held),
                "bytes": sum(sizes[s] for s in held),
                "stale": int(remote.stale),
            }
        lookups = self.counts["hits"] + self.counts["misses"]
        return {
            "origin": self.origin,
            "entries": len(sizes),
            "bytes": sum(sizes.values()),
            "size_limit": self.size_limit,
            "hit_ratio": self.counts["hits"] / lookups if lookups else 0.0,
            **self.counts,
            "fills_in_flight": len(self.fills),
            "scenes": scenes,
        }

    async def purge(self, *, scene: str | None = None, blob: str | None = None) -> dict[str, Any]:
        """Drop everything, a scene's blobs (and its catalog), or one blob."""
        loop = asyncio.get_running_loop()
        if blob is not None:
            keys: Iterable[str] | None = [check_sha256(blob)]
        elif scene is not None:
            cat = await self.catalog(scene)
            keys = sorted(catalog_blobs(cat.prepared.document))
            self.catalogs.pop(scene, None)
            await self._forget_saved(scene)
        else:
            keys = None
            self.catalogs.clear()
            self.luts.clear()
            for saved in await loop.run_in_executor(None, lambda: list(self.saved.glob("*.json"))):
                await loop.run_in_executor(None, saved.unlink, True)

        def drop() -> tuple[int, int]:
            sizes = self._sizes()
            chosen = list(sizes) if keys is None else [k for k in keys if k in sizes]
            for k in chosen:
                self.cache.delete(k, retry=True)
                self.verified.pop(k, None)
            return len(chosen), sum(sizes[k] for k in chosen)

        removed, nbytes = await loop.run_in_executor(None, drop)
        self.missing.clear()
        return {"removed": removed, "bytes": nbytes}

    async def warm(self, scene: str) -> dict[str, Any]:
        """Fetch every blob of ``scene``'s catalog (its Pareto variants and the baseline)."""
        cat = await self.catalog(scene)
        blobs = sorted(catalog_blobs(cat.prepared.document))
        before = {s for s in blobs if await self.cached(s) is not None}
        gate = asyncio.Semaphore(WARM_CONCURRENCY)
        errors: list[str] = []

        async def one(sha: str) -> None:
            async with gate:
                try:
                    await self.blob(sha)
                except NerfhubError as exc:
                    errors.append(f"{sha}: {exc}")

        await asyncio.gather(*(one(s) for s in blobs if s not in before))
        if errors:
            raise OriginUnavailable(
                f"warming {scene!r}: {len(errors)} of {len(blobs)} blobs failed; first: {errors[0]}"
            )
        sizes = await asyncio.get_running_loop().run_in_executor(None, self._sizes)
        return {
            "scene": scene,
            "blobs": len(blobs),
            "fetched": len(blobs) - len(before),
            "already_cached": len(before),
            "bytes": sum(sizes.get(s, 0) for s in blobs),
        }

    async def close(self) -> None:
        for task in list(self.tasks):
            task.cancel()
        if self.tasks:
            await asyncio.gather(*self.tasks, return_exceptions=True)
        await self.session.close()
        await asyncio.get_running_loop().run_in_executor(None, self.cache.close)


def check_admin_body(body: object, allowed: tuple[str, ...]) -> dict[str, Any]:
    if not isinstance(body, dict):
        raise InputError("expected a JSON object")
    for key in body:
        if key not in allowed:
            raise InputError(f"unknown key {str(key)[:40]!r} (allowed: {', '.join(allowed)})")
    return body
