"""The origin server over a real loopback connection: scenes, manifests, assets (the whole
RFC 9110 table), the LUT endpoint, admin auth, health and metrics, bad input."""

from __future__ import annotations

import asyncio
import base64
import email
import gzip
import hashlib
import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from nerfhub.cache.catalog import Catalogs
from nerfhub.cache.store import BlobStore
from nerfhub.errors import InputError
from nerfhub.server.app import create_app
from nerfhub.server.settings import Settings
from tests.server.conftest import TOKEN, longest_stall, slowed
from tests.server.test_conditional import CASES, Case


# -- scenes and manifests -------------------------------------------------------------------
async def test_scene_list(client: Any) -> None:
    resp = await client.get("/scenes")
    assert resp.status == 200
    body = await resp.json()
    assert [s["name"] for s in body["scenes"]] == ["demo"]
    assert body["scenes"][0]["url"] == "/scenes/demo"


async def test_manifest_points_at_the_variant_blobs(client: Any, store: Path) -> None:
    resp = await client.get("/scenes/demo", headers={"NeRF-FPS-Target": "30"})
    assert resp.status == 200
    m = await resp.json()
    doc = Catalogs(BlobStore(store)).get("demo").document
    ids = {v["id"] for vs in doc["variants"].values() for v in vs}
    assert m["variant"]["id"] in ids
    assert set(m["assets"]) == {"geometry", "feat0", "feat1", "mlp"}
    for a in m["assets"].values():
        assert a["url"] == f"/assets/{a['sha256']}"
        blob = await client.get(a["url"])
        assert blob.status == 200
        assert len(await blob.read()) == a["size"]
    assert m["decision"]["benchmark_wanted"] is True  # no LUT for an unknown device
    assert "NeRF-FPS-Target" in resp.headers["Vary"]
    assert resp.headers["Accept-CH"].startswith("Save-Data")
    assert resp.headers["Cache-Control"].startswith("public, max-age=")


async def test_manifest_revalidates_with_its_etag(client: Any) -> None:
    first = await client.get("/scenes/demo")
    again = await client.get("/scenes/demo", headers={"If-None-Match": first.headers["ETag"]})
    assert again.status == 304
    assert again.headers["ETag"] == first.headers["ETag"]


async def test_pinned_variant_and_baseline(client: Any) -> None:
    m = await (await client.get("/scenes/demo?variant=baseline")).json()
    assert m["variant"]["id"] == "baseline"
    assert m["decision"]["rule"] == "pinned"
    missing = await client.get("/scenes/demo?variant=w16-bd1-cf0-cs0-pl0-qp6-qt10-dl0")
    assert missing.status == 404
    assert "baseline" in (await missing.json())["error"]["message"]


@pytest.mark.parametrize(
    ("url", "headers", "status", "words"),
    [
        ("/scenes/nope", {}, 404, "nope"),
        ("/scenes/UPPER", {}, 400, "name"),
        ("/scenes/demo?fps=-3", {}, 400, "fps"),
        ("/scenes/demo?colour=red", {}, 400, "colour"),
        ("/scenes/demo", {"NeRF-Quality-Tolerance": "lots"}, 400, "Tolerance"),
        ("/scenes/demo", {"NeRF-Device-Class": "x" * 300}, 400, "Device"),
        ("/scenes?x=1", {}, 400, "query"),
        ("/assets/" + "g" * 64, {}, 400, "sha256"),
        ("/assets/" + "0" * 64, {}, 404, "not in the store"),
        ("/assets/..%2F..%2Fetc%2Fpasswd", {}, 400, ""),
        ("/nowhere", {}, 404, ""),
    ],
)
async def test_bad_requests_get_a_json_4xx(
    client: Any, url: str, headers: dict[str, str], status: int, words: str
) -> None:
    resp = await client.get(url, headers=headers)
    assert resp.status == status, await resp.text()
    body = await resp.json()
    assert body["error"]["status"] == status
    assert words.lower() in body["error"]["message"].lower()


