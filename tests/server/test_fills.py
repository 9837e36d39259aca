"""The edge's coalesced, hash-verified fills from its origin (server/fills.py): the RFC 9110
table cold and warm, remembered 404s, and stand-in origins that misbehave (wrong bytes, a
transfer cut short)."""

from __future__ import annotations

import asyncio
import gzip
import hashlib
import json
import os
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

import aiohttp
import pytest
from aiohttp import web

from nerfhub.cache.store import BlobStore
from nerfhub.server.app import create_app
from tests.server.conftest import MiB, edge_settings
from tests.server.edge_helpers import AUTH, fetches, kept, source_of
from tests.server.test_app import SERVED, _parse_multipart
from tests.server.test_conditional import BLOB, SHA, Case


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


async def test_unknown_blob_is_404_and_remembered(edge: Any, origin: Any) -> None:
    sha = "ab" * 32
    assert (await edge.get(f"/assets/{sha}")).status == 404
    assert (await edge.get(f"/assets/{sha}")).status == 404
    assert fetches(origin, sha) == 1
    for bad in ("AB" * 32, "ab" * 31, "..%2F..%2Fetc%2Fpasswd", "ab" * 32 + "x"):
        resp = await edge.get(f"/assets/{bad}")
        assert 400 <= resp.status < 500, bad
    assert all(p.startswith("/assets/" + sha) for p, _ in origin.seen if p.startswith("/assets"))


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
