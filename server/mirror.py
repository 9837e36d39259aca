"""An edge's copies of its origin's scene names, catalogs and LUTs, and the LUT reports it
forwards (docs/serving.md § The edge cache).

* **Revalidated by ETag**: a copy is served as it is for ``ttl`` seconds, then checked with
  ``If-None-Match``; one origin request per document at a time, whoever asks (coalesced).
* **Checked**: a catalog's sha256 must be its ETag, its document valid and its name the one
  asked for (:func:`parse_catalog`), else :class:`OriginMismatch`.
* **Stale-if-error**: when the origin cannot be reached the last good copy is served, and
  the last catalog of each scene is kept on disk (``saved``) so that a restarted edge can
  serve it too.
* **Reports go to the origin**, which keeps the one smoothness table every edge reads
  (paper §3.2.1); the edge reads the new medians on its next lookup.
"""

from __future__ import annotations

import asyncio
import json
import logging
import time
from collections.abc import Callable, Coroutine, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import aiohttp

from nerfhub.atomic import atomic_write_bytes
from nerfhub.cache.catalog import SceneNotFound
from nerfhub.cache.lut import LUTReport, LUTUpdate, SceneLUT, check_device_class, report_json
from nerfhub.cache.schema import CatalogError, canonical_bytes, check_scene_name, validate_catalog
from nerfhub.cache.verify import blob_name
from nerfhub.errors import NerfhubError
from nerfhub.server.metrics import Metrics
from nerfhub.server.negotiate import prepare
from nerfhub.server.origin import SceneCatalog
from nerfhub.server.upstream import GENERATION_HEADER, OriginMismatch, OriginUnavailable, Upstream

log = logging.getLogger("nerfhub.server.edge")


@dataclass
class Remote:
    """A catalog or LUT as last fetched from the origin."""

    etag: str | None
    checked: float
    value: Any
    stale: bool = False


def parse_catalog(name: str, body: bytes, etag: str, generation: int) -> SceneCatalog:
    """The catalog ``name`` from the origin's ``body``, or :class:`OriginMismatch`."""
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


