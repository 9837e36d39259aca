"""Edge mode through real loopback servers: an origin (``create_app`` on a store) and an edge
(``create_app`` with ``origin=``) in front of it, or a hostile stand-in origin where a
fault must be injected (wrong bytes, a transfer cut short)."""

from __future__ import annotations

import asyncio
import dataclasses
import gzip
import hashlib
import json
import os
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

import aiohttp
import diskcache
import pytest
from aiohttp import web

from nerfhub.cache.catalog import Catalogs
from nerfhub.cache.lut import LUTStore
from nerfhub.cache.schema import catalog_blobs
from nerfhub.cache.store import BlobStore
from nerfhub.server import assets
from nerfhub.server.app import create_app
from nerfhub.server.edge import EdgeSource
from nerfhub.server.settings import Settings
from nerfhub.server.state import METRICS, SOURCE
from tests.cache.factories import make_catalog
from tests.server.conftest import TOKEN, longest_stall, slowed
from tests.server.test_app import REPORT, SERVED, _parse_multipart
from tests.server.test_conditional import BLOB, SHA, Case

AUTH = {"Authorization": f"Bearer {TOKEN}"}
MiB = 1 << 20

Served = list[tuple[str, int]]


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
def edge_dir(tmp_path: Path) -> Path:
    return tmp_path / "edge"


@pytest.fixture
async def edge(aiohttp_client: Any, origin: Any, edge_dir: Path) -> Any:
    return await aiohttp_client(create_app(edge_settings(str(origin.make_url("")), edge_dir)))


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


# -- catalogs ---------------------------------------------------------------------------------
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


# -- blobs -------------------------------------------------------------------------------------
@pytest.mark.parametrize("warm", [False, True], ids=["miss", "hit"])
@pytest.mark.parametrize("case", SERVED, ids=[c.name for c in SERVED])
async def test_edge_assets_follow_rfc9110(edge: Any, origin: Any, case: Case, warm: bool) -> None:
    """Every GET/HEAD row of the table, on a cold edge (the request meets a fill) and on
    a warm one (answered from the cache file)."""
    sha = case.etag.strip('"')
    if warm:
        assert await (await edge.get(f"/assets/{sha}")).read() == case.blob
    resp = await edge.request(case.method, f"/assets/{sha}", headers=case.headers)
    assert resp.status == case.status, case.name
    for key, value in case.response_headers.items():
        assert resp.headers.get(key) == value, (case.name, key)
    body = await resp.read()
    if case.method == "HEAD":
        assert body == b""
    elif case.status == 200:
        assert body == case.blob
        assert resp.headers["Repr-Digest"].startswith("sha-256=:")
    elif case.status == 206 and case.multipart:
        parts = _parse_multipart(resp.headers["Content-Type"], body)
        assert [p[1] for p in parts] == [case.blob[a : b + 1] for a, b in case.ranges]
    elif case.status == 206:
        ((a, b),) = case.ranges
        assert body == case.blob[a : b + 1]
    assert fetches(origin, sha) == 1


async def test_concurrent_misses_make_one_origin_fetch(edge: Any, origin: Any, store: Path) -> None:
    data = os.urandom(3 * MiB)
    sha = BlobStore(store).put(data)
    plain = [edge.get(f"/assets/{sha}") for _ in range(16)]
    ranged = [edge.get(f"/assets/{sha}", headers={"Range": "bytes=-10"}) for _ in range(4)]
    responses = await asyncio.gather(*plain, *ranged)
    bodies = [await r.read() for r in responses]
    assert bodies[:16] == [data] * 16
    assert bodies[16:] == [data[-10:]] * 4
    assert fetches(origin, sha) == 1
    stats = await (await edge.get("/admin/cache", headers=AUTH)).json()
    assert stats["origin_fetches"] == 1
    assert stats["coalesced"] >= 1
    assert not list((Path(source_of(edge).root) / "partial").iterdir())


async def test_json_blobs_fill_as_identity_and_go_out_gzipd(
    edge: Any, origin: Any, store: Path
) -> None:
    data = json.dumps({"0_bias": [i / 7 for i in range(4000)]}).encode()
    sha = BlobStore(store).put(data)
    gz = {"Accept-Encoding": "gzip"}
    # the first request streams the fill: identity (the coded bytes need the whole blob)
    first = await edge.get(f"/assets/{sha}", headers=gz, auto_decompress=False)
    assert await first.read() == data
    assert "Content-Encoding" not in first.headers
    assert first.headers["Vary"] == "Accept-Encoding"
    await kept(edge, sha)
    # the edge asked its origin for identity bytes and kept exactly the blob
    assert fetches(origin, sha) == 1
    assert (await kept(edge, sha)).read_bytes() == data
    coded = await edge.get(f"/assets/{sha}", headers=gz, auto_decompress=False)
    body = await coded.read()
    assert coded.headers["Content-Encoding"] == "gzip"
    assert coded.headers["ETag"] == f'"{sha}.gz"'
    assert gzip.decompress(body) == data
    assert fetches(origin, sha) == 1  # served from the cache
    # the same representation the origin sends: same bytes, validator and digest
    async with aiohttp.ClientSession() as direct:
        url = origin.make_url(f"/assets/{sha}")
        async with direct.get(url, headers=gz, auto_decompress=False) as r:
            assert await r.read() == body
            assert r.headers["ETag"] == coded.headers["ETag"]
            assert r.headers["Repr-Digest"] == coded.headers["Repr-Digest"]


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


