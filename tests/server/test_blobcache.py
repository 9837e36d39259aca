"""The edge's diskcache of verified blobs (server/blobcache.py): tamper detection,
restarts, LRU eviction, a file evicted between lookup and read."""

from __future__ import annotations

import asyncio
import os
from pathlib import Path
from typing import Any

import pytest
from aiohttp import web

from nerfhub.cache.store import BlobStore
from nerfhub.server import assets
from nerfhub.server.app import create_app
from tests.server.conftest import MiB, edge_settings
from tests.server.edge_helpers import AUTH, fetches, kept, source_of


async def test_a_cache_file_evicted_between_lookup_and_read_is_served_again(
    edge: Any, origin: Any, store: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    data = os.urandom(200_000)
    sha = BlobStore(store).put(data)
    assert await (await edge.get(f"/assets/{sha}")).read() == data
    await kept(edge, sha)
    real = assets.serve_blob
    calls = []

    async def evicted_once(*args: Any, **kwargs: Any) -> web.StreamResponse:
        calls.append(1)
        if len(calls) == 1:
            raise FileNotFoundError("evicted by the LRU since the lookup")
        return await real(*args, **kwargs)

    monkeypatch.setattr(assets, "serve_blob", evicted_once)
    resp = await edge.get(f"/assets/{sha}")
    assert resp.status == 200
    assert await resp.read() == data
    assert len(calls) == 2
    stats = await (await edge.get("/admin/cache", headers=AUTH)).json()
    assert stats["evicted_on_read"] == 1


async def test_tampered_cached_blob_is_detected_and_refetched(
    edge: Any, origin: Any, store: Path
) -> None:
    data = os.urandom(200_000)
    sha = BlobStore(store).put(data)
    assert await (await edge.get(f"/assets/{sha}")).read() == data
    path = await kept(edge, sha)
    with open(path, "r+b") as fh:  # same size, one byte changed
        fh.seek(1000)
        fh.write(bytes([data[1000] ^ 0xFF]))
    resp = await edge.get(f"/assets/{sha}")
    assert await resp.read() == data
    assert fetches(origin, sha) == 2
    stats = await (await edge.get("/admin/cache", headers=AUTH)).json()
    assert stats["corrupt_detected"] == 1

    # Tampering that restores the mtime still changes the ctime: detected too.
    path = await kept(edge, sha)
    st = path.stat()
    with open(path, "r+b") as fh:
        fh.write(b"\0" * 16)
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert await (await edge.get(f"/assets/{sha}")).read() == data
    assert fetches(origin, sha) == 3


async def test_a_restarted_edge_verifies_what_it_finds(
    aiohttp_client: Any, edge: Any, origin: Any, edge_dir: Path, store: Path
) -> None:
    data = os.urandom(50_000)
    sha = BlobStore(store).put(data)
    await (await edge.get(f"/assets/{sha}")).read()
    path = await kept(edge, sha)
    await edge.close()
    path.write_bytes(b"x" * len(data))  # damaged while the edge was down
    (edge_dir / "partial" / f"{sha}.dead.part").write_bytes(data[:100])  # a crash mid-fill
    again = await aiohttp_client(create_app(edge_settings(str(origin.make_url("")), edge_dir)))
    assert not list((edge_dir / "partial").iterdir())
    assert await (await again.get(f"/assets/{sha}")).read() == data
    assert fetches(origin, sha) == 2


async def test_lru_eviction_keeps_the_cache_under_its_limit(
    aiohttp_client: Any, origin: Any, store: Path, tmp_path: Path
) -> None:
    client = await aiohttp_client(
        create_app(edge_settings(str(origin.make_url("")), tmp_path / "small", cache_size=MiB))
    )
    blobs = BlobStore(store)
    shas = [blobs.put(os.urandom(300_000)) for _ in range(6)]
    for sha in shas:
        resp = await client.get(f"/assets/{sha}")
        assert resp.status == 200
        await resp.read()
        await kept(client, sha)  # a streamed answer may end before its fill is kept
    stats = await (await client.get("/admin/cache", headers=AUTH)).json()
    assert stats["bytes"] <= MiB
    assert stats["entries"] == 3  # 3 × 300 kB fit in 1 MiB with the index; LRU drops one a time
    source = source_of(client)
    assert shas[-1] in await asyncio.to_thread(source.cache.sizes)  # the newest is kept
    assert shas[0] not in await asyncio.to_thread(source.cache.sizes)  # the oldest went first
    again = await client.get(f"/assets/{shas[0]}")  # evicted: fetched again, still right
    assert again.status == 200
