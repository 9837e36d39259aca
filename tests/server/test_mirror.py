"""The edge's copies of the origin's catalogs and LUTs (server/mirror.py): ETag
revalidation, new generations, stale-if-error, LUT reports forwarded to the origin."""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import aiohttp

from nerfhub.cache.catalog import Catalogs
from nerfhub.cache.lut import LUTStore
from nerfhub.cache.store import BlobStore
from nerfhub.server.app import create_app
from tests.cache.factories import make_catalog
from tests.server.conftest import TOKEN, edge_settings
from tests.server.edge_helpers import AUTH
from tests.server.test_app import REPORT


async def test_origin_serves_catalogs_by_etag(origin: Any) -> None:
    async with aiohttp.ClientSession() as http:
        async with http.get(origin.make_url("/catalogs")) as r:
            listing = await r.json()
        assert [s["name"] for s in listing["scenes"]] == ["demo"]
        async with http.get(origin.make_url("/catalogs/demo")) as r:
            assert r.status == 200
            body = await r.read()
            etag = r.headers["ETag"]
            assert r.headers["NeRF-Catalog-Generation"] == "1"
        assert (
            etag == f'"{hashlib.sha256(body).hexdigest()}"' == f'"{listing["scenes"][0]["sha256"]}"'
        )
        async with http.get(
            origin.make_url("/catalogs/demo"), headers={"If-None-Match": etag}
        ) as r:
            assert r.status == 304
        async with http.get(origin.make_url("/catalogs/nope")) as r:
            assert r.status == 404
        async with http.get(origin.make_url("/catalogs/..%2Fetc")) as r:
            assert 400 <= r.status < 500


async def test_edge_negotiates_like_its_origin(edge: Any, origin: Any) -> None:
    headers = {"NeRF-FPS-Target": "60", "NeRF-Quality-Tolerance": "1"}
    async with (
        aiohttp.ClientSession() as http,
        http.get(origin.make_url("/scenes/demo"), headers=headers) as r,
    ):
        direct = await r.json()
    via_edge = await edge.get("/scenes/demo", headers=headers)
    assert via_edge.status == 200
    assert await via_edge.json() == direct
    assert via_edge.headers["Vary"]
    listing = await (await edge.get("/scenes")).json()
    assert [s["name"] for s in listing["scenes"]] == ["demo"]
    assert (await edge.get("/scenes/missing")).status == 404


async def test_catalog_is_revalidated_by_etag_and_follows_new_generations(
    edge: Any, origin: Any, store: Path
) -> None:
    first = await (await edge.get("/scenes/demo")).json()
    await edge.get("/scenes/demo")
    statuses = [s for p, s in origin.seen if p == "/catalogs/demo"]
    assert statuses[0] == 200
    assert 304 in statuses[1:]  # unchanged: revalidated, not downloaded again
    blobs = BlobStore(store)
    Catalogs(blobs).publish("demo", make_catalog(blobs, name="demo", widths=(16, 32, 48)))
    second = await (await edge.get("/scenes/demo")).json()
    assert second["catalog"]["generation"] == first["catalog"]["generation"] + 1


async def test_stale_catalog_and_cached_blobs_survive_the_origin(
    aiohttp_client: Any, origin: Any, edge: Any, edge_dir: Path, store: Path
) -> None:
    manifest = await (await edge.get("/scenes/demo")).json()
    sha = manifest["assets"]["geometry"]["sha256"]
    body = await (await edge.get(f"/assets/{sha}")).read()
    uncached = BlobStore(store).put(b"never fetched by the edge")
    origin_url = str(origin.make_url(""))
    await origin.close()

    again = await edge.get("/scenes/demo")
    assert again.status == 200
    assert (await again.json())["variant"] == manifest["variant"]
    assert [s["name"] for s in (await (await edge.get("/scenes")).json())["scenes"]] == ["demo"]
    assert await (await edge.get(f"/assets/{sha}")).read() == body
    down = await edge.get(f"/assets/{uncached}")
    assert down.status == 502
    assert "origin" in (await down.json())["error"]["message"]
    stats = await (await edge.get("/admin/cache", headers=AUTH)).json()
    assert stats["stale_served"] >= 1
    assert stats["scenes"]["demo"]["stale"] == 1

    # A restarted edge, the origin still down: the catalog kept on disk, the cached blobs.
    settings = edge_settings(origin_url, edge_dir)
    restarted = await aiohttp_client(create_app(settings))
    resp = await restarted.get("/scenes/demo")
    assert resp.status == 200, await resp.text()
    assert (await resp.json())["catalog"] == manifest["catalog"]
    assert await (await restarted.get(f"/assets/{sha}")).read() == body


async def test_unknown_scene_without_origin_is_502(
    aiohttp_client: Any, origin: Any, tmp_path: Path
) -> None:
    url = str(origin.make_url(""))
    await origin.close()
    client = await aiohttp_client(create_app(edge_settings(url, tmp_path / "cold")))
    resp = await client.get("/scenes/demo")
    assert resp.status == 502
    assert "origin" in (await resp.json())["error"]["message"]


async def test_lut_reports_are_forwarded_to_the_origin(
    aiohttp_client: Any, origin: Any, store: Path, tmp_path: Path
) -> None:
    edge = await aiohttp_client(
        create_app(edge_settings(str(origin.make_url("")), tmp_path / "e", origin_token=TOKEN))
    )
    before = await (await edge.get("/scenes/demo?device=phone-a&fps=30")).json()
    assert before["decision"]["benchmark_wanted"] is True
    resp = await edge.post("/api/lut/phone-a", json=REPORT)
    assert resp.status == 200, await resp.text()
    assert (await resp.json())["accepted"] is True
    assert LUTStore(store).table("phone-a")["synthetic"] == {16: 60.0, 32: 40.0}
    table = await (await edge.get("/api/lut/phone-a")).json()
    assert table["tables"]["synthetic"] == {"16": 60.0, "32": 40.0}
    after = await (await edge.get("/scenes/demo?device=phone-a&fps=30")).json()
    assert after["decision"]["critical_width"] == 32
    assert after["decision"]["benchmark_wanted"] is False
    bad = await edge.post("/api/lut/phone-a", json={**REPORT, "fps": {"16": -1}})
    assert bad.status == 400  # validated at the edge, not forwarded
    statuses = [(await edge.post("/api/lut/phone-b", json=REPORT)).status for _ in range(6)]
    assert statuses == [200] * 5 + [429]  # the edge's own limit per viewer: 6 a minute


async def test_origin_rate_limits_per_forwarded_viewer_only_for_its_edges(client: Any) -> None:
    def post(viewer: str, auth: dict[str, str]) -> Any:
        return client.post(
            "/api/lut/phone-d", json=REPORT, headers={**auth, "X-Forwarded-For": viewer}
        )

    # An authenticated edge forwarding for 7 viewers: each has its own window.
    assert [(await post(f"10.0.0.{i}", AUTH)).status for i in range(7)] == [200] * 7
    # Anyone else's X-Forwarded-For is ignored: one window for the peer.
    statuses = [(await post(f"10.0.1.{i}", {})).status for i in range(7)]
    assert statuses == [200] * 6 + [429]
