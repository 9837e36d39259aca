"""Origin mode: catalogs, LUTs and blobs straight from the local content-addressed store.

Every call that touches the disk runs in the default executor (STYLE §5); prepared
catalogs are cached per scene and reused until the scene's ref changes (checked at most
every ``ttl`` seconds, with one ``stat``).
"""

from __future__ import annotations

import asyncio
import os
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from nerfhub.cache.catalog import Catalogs
from nerfhub.cache.lut import LUTReport, LUTStore, LUTUpdate
from nerfhub.cache.schema import check_scene_name
from nerfhub.cache.store import BlobNotFound, BlobStore, check_sha256
from nerfhub.server.negotiate import PreparedCatalog, prepare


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


class Source(Protocol):
    """Where the server's scenes come from: the local store, or an origin (edge mode)."""

    async def scene_names(self) -> list[str]: ...

    async def catalog(self, name: str) -> SceneCatalog: ...

    async def blob(self, sha256: str) -> BlobFile: ...

    async def lut(self, device_class: str | None) -> Mapping[str, Mapping[int, float]] | None: ...

    async def add_report(self, report: LUTReport, client: str | None = None) -> LUTUpdate: ...

    async def close(self) -> None: ...


class OriginSource:
    def __init__(self, store: Path, *, ttl: float = 2.0) -> None:
        self.store = BlobStore(store)
        self.catalogs = Catalogs(self.store)
        self.luts = LUTStore(store)
        self.ttl = ttl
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

    def _blob(self, sha: str) -> BlobFile:
        path = self.store.path(sha)  # BlobNotFound (404)
        return BlobFile(sha, path, path.stat().st_size)

    async def blob(self, sha256: str) -> BlobFile:
        sha = check_sha256(sha256)
        loop = asyncio.get_running_loop()
        try:
            return await loop.run_in_executor(None, self._blob, sha)
        except FileNotFoundError:
            raise BlobNotFound(sha) from None

    async def lut(self, device_class: str | None) -> Mapping[str, Mapping[int, float]] | None:
        if device_class is None:
            return None
        loop = asyncio.get_running_loop()
        table = await loop.run_in_executor(None, self.luts.table, device_class)
        return table or None

    async def add_report(self, report: LUTReport, client: str | None = None) -> LUTUpdate:
        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(None, self.luts.add, report)

    async def close(self) -> None:
        return None