async def test_unknown_blob_is_404_and_remembered(edge: Any, origin: Any) -> None:
    sha = "ab" * 32
    assert (await edge.get(f"/assets/{sha}")).status == 404
    assert (await edge.get(f"/assets/{sha}")).status == 404
    assert fetches(origin, sha) == 1
    for bad in ("AB" * 32, "ab" * 31, "..%2F..%2Fetc%2Fpasswd", "ab" * 32 + "x"):
        resp = await edge.get(f"/assets/{bad}")
        assert 400 <= resp.status < 500, bad
    assert all(p.startswith("/assets/" + sha) for p, _ in origin.seen if p.startswith("/assets"))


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


# -- hostile or failing origins ------------------------------------------------------------------
Behaviour = Callable[[web.Request], Awaitable[web.StreamResponse]]


async def fake_origin(aiohttp_server: Any, behaviour: Behaviour) -> Any:
    app = web.Application()
    app.router.add_get("/assets/{sha}", behaviour)
    return await aiohttp_server(app)


async def test_origin_sending_other_bytes_is_never_served_or_kept(
    aiohttp_server: Any, aiohttp_client: Any, tmp_path: Path
) -> None:
    calls: list[int] = []
    streaming = asyncio.Event()  # set once the client has the second GET's 200

    async def liar(request: web.Request) -> web.StreamResponse:
        calls.append(1)
        resp = web.StreamResponse()
        resp.content_length = len(BLOB)
        await resp.prepare(request)
        await resp.write(BLOB[:-100])  # right length, the last bytes wrong
        if len(calls) > 1:
            # the streamed GET: hold the last bytes until its client has the 200, so the
            # fill fails mid-stream however slow the machine is
            await asyncio.wait_for(streaming.wait(), timeout=30)
        await resp.write(b"y" * 100)
        return resp

    server = await fake_origin(aiohttp_server, liar)
    client = await aiohttp_client(
        create_app(edge_settings(str(server.make_url("")), tmp_path / "e"))
    )
    resp = await client.get(f"/assets/{SHA}", headers={"Range": "bytes=0-9"})
    assert resp.status == 502
    assert "sha256" in (await resp.json())["error"]["message"]
    streamed = await client.get(f"/assets/{SHA}")
    assert streamed.status == 200
    streaming.set()
    with pytest.raises(aiohttp.ClientPayloadError):  # streamed: cut short, never a clean end
        await streamed.read()
    assert len(calls) == 2  # the failed fill was not kept: the second GET went to the origin
    stats = await (await client.get("/admin/cache", headers=AUTH)).json()
    assert stats["entries"] == 0
    assert not list((tmp_path / "e" / "partial").iterdir())


async def test_origin_going_away_mid_transfer(
    aiohttp_server: Any, aiohttp_client: Any, tmp_path: Path
) -> None:
    data = os.urandom(2 * MiB)
    sha = hashlib.sha256(data).hexdigest()
    calls = []

    async def flaky(request: web.Request) -> web.StreamResponse:
        calls.append(1)
        resp = web.StreamResponse(headers={"Content-Type": "application/octet-stream"})
        resp.content_length = len(data)
        await resp.prepare(request)
        if len(calls) > 1:  # the second try goes through
            await resp.write(data)
            return resp
        await resp.write(data[: MiB // 2])
        await asyncio.sleep(0.2)
        assert request.transport is not None
        request.transport.abort()
        return resp

    server = await fake_origin(aiohttp_server, flaky)
    client = await aiohttp_client(
        create_app(edge_settings(str(server.make_url("")), tmp_path / "e"))
    )
    streamed = await client.get(f"/assets/{sha}")
    assert streamed.status == 200
    assert streamed.headers["Content-Length"] == str(len(data))
    with pytest.raises(aiohttp.ClientError):
        await streamed.read()
    stats = await (await client.get("/admin/cache", headers=AUTH)).json()
    assert stats["entries"] == 0
    assert stats["fills_in_flight"] == 0
    assert not list((tmp_path / "e" / "partial").iterdir())
    whole = await client.get(f"/assets/{sha}")
    assert await whole.read() == data
    assert len(calls) == 2


# -- LUT reports through the edge -------------------------------------------------------------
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


# -- administration -------------------------------------------------------------------------------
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
