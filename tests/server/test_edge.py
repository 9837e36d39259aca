"""Edge mode as a whole (server/edge.py), through a loopback origin and edge: administration,
metrics, settings, an event loop that never blocks."""

from __future__ import annotations

import asyncio
import json
import os
from pathlib import Path
from typing import Any

import diskcache
import pytest

from nerfhub.cache.catalog import Catalogs
from nerfhub.cache.schema import catalog_blobs
from nerfhub.cache.store import BlobStore
from nerfhub.server.settings import Settings
from nerfhub.server.state import METRICS
from tests.server.conftest import longest_stall, slowed
from tests.server.edge_helpers import AUTH, kept, source_of


async def test_warm_and_purge(edge: Any, origin: Any, store: Path) -> None:
    doc = Catalogs(BlobStore(store)).get("demo").document
    blobs = catalog_blobs(doc)
    resp = await edge.post("/admin/cache/warm", json={"scene": "demo"}, headers=AUTH)
    assert resp.status == 200, await resp.text()
    warm = await resp.json()
    assert warm["fetched"] == warm["blobs"] == len(blobs)
    stats = await (await edge.get("/admin/cache", headers=AUTH)).json()
    assert stats["scenes"]["demo"]["entries"] == len(blobs)
    again = await (
        await edge.post("/admin/cache/warm", json={"scene": "demo"}, headers=AUTH)
    ).json()
    assert again["fetched"] == 0
    assert again["already_cached"] == len(blobs)

    one = sorted(blobs)[0]
    purged = await (await edge.post("/admin/cache/purge", json={"blob": one}, headers=AUTH)).json()
    assert purged["removed"] == 1
    purged = await (
        await edge.post("/admin/cache/purge", json={"scene": "demo"}, headers=AUTH)
    ).json()
    assert purged["removed"] == len(blobs) - 1
    await edge.get(f"/assets/{one}")
    purged = await (await edge.post("/admin/cache/purge", json={"all": True}, headers=AUTH)).json()
    assert purged["removed"] == 1
    stats = await (await edge.get("/admin/cache", headers=AUTH)).json()
    assert stats["entries"] == 0
    assert stats["hit_ratio"] >= 0


@pytest.mark.parametrize(
    ("path", "body"),
    [
        ("/admin/cache/purge", {}),
        ("/admin/cache/purge", {"all": False}),
        ("/admin/cache/purge", {"all": True, "scene": "demo"}),
        ("/admin/cache/purge", {"scene": "../x"}),
        ("/admin/cache/purge", {"blob": "zz"}),
        ("/admin/cache/purge", {"everything": 1}),
        ("/admin/cache/purge", [1]),
        ("/admin/cache/warm", {}),
        ("/admin/cache/warm", {"scene": 3}),
    ],
)
async def test_bad_admin_bodies_are_4xx(edge: Any, path: str, body: object) -> None:
    resp = await edge.post(
        path, data=json.dumps(body), headers={**AUTH, "Content-Type": "application/json"}
    )
    assert 400 <= resp.status < 500, (body, await resp.text())
    assert "error" in await resp.json()


async def test_admin_auth_on_the_edge_and_409_on_the_origin(edge: Any, client: Any) -> None:
    for path in ("/admin/cache/purge", "/admin/cache/warm"):
        assert (await edge.post(path, json={"all": True})).status == 401
        wrong = {"Authorization": "Bearer wrong-token-wrong-token"}
        assert (await edge.post(path, json={"all": True}, headers=wrong)).status == 403
        resp = await client.post(path, json={"all": True}, headers=AUTH)  # the origin
        assert resp.status == 409
        assert "origin" in (await resp.json())["error"]["message"]


async def test_edge_metrics(edge: Any, origin: Any) -> None:
    manifest = await (await edge.get("/scenes/demo")).json()
    sha = manifest["assets"]["mlp"]["sha256"]
    await edge.get(f"/assets/{sha}")
    await edge.get(f"/assets/{sha}")
    text = await (await edge.get("/metrics")).text()
    metrics = edge.server.app[METRICS]
    assert metrics.total("nerfhub_origin_fetches_total") == 1
    assert metrics.total("nerfhub_cache_hits_total") >= 1
    assert "nerfhub_cache_misses_total 1" in text
    assert "nerfhub_negotiations_total{" in text


def test_edge_settings_are_validated(tmp_path: Path) -> None:
    from nerfhub.errors import InputError

    with pytest.raises(InputError, match="cache-dir"):
        Settings(origin="http://127.0.0.1:1").validate()
    with pytest.raises(InputError, match="http"):
        Settings(origin="ftp://x", cache_dir=tmp_path).validate()
    with pytest.raises(InputError, match="cache-size"):
        Settings(origin="http://127.0.0.1:1", cache_dir=tmp_path, cache_size=10).validate()


async def test_edge_handlers_do_not_block_the_event_loop(
    edge: Any, origin: Any, store: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Slow the cache's and the hashing's disk work; on the loop it would stall the ticker."""
    from nerfhub.server import blobcache, fills

    monkeypatch.setattr(diskcache.Cache, "get", slowed(diskcache.Cache.get))
    monkeypatch.setattr(diskcache.Cache, "set", slowed(diskcache.Cache.set))
    monkeypatch.setattr(blobcache, "read_verified", slowed(blobcache.read_verified))
    monkeypatch.setattr(fills, "_write_chunk", slowed(fills._write_chunk))
    sha = BlobStore(store).put(os.urandom(100_000))

    async def work() -> None:
        first = await asyncio.gather(edge.get(f"/assets/{sha}"), edge.get("/scenes/demo"))
        await first[0].read()
        await kept(edge, sha)
        source_of(edge).cache.verified.clear()  # the next hit re-hashes the cache file
        await (await edge.get(f"/assets/{sha}")).read()
        await edge.get("/admin/cache", headers=AUTH)

    stall = await longest_stall(work())
    assert stall < 0.2, stall
