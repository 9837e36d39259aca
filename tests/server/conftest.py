"""A published store and an origin app for the server tests (real blobs, real catalog)."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Awaitable
from pathlib import Path
from typing import Any

import pytest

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