# -- assets: every row of the RFC 9110 table --------------------------------------------
def _parse_multipart(content_type: str, body: bytes) -> list[tuple[str, bytes]]:
    msg = email.message_from_bytes(b"Content-Type: " + content_type.encode() + b"\r\n\r\n" + body)
    return [(p["Content-Range"], p.get_payload(decode=True)) for p in msg.get_payload()]


#: the table's GET and HEAD rows (other methods are not routed: 405, tested below)
SERVED = [c for c in CASES if c.method in ("GET", "HEAD")]


@pytest.fixture(params=["memory", "sendfile"])
async def blob_client(request: Any, aiohttp_client: Any, settings: Settings) -> Any:
    """The origin answering small blobs from memory, and with every blob sendfile'd."""
    inline = 64 * 1024 if request.param == "memory" else 0
    return await aiohttp_client(create_app(replace(settings, inline_blob_bytes=inline)))


@pytest.mark.parametrize("case", SERVED, ids=[c.name for c in SERVED])
async def test_assets_follow_rfc9110(blob_client: Any, case: Case) -> None:
    client = blob_client
    sha = case.etag.strip('"')
    resp = await client.request(case.method, f"/assets/{sha}", headers=case.headers)
    assert resp.status == case.status, case.name
    for key, value in case.response_headers.items():
        assert resp.headers.get(key) == value, (case.name, key)
    body = await resp.read()
    if case.method == "HEAD" or case.status in (304, 412, 416):
        if case.method == "HEAD":
            assert body == b""
        return
    assert resp.headers["Access-Control-Allow-Origin"] == "*"
    assert "Content-Range" in resp.headers["Access-Control-Expose-Headers"]
    assert resp.headers["Repr-Digest"].startswith("sha-256=:")
    if case.status == 200:
        assert body == case.blob
    elif case.multipart:
        parts = _parse_multipart(resp.headers["Content-Type"], body)
        assert [p[1] for p in parts] == [case.blob[a : b + 1] for a, b in case.ranges]
        assert int(resp.headers["Content-Length"]) == len(body)
    else:
        ((a, b),) = case.ranges
        assert body == case.blob[a : b + 1]


# -- content coding (server/coding.py) -------------------------------------------------------
async def _mlp(client: Any) -> dict[str, Any]:
    m = await (await client.get("/scenes/demo")).json()
    return dict(m["assets"]["mlp"])


def _digest(data: bytes) -> str:
    return "sha-256=:" + base64.b64encode(hashlib.sha256(data).digest()).decode() + ":"


async def test_json_blobs_go_out_gzipd_to_clients_that_accept_it(blob_client: Any) -> None:
    a = await _mlp(blob_client)
    plain = await blob_client.get(a["url"], headers={"Accept-Encoding": "identity"})
    content = await plain.read()
    assert hashlib.sha256(content).hexdigest() == a["sha256"]
    assert plain.headers["Vary"] == "Accept-Encoding"  # identity too: caches must tell
    assert "Content-Encoding" not in plain.headers
    assert plain.headers["ETag"] == f'"{a["sha256"]}"'
    resp = await blob_client.get(
        a["url"], headers={"Accept-Encoding": "gzip, deflate, br"}, auto_decompress=False
    )
    assert resp.status == 200
    coded = await resp.read()
    assert resp.headers["Content-Encoding"] == "gzip"
    assert resp.headers["Vary"] == "Accept-Encoding"
    assert resp.headers["Content-Type"] == "application/json"
    assert int(resp.headers["Content-Length"]) == len(coded) < len(content)
    assert gzip.decompress(coded) == content
    # its own strong validator and the digest of the coded bytes (RFC 9110 §8.8.3, 9530)
    assert resp.headers["ETag"] == f'"{a["sha256"]}.gz"'
    assert resp.headers["Repr-Digest"] == _digest(coded)
    assert resp.headers["Cache-Control"] == plain.headers["Cache-Control"]
    assert resp.headers["Access-Control-Allow-Origin"] == "*"
    # the same bytes every time (and on every server: no timestamp in the header)
    again = await blob_client.get(
        a["url"], headers={"Accept-Encoding": "gzip"}, auto_decompress=False
    )
    assert await again.read() == coded
    head = await blob_client.head(a["url"], headers={"Accept-Encoding": "gzip"})
    for key in ("ETag", "Content-Length", "Content-Encoding", "Repr-Digest", "Vary"):
        assert head.headers[key] == resp.headers[key]
    metrics = await (await blob_client.get("/metrics")).text()
    assert 'nerfhub_coded_responses_total{coding="gzip",route="assets"} 3' in metrics


