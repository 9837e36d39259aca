"""A published store and an origin app for the server tests (real blobs, real catalog), and
the origin and edge servers of the edge tests."""

from __future__ import annotations

import asyncio
import dataclasses
import time
from collections.abc import Awaitable
from pathlib import Path
from typing import Any

import pytest
from aiohttp import web

from nerfhub.cache.catalog import Catalogs
from nerfhub.cache.store import BlobStore
from nerfhub.server.app import create_app
from nerfhub.server.settings import Settings
from tests.cache.factories import make_catalog
from tests.server.test_conditional import CASES

TOKEN = "test-admin-token-0123456789"


@pytest.fixture
def store(tmp_path: Path) -> Path:
    root = tmp_path / "store"
    blobs = BlobStore(root)
    doc = make_catalog(blobs, name="demo", widths=(16, 32))
    Catalogs(blobs).publish("demo", doc)
    for case in CASES:  # every blob the RFC table serves
        blobs.put(case.blob)
    return root


@pytest.fixture
def settings(store: Path, tmp_path: Path) -> Settings:
    return Settings(store=store, admin_token=TOKEN, client_dir=tmp_path / "no-client")


@pytest.fixture
async def client(aiohttp_client: Any, settings: Settings) -> Any:
    return await aiohttp_client(create_app(settings))


def slowed(fn: Any, seconds: float = 0.25) -> Any:
    """``fn`` made to sleep ``seconds`` first: on the event loop it would stall it."""

    def wrapped(*a: Any, **k: Any) -> Any:
        time.sleep(seconds)
        return fn(*a, **k)

    return wrapped


async def longest_stall(work: Awaitable[Any]) -> float:
    """Run ``work`` beside a 10 ms ticker; the longest gap between ticks, in seconds."""
    gaps: list[float] = []
    stop = asyncio.Event()

    async def ticker() -> None:
        last = time.perf_counter()
        while not stop.is_set():
            await asyncio.sleep(0.01)
            now = time.perf_counter()
            gaps.append(now - last)
            last = now

    task = asyncio.create_task(ticker())
    try:
        await work
    finally:
        stop.set()
        await task
    return max(gaps)


# -- the edge tests' servers -----------------------------------------------------------
MiB = 1 << 20

Served = list[tuple[str, int]]


def edge_settings(origin_url: str, cache_dir: Path, **kw: Any) -> Settings:
    return Settings(
        origin=origin_url.rstrip("/"),
        cache_dir=cache_dir,
        cache_size=kw.pop("cache_size", 64 * MiB),
        admin_token=TOKEN,
        client_dir=cache_dir / "no-client",
        catalog_ttl_s=kw.pop("catalog_ttl_s", 0.0),
        **kw,
    )


@pytest.fixture
async def origin(aiohttp_server: Any, settings: Settings) -> Any:
    """The origin server; ``origin.seen`` lists (path, status) of every request it answered."""
    app = create_app(dataclasses.replace(settings, catalog_ttl_s=0.0))
    seen: Served = []

    @web.middleware
    async def record(request: web.Request, handler: Any) -> web.StreamResponse:
        resp: web.StreamResponse = await handler(request)
        seen.append((request.path, resp.status))
        return resp

    app.middlewares.insert(0, record)
    server = await aiohttp_server(app)
    server.seen = seen
    return server


@pytest.fixture
def edge_dir(tmp_path: Path) -> Path:
    return tmp_path / "edge"


@pytest.fixture
async def edge(aiohttp_client: Any, origin: Any, edge_dir: Path) -> Any:
    return await aiohttp_client(create_app(edge_settings(str(origin.make_url("")), edge_dir)))
