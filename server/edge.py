"""Edge mode: catalogs, LUTs and blobs pulled from an origin nerfhub server.

The deployment is docs/deploy.md; the HTTP side is docs/serving.md § The edge cache.
:class:`EdgeSource` is the :class:`~nerfhub.server.origin.Source` of edge mode; it lays out
the cache folder and puts together the pieces that keep the edge honest:

* :mod:`~nerfhub.server.upstream`: the link to the origin (one session; every origin
  request in a task of its own, so a client that goes away cancels nothing);
* :mod:`~nerfhub.server.mirror`: scene names, catalogs and LUTs, revalidated by ETag once
  ``catalog_ttl_s`` has passed, served stale when the origin cannot be reached (the last
  catalog of each scene kept on disk for a restarted edge); LUT reports forwarded to the
  origin, which keeps the one table every edge reads;
* :mod:`~nerfhub.server.fills`: one origin fetch per blob however many requests miss at
  once, nothing kept or served whole before its sha256 matched, streamed while it runs;
* :mod:`~nerfhub.server.blobcache`: the diskcache of verified blobs, bounded in bytes, least
  recently used out first, a tampered file detected and fetched again.

It also answers the edge's administration (``/admin/cache``: stats, purge, warm).
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Iterable, Mapping
from typing import Any

from nerfhub.cache.lut import LUTReport, LUTUpdate
from nerfhub.cache.schema import catalog_blobs
from nerfhub.cache.store import check_sha256
from nerfhub.errors import InputError, NerfhubError
from nerfhub.server.blobcache import BlobCache
from nerfhub.server.fills import Fill, Fills
from nerfhub.server.metrics import Metrics
from nerfhub.server.mirror import Mirror
from nerfhub.server.origin import BlobFile, SceneCatalog
from nerfhub.server.settings import Settings
from nerfhub.server.upstream import OriginUnavailable, Upstream

#: concurrent origin fetches of one warm command
WARM_CONCURRENCY = 4
#: the edge's counters, in the order ``/admin/cache`` lists them
COUNTERS = (
    "hits",
    "misses",
    "coalesced",
    "origin_fetches",
    "origin_errors",
    "corrupt_detected",
    "stale_served",
    "evicted_on_read",
)


class NotInEdgeMode(NerfhubError):  # noqa: N818 (names what happened)
    http_status = 409


class EdgeSource:
    """The :class:`~nerfhub.server.origin.Source` of edge mode (module docstring)."""

    def __init__(self, settings: Settings, metrics: Metrics | None = None) -> None:
        assert settings.origin is not None
        assert settings.cache_dir is not None
        self.root = settings.cache_dir
        self.metrics = metrics or Metrics()
        self.counts: dict[str, int] = dict.fromkeys(COUNTERS, 0)
        # the cache folder: docs/serving.md § The edge cache
        self.root.mkdir(parents=True, exist_ok=True)
        partials = self.root / "partial"
        saved = self.root / "catalogs"
        for folder in (partials, saved):
            folder.mkdir(exist_ok=True)
        for leftover in partials.iterdir():  # a crash mid-fill leaves these; never served
            leftover.unlink(missing_ok=True)
        self.cache = BlobCache(
            self.root / "blobs",
            size_limit=settings.cache_size,
            metrics=self.metrics,
            counts=self.counts,
        )
        self.upstream = Upstream(
            settings.origin, token=settings.origin_token, timeout_s=settings.origin_timeout_s
        )
        self.mirror = Mirror(
            self.upstream,
            saved,
            ttl=settings.catalog_ttl_s,
            metrics=self.metrics,
            counts=self.counts,
        )
        self.fills = Fills(
            self.upstream, self.cache, partials, metrics=self.metrics, counts=self.counts
        )

    # -- the Source protocol -----------------------------------------------------------
    async def scene_names(self) -> list[str]:
        return await self.mirror.scene_names()

    async def catalog(self, name: str) -> SceneCatalog:
        return await self.mirror.catalog(name)

    async def lut(self, device_class: str | None) -> Mapping[str, Mapping[int, float]] | None:
        return await self.mirror.lut(device_class)

    async def add_report(self, report: LUTReport, client: str | None = None) -> LUTUpdate:
        """Forward ``report`` to the origin, which keeps the table every edge reads."""
        return await self.mirror.add_report(report, client)

    async def blob(self, sha256: str) -> BlobFile:
        """The blob, complete and verified: from the cache, or after its fill."""
        return await self.fills.blob(sha256)

    def forget(self, sha256: str) -> None:
        """The cache file of ``sha256`` went away between the lookup and the read (an LRU
        eviction): drop what was verified of it, so the next lookup fills it again."""
        self.counts["evicted_on_read"] += 1
        self.cache.verified.pop(sha256, None)

    async def fill(self, sha256: str) -> Fill | None:
        """None when ``sha256`` is cached; else its running fill (:meth:`Fills.fill`)."""
        return await self.fills.fill(sha256)

    async def stream(self, fill: Fill, write: Callable[[bytes], Any]) -> int:
        """Copy ``fill``'s bytes to ``write`` as they arrive; raises if the fill fails."""
        return await self.fills.stream(fill, write)

    # -- administration ------------------------------------------------------------------
    async def stats(self) -> dict[str, Any]:
        loop = asyncio.get_running_loop()
        sizes = await loop.run_in_executor(None, self.cache.sizes)
        scenes: dict[str, dict[str, int]] = {}
        for name, remote in sorted(self.mirror.catalogs.items()):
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
            "origin": self.upstream.url,
            "entries": len(sizes),
            "bytes": sum(sizes.values()),
            "size_limit": self.cache.size_limit,
            "hit_ratio": self.counts["hits"] / lookups if lookups else 0.0,
            **self.counts,
            "fills_in_flight": len(self.fills.running),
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
            await self.mirror.forget(scene)
        else:
            keys = None
            await self.mirror.clear()
        removed, nbytes = await loop.run_in_executor(None, self.cache.drop, keys)
        self.fills.missing.clear()
        return {"removed": removed, "bytes": nbytes}

    async def warm(self, scene: str) -> dict[str, Any]:
        """Fetch every blob of ``scene``'s catalog (its Pareto variants and the baseline)."""
        cat = await self.catalog(scene)
        blobs = sorted(catalog_blobs(cat.prepared.document))
        before = {s for s in blobs if await self.cache.cached(s) is not None}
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
        sizes = await asyncio.get_running_loop().run_in_executor(None, self.cache.sizes)
        return {
            "scene": scene,
            "blobs": len(blobs),
            "fetched": len(blobs) - len(before),
            "already_cached": len(before),
            "bytes": sum(sizes.get(s, 0) for s in blobs),
        }

    async def close(self) -> None:
        await self.upstream.close()
        await asyncio.get_running_loop().run_in_executor(None, self.cache.close)


def check_admin_body(body: object, allowed: tuple[str, ...]) -> dict[str, Any]:
    if not isinstance(body, dict):
        raise InputError("expected a JSON object")
    for key in body:
        if key not in allowed:
            raise InputError(f"unknown key {str(key)[:40]!r} (allowed: {', '.join(allowed)})")
    return body