async def test_coded_blobs_revalidate_by_their_own_etag(client: Any) -> None:
    a = await _mlp(client)
    gz = {"Accept-Encoding": "gzip"}
    ok = await client.get(a["url"], headers={**gz, "If-None-Match": f'"{a["sha256"]}.gz"'})
    assert ok.status == 304
    assert ok.headers["ETag"] == f'"{a["sha256"]}.gz"'
    assert ok.headers["Vary"] == "Accept-Encoding"
    # the identity validator names the other representation: the gzip one is sent in full
    other = await client.get(a["url"], headers={**gz, "If-None-Match": f'"{a["sha256"]}"'})
    assert other.status == 200
    assert other.headers["Content-Encoding"] == "gzip"
    # and an identity request revalidates with the identity tag
    plain = await client.get(
        a["url"], headers={"Accept-Encoding": "identity", "If-None-Match": f'"{a["sha256"]}"'}
    )
    assert plain.status == 304
    assert plain.headers["Vary"] == "Accept-Encoding"
    bad = await client.get(a["url"], headers={**gz, "If-Match": f'"{a["sha256"]}"'})
    assert bad.status == 412


@pytest.mark.parametrize(
    "headers",
    [
        {},  # no Accept-Encoding: identity
        {"Accept-Encoding": "gzip;q=0"},
        {"Accept-Encoding": "gzip;q=0.2"},  # identity preferred
        {"Accept-Encoding": "gzip;q=7"},  # malformed: ignored
        {"Accept-Encoding": "deflate, br"},
    ],
    ids=["absent", "q0", "identity-preferred", "malformed", "other-codings"],
)
async def test_identity_where_gzip_is_not_wanted(client: Any, headers: dict[str, str]) -> None:
    a = await _mlp(client)
    resp = await client.get(a["url"], headers=headers, skip_auto_headers=["Accept-Encoding"])
    assert resp.status == 200
    assert "Content-Encoding" not in resp.headers
    assert len(await resp.read()) == a["size"] == int(resp.headers["Content-Length"])
    assert resp.headers["Vary"] == "Accept-Encoding"


async def test_ranges_of_a_json_blob_are_identity_bytes(client: Any) -> None:
    a = await _mlp(client)
    plain = await (await client.get(a["url"], headers={"Accept-Encoding": "identity"})).read()
    gz = {"Accept-Encoding": "gzip"}
    part = await client.get(a["url"], headers={**gz, "Range": "bytes=10-29"})
    assert part.status == 206
    assert "Content-Encoding" not in part.headers
    assert part.headers["Content-Range"] == f"bytes 10-29/{a['size']}"
    assert await part.read() == plain[10:30]
    assert part.headers["Vary"] == "Accept-Encoding"


async def test_content_coding_can_be_switched_off(aiohttp_client: Any, settings: Settings) -> None:
    client = await aiohttp_client(create_app(replace(settings, content_coding=False)))
    a = await _mlp(client)
    resp = await client.get(a["url"], headers={"Accept-Encoding": "gzip"}, auto_decompress=False)
    assert "Content-Encoding" not in resp.headers
    assert "Vary" not in resp.headers
    assert len(await resp.read()) == a["size"]