class Mirror:
    """Scene names, catalogs and LUTs of ``upstream``, the last catalogs kept in ``saved``.

    ``counts`` is the edge's counter table (``origin_errors``, ``stale_served``)."""

    def __init__(
        self,
        upstream: Upstream,
        saved: Path,
        *,
        ttl: float,
        metrics: Metrics,
        counts: dict[str, int],
    ) -> None:
        self.upstream = upstream
        self.saved = saved
        self.ttl = ttl
        self.metrics = metrics
        self.counts = counts
        self.catalogs: dict[str, Remote] = {}
        self.names: Remote | None = None
        self.luts: dict[str, Remote] = {}
        self.remote_fetches: dict[str, asyncio.Task[Any]] = {}

    async def _coalesced(self, key: str, make: Callable[[], Coroutine[Any, Any, Any]]) -> Any:
        """One origin request per ``key`` at a time; every caller gets its result. The
        request runs in its own task, so a caller that goes away cancels nothing."""
        task = self.remote_fetches.get(key)
        if task is None:
            task = self.upstream.spawn(make(), name=f"origin {key}")
            self.remote_fetches[key] = task
            task.add_done_callback(lambda _: self.remote_fetches.pop(key, None))
        return await asyncio.shield(task)

    # -- scene names -----------------------------------------------------------------------
    async def scene_names(self) -> list[str]:
        cached = self.names
        if cached is not None and time.monotonic() - cached.checked < self.ttl:
            names: list[str] = cached.value
            return names
        fetched: list[str] = await self._coalesced("names", self._refresh_names)
        return fetched

    async def _refresh_names(self) -> list[str]:
        up = self.upstream
        try:
            async with up.session.get(f"{up.url}/catalogs", headers=up.headers()) as r:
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
            raise OriginUnavailable(f"origin {up.url} unreachable: {exc}") from None
        self.names = Remote(etag=None, checked=time.monotonic(), value=names)
        return names

    # -- catalogs --------------------------------------------------------------------------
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
        up = self.upstream
        cached = self.catalogs.get(name)
        if cached is None:
            cached = await self._load_saved(name)
        url = f"{up.url}/catalogs/{name}"
        try:
            async with up.session.get(
                url, headers=up.headers(cached.etag if cached else None)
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
                f"cannot fetch catalog {name!r} from origin {up.url}: {exc}"
            ) from None
        cat = parse_catalog(name, body, etag, generation)
        remote = Remote(etag=etag, checked=time.monotonic(), value=cat)
        self.catalogs[name] = remote
        await self._save(name, cat)
        return cat

    async def forget(self, name: str) -> None:
        """Drop the catalog of ``name``, in memory and on disk (fetched again when asked)."""
        self.catalogs.pop(name, None)
        await self._forget_saved(name)

    async def clear(self) -> None:
        """Drop every catalog and LUT, in memory and on disk."""
        loop = asyncio.get_running_loop()
        self.catalogs.clear()
        self.luts.clear()
        for saved in await loop.run_in_executor(None, lambda: list(self.saved.glob("*.json"))):
            await loop.run_in_executor(None, saved.unlink, True)

    # -- the last catalogs, on disk --------------------------------------------------------
    async def _saved_names(self) -> list[str]:
        loop = asyncio.get_running_loop()

        def names() -> list[str]:
            return sorted(p.stem for p in self.saved.glob("*.json"))

        return await loop.run_in_executor(None, names)

    async def _save(self, name: str, cat: SceneCatalog) -> None:
        payload = json.dumps(
            {"sha256": cat.sha256, "generation": cat.generation, "document": cat.prepared.document}
        ).encode()
        loop = asyncio.get_running_loop()
        await loop.run_in_executor(None, atomic_write_bytes, self.saved / f"{name}.json", payload)

    async def _forget_saved(self, name: str) -> None:
        loop = asyncio.get_running_loop()
        await loop.run_in_executor(None, (self.saved / f"{name}.json").unlink, True)

    async def _load_saved(self, name: str) -> Remote | None:
        loop = asyncio.get_running_loop()

        def load() -> Remote | None:
            try:
                raw = json.loads((self.saved / f"{name}.json").read_bytes())
                body = canonical_bytes(raw["document"])
                cat = parse_catalog(name, body, raw["sha256"], int(raw["generation"]))
            except FileNotFoundError:
                return None
            except (ValueError, KeyError, TypeError, NerfhubError) as exc:
                log.warning("ignoring the saved catalog of %s: %s", name, exc)
                return None
            return Remote(etag=f'"{cat.sha256}"', checked=0.0, value=cat)

        return await loop.run_in_executor(None, load)

    # -- LUTs ------------------------------------------------------------------------------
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
        up = self.upstream
        cached = self.luts.get(dclass)
        try:
            async with up.session.get(
                f"{up.url}/api/lut/{dclass}",
                headers=up.headers(cached.etag if cached is not None else None),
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
        self.luts[dclass] = Remote(etag=etag, checked=time.monotonic(), value=tables or None)
        return tables or None

    async def add_report(self, report: LUTReport, client: str | None = None) -> LUTUpdate:
        """Forward ``report`` to the origin, which keeps the table every edge reads."""
        up = self.upstream
        headers = up.headers()
        if client:
            headers["X-Forwarded-For"] = client
        url = f"{up.url}/api/lut/{report.device_class}"
        try:
            async with up.session.post(url, json=report_json(report), headers=headers) as r:
                doc = await r.json(content_type=None)
                status = r.status
        except (aiohttp.ClientError, TimeoutError, ValueError) as exc:
            raise OriginUnavailable(f"cannot forward the report to {up.url}: {exc}") from None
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
