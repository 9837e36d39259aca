"""Helpers of the edge tests: the admin header, the edge's source, waiting for its fills."""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

from nerfhub.server.edge import EdgeSource
from nerfhub.server.state import SOURCE
from tests.server.conftest import TOKEN

AUTH = {"Authorization": f"Bearer {TOKEN}"}


def source_of(client: Any) -> EdgeSource:
    source = client.server.app[SOURCE]
    assert isinstance(source, EdgeSource)
    return source


async def settled(client: Any, sha: str) -> None:
    """Until the fill of ``sha`` (if any) has ended."""
    source = source_of(client)
    for _ in range(500):
        if sha not in source.fills.running:
            return
        await asyncio.sleep(0.01)
    raise AssertionError(f"the fill of {sha} never ended")


async def kept(client: Any, sha: str) -> Path:
    """The cache file of ``sha`` once its fill has ended (a streamed response may end first)."""
    source = source_of(client)
    for _ in range(500):
        if sha in source.cache.verified and sha not in source.fills.running:
            return source.cache.verified[sha][0].path
        await asyncio.sleep(0.01)
    raise AssertionError(f"{sha} was never kept")


def fetches(origin: Any, sha: str) -> int:
    return sum(1 for path, _ in origin.seen if path == f"/assets/{sha}")