async def test_binary_blobs_are_never_coded(client: Any) -> None:
    m = await (await client.get("/scenes/demo")).json()
    for role in ("geometry", "feat0", "feat1"):
        resp = await client.get(
            m["assets"][role]["url"], headers={"Accept-Encoding": "gzip"}, auto_decompress=False
        )
        assert "Content-Encoding" not in resp.headers, role
        assert "Vary" not in resp.headers, role
        assert len(await resp.read()) == m["assets"][role]["size"]


async def test_other_methods_on_assets_are_405(client: Any) -> None:
    resp = await client.post(f"/assets/{CASES[0].etag.strip(chr(34))}", data=b"x")
    assert resp.status == 405
    assert "GET" in resp.headers["Allow"]
    assert (await resp.json())["error"]["status"] == 405


async def test_head_matches_get_headers(client: Any) -> None:
    sha = CASES[0].etag.strip('"')
    get = await client.get(f"/assets/{sha}")
    head = await client.head(f"/assets/{sha}")
    for key in ("ETag", "Content-Length", "Content-Type", "Cache-Control", "Repr-Digest"):
        assert head.headers[key] == get.headers[key]


async def test_cors_preflight(client: Any) -> None:
    resp = await client.options(
        "/scenes/demo",
        headers={
            "Origin": "http://example.org",
            "Access-Control-Request-Method": "GET",
            "Access-Control-Request-Headers": "nerf-device-class",
        },
    )
    assert resp.status == 204
    assert "NeRF-Device-Class" in resp.headers["Access-Control-Allow-Headers"]


# -- the LUT endpoint -------------------------------------------------------------------------
REPORT = {
    "scene_type": "synthetic",
    "fps": {"16": 60.0, "32": 40.0},
    "duration_s": 20.0,
    "canvas": [800, 800],
    "user_agent": "test",
}


async def test_lut_report_changes_the_critical_width(client: Any) -> None:
    before = await (await client.get("/scenes/demo?device=phone-a")).json()
    assert before["decision"]["benchmark_wanted"] is True
    resp = await client.post("/api/lut/phone-a", json=REPORT)
    assert resp.status == 200, await resp.text()
    assert (await resp.json())["accepted"] is True
    after = await (await client.get("/scenes/demo?device=phone-a&fps=30")).json()
    assert after["decision"]["critical_width"] == 32
    assert after["decision"]["benchmark_wanted"] is False


@pytest.mark.parametrize(
    ("body", "content_type", "status"),
    [
        (b"{not json", "application/json", 400),
        (json.dumps({**REPORT, "fps": {"16": -1}}).encode(), "application/json", 400),
        (json.dumps(REPORT).encode(), "text/plain", 400),
        (b"[" + b"1," * 40000 + b"1]", "application/json", 413),
    ],
)
async def test_bad_lut_reports(client: Any, body: bytes, content_type: str, status: int) -> None:
    resp = await client.post("/api/lut/phone-b", data=body, headers={"Content-Type": content_type})
    assert resp.status in (status, 400), await resp.text()
    assert resp.status < 500
    assert "error" in await resp.json()


async def test_lut_reports_are_rate_limited(client: Any) -> None:
    statuses = [(await client.post("/api/lut/phone-c", json=REPORT)).status for _ in range(8)]
    assert statuses[:6] == [200] * 6
    assert statuses[-1] == 429


# -- admin, health, metrics ----------------------------------------------------------------
async def test_admin_needs_the_bearer_token(client: Any) -> None:
    assert (await client.get("/admin/cache")).status == 401
    wrong = await client.get("/admin/cache", headers={"Authorization": "Bearer nope"})
    assert wrong.status == 403
    ok = await client.get("/admin/cache", headers={"Authorization": f"Bearer {TOKEN}"})
    assert ok.status == 200
    assert (await ok.json())["mode"] == "origin"


def test_generated_admin_token_file_is_private(
    store: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from nerfhub.server.app import create_app
    from nerfhub.server.state import TOKEN as TOKEN_KEY

    monkeypatch.delenv("NERFHUB_ADMIN_TOKEN", raising=False)
    app = create_app(Settings(store=store))
    path = store / "admin-token"
    assert path.stat().st_mode & 0o777 == 0o600
    assert path.read_text().strip() == app[TOKEN_KEY]
    assert len(app[TOKEN_KEY]) >= 32


async def test_health_and_metrics(client: Any) -> None:
    assert (await (await client.get("/healthz")).json())["status"] == "ok"
    await client.get("/scenes/demo")
    text = await (await client.get("/metrics")).text()
    assert "# TYPE nerfhub_negotiations_total counter" in text
    assert 'nerfhub_requests_total{route="scene",status="200"} 1' in text


def test_settings_are_validated(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="exactly one"):
        Settings().validate()
    with pytest.raises(InputError, match="no such store"):
        Settings(store=tmp_path / "missing").validate()
    with pytest.raises(InputError, match="cache-dir"):
        Settings(origin="http://127.0.0.1:1").validate()


# -- the event loop never blocks -------------------------------------------------------------
async def test_handlers_do_not_block_the_event_loop(
    client: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Slow every disk primitive the handlers use; a handler calling one on the loop
    would stall the ticker for that long."""
    from nerfhub.cache import catalog, store

    monkeypatch.setattr(store.BlobStore, "path", slowed(store.BlobStore.path))
    monkeypatch.setattr(catalog.Catalogs, "get", slowed(catalog.Catalogs.get))
    monkeypatch.setattr(catalog.Catalogs, "names", slowed(catalog.Catalogs.names))
    sha = CASES[0].etag.strip('"')
    stall = await longest_stall(
        asyncio.gather(
            client.get("/scenes"), client.get(f"/assets/{sha}"), client.get("/scenes/demo?fps=60")
        )
    )
    assert stall < 0.2, stall


async def test_cameras_of_the_current_catalog(client: Any) -> None:
    manifest = await (await client.get("/scenes/demo")).json()
    resp = await client.get(manifest["cameras"])
    assert resp.status == 200
    doc = await resp.json()
    assert doc["scene"] == "demo"
    assert {"split", "index", "c2w", "fx", "width"} <= set(doc["cameras"][0])
    again = await client.get(manifest["cameras"], headers={"If-None-Match": resp.headers["ETag"]})
    assert again.status == 304
    assert (await client.get("/scenes/nope/cameras")).status == 404
    assert (await client.get("/scenes/demo/cameras?x=1")).status == 400


async def test_cameras_of_one_view(client: Any) -> None:
    """``?view=SPLIT:INDEX``: only that camera (a deep link's first frame needs no other)."""
    every = await (await client.get("/scenes/demo/cameras")).json()
    want = next(c for c in every["cameras"] if c["split"] == "test" and c["index"] == 0)
    resp = await client.get("/scenes/demo/cameras?view=test:0")
    assert resp.status == 200
    assert (await resp.json())["cameras"] == [want]
    whole = await client.get("/scenes/demo/cameras")
    assert resp.headers["ETag"] != whole.headers["ETag"]
    again = await client.get(
        "/scenes/demo/cameras?view=test:0", headers={"If-None-Match": resp.headers["ETag"]}
    )
    assert again.status == 304
    missing = await client.get("/scenes/demo/cameras?view=test:999")
    assert missing.status == 404
    assert "test:999" in (await missing.json())["error"]["message"]
    for bad in ("test", "test:x", "TEST:0", "test:0&view=test:1", "test:0&x=1"):
        r = await client.get(f"/scenes/demo/cameras?view={bad}")
        assert r.status == 400, bad
        assert "view" in (await r.json())["error"]["message"] or "x" in bad


async def test_a_blob_removed_from_the_store_is_404_not_500(
    aiohttp_client: Any, settings: Settings, store: Path
) -> None:
    client = await aiohttp_client(create_app(replace(settings, inline_blob_bytes=0)))
    sha = BlobStore(store).put(b"swept soon" * 100)
    assert (await client.get(f"/assets/{sha}")).status == 200  # now in the origin's index
    BlobStore(store).path(sha).unlink()
    resp = await client.get(f"/assets/{sha}")
    assert resp.status == 404
    assert "error" in await resp.json()
