"""Serving faults on the loopback topology (issue 8 §3), each with the figure it prints.

* the origin killed: the front cache and the edges keep serving every cached blob and the
  last catalog;
* an edge killed with SIGKILL in the middle of a slow fill, then restarted: the client
  never holds a complete-looking partial blob, neither the edge nor the front cache keeps
  one, and the blob is served whole afterwards;
* a corrupted origin store blob and a corrupted edge cache blob: detected by hash, never
  served, reported (origin) or fetched again (edge).

Run with ``-s`` to see the figures (``FIGURE ...`` lines).
"""

from __future__ import annotations

import hashlib
import http.client
import json
import os
import time
from pathlib import Path
from typing import Any

import diskcache
import pytest

from nerfhub.cache.schema import catalog_blobs
from nerfhub.cache.store import BlobStore
from tests.deploy.conftest import BIG, build_store, need_varnish
from tests.deploy.topology import Topology, request, topology


def figure(name: str, **values: object) -> None:
    print(f"FIGURE {name}: " + json.dumps(values, sort_keys=True))


def get(port: int, path: str, headers: dict[str, str] | None = None) -> Any:
    return request(port, path, headers=headers)


def sha_ok(body: bytes, sha: str) -> bool:
    return hashlib.sha256(body).hexdigest() == sha


def edge_stats(t: Topology, i: int) -> dict[str, Any]:
    return dict(t.admin(t.edges[i], "/admin/cache").json())


@pytest.fixture
def fresh_store(tmp_path: Path) -> tuple[Path, dict[str, Any]]:
    need_varnish()
    root = tmp_path / "store"
    return root, build_store(root)


# -- the origin goes away -------------------------------------------------------------------
def test_origin_killed_edges_and_front_keep_serving(
    tmp_path: Path, fresh_store: tuple[Path, dict[str, Any]]
) -> None:
    store, put = fresh_store
    blobs = [*sorted(catalog_blobs(put["demo"])), put["big_sha"]]
    contexts = [{}, {"NeRF-FPS-Target": "60"}, {"NeRF-Device-Class": "fast-gpu"}]
    with topology(tmp_path / "run", store) as t:
        for sha in blobs:
            assert get(t.varnish.port, f"/assets/{sha}").status == 200
        manifests = {}
        for ctx in contexts:
            resp = get(t.varnish.port, "/scenes/demo", ctx)
            assert resp.status == 200
            manifests[json.dumps(ctx)] = resp.json()
        assert get(t.varnish.port, "/scenes").status == 200

        t.origin.kill9()
        time.sleep(2.5)  # past the edges' catalog ttl (2 s): they must revalidate now

        # 1. the front cache alone
        front_ok = sum(
            sha_ok(r.body, sha)
            for sha in blobs
            if (r := get(t.varnish.port, f"/assets/{sha}")).status == 200
        )
        # 2. the edges alone: everything banned from the front cache first
        ban = request(t.varnish.port, "/", "BAN", {"NeRF-Ban-Path": "^/"})
        assert ban.status == 200
        edge_ok = 0
        for sha in blobs:
            r = get(t.varnish.port, f"/assets/{sha}")
            assert r.headers["x-cache"] == "MISS"
            edge_ok += r.status == 200 and sha_ok(r.body, sha)
        same = 0
        for ctx in contexts:
            r = get(t.varnish.port, "/scenes/demo", ctx)
            assert (r.status, r.headers["x-cache"]) == (200, "MISS")
            same += r.json() == manifests[json.dumps(ctx)]
        # 3. each edge directly: the last catalog negotiates
        direct = [get(e.port, "/scenes/demo").status for e in t.edges]
        stale = sum(edge_stats(t, i)["stale_served"] for i in range(2))
        # a blob no one cached cannot be had: a clear 5xx, nothing hangs
        missing = get(t.varnish.port, f"/assets/{hashlib.sha256(b'never cached').hexdigest()}")
    figure(
        "origin-down",
        blobs=len(blobs),
        served_by_front=front_ok,
        served_by_edges=edge_ok,
        manifests_same=same,
        edge_stale_catalogs_served=stale,
        uncached_blob_status=missing.status,
    )
    assert front_ok == edge_ok == len(blobs)
    assert same == len(contexts)
    assert direct == [200, 200]
    assert stale > 0
    assert missing.status in (502, 503)
    assert "error" in missing.json()


# -- an edge dies in the middle of a fill ---------------------------------------------------
def _partials(t: Topology, i: int) -> list[Path]:
    return sorted((t.run / f"edge{i + 1}" / "partial").glob("*"))


def _cached(t: Topology, i: int, sha: str) -> bool:
    with diskcache.Cache(str(t.run / f"edge{i + 1}" / "blobs")) as cache:
        return sha in cache


def test_edge_killed_mid_fill_leaves_no_partial_blob(
    tmp_path: Path, fresh_store: tuple[Path, dict[str, Any]]
) -> None:
    store, put = fresh_store
    sha = str(put["big_sha"])
    path = f"/assets/{sha}"
    with topology(tmp_path / "run", store, proxy_bps=256 * 1024) as t:
        conn = http.client.HTTPConnection("127.0.0.1", t.varnish.port, timeout=30)
        conn.request("GET", path)
        resp = conn.getresponse()
        assert resp.status == 200
        assert resp.getheader("Content-Length") == str(BIG)
        got = resp.read(300 * 1024)
        filling = [i for i in range(2) if _partials(t, i)]
        assert len(filling) == 1, "exactly one edge fills the blob"
        victim = filling[0]
        written = _partials(t, victim)[0].stat().st_size
        t.edges[victim].kill9()
        try:
            while chunk := resp.read(64 * 1024):
                got += chunk
            truncated = len(got) < BIG
        except (http.client.IncompleteRead, ConnectionError):
            truncated = True
        finally:
            conn.close()
        left_on_disk = len(_partials(t, victim))
        kept_by_dead_edge = _cached(t, victim, sha)

        # the front cache kept nothing: the next request is a fresh fill, by the other edge
        t.throttle(0)
        again = get(t.varnish.port, path)
        assert again.status == 200
        assert again.headers["x-cache"] == "MISS"
        assert sha_ok(again.body, sha)

        # the dead edge restarts on its cache folder: the partial file is gone, the blob
        # was never kept, and it is fetched whole again
        t.edges[victim].start()
        partials_after_restart = len(_partials(t, victim))
        kept_after_restart = _cached(t, victim, sha)
        direct = get(t.edges[victim].port, path)
        assert direct.status == 200
        assert sha_ok(direct.body, sha)
        fetches = edge_stats(t, victim)["origin_fetches"]
    figure(
        "edge-kill9-mid-fill",
        blob_bytes=BIG,
        edge_had_written=written,
        client_received_before_cut=len(got),
        partial_files_left_by_crash=left_on_disk,
        partial_files_after_restart=partials_after_restart,
        kept_partial=kept_by_dead_edge or kept_after_restart,
    )
    assert truncated, "the client must see a cut transfer, never a clean end"
    assert len(got) < BIG
    assert 0 < written < BIG
    assert not kept_by_dead_edge
    assert partials_after_restart == 0
    assert not kept_after_restart
    assert fetches == 1


# -- corruption -----------------------------------------------------------------------------
def _flip(path: Path, at: int = 0) -> bytes:
    """Flip one byte of ``path`` in place (same size); the original bytes."""
    os.chmod(path, 0o644)
    data = path.read_bytes()
    bad = bytearray(data)
    bad[at] ^= 0xFF
    with open(path, "r+b") as fh:
        fh.write(bad)
    return data


def test_corrupt_store_blob_is_never_served(
    tmp_path: Path, fresh_store: tuple[Path, dict[str, Any]]
) -> None:
    store, put = fresh_store
    blobs = BlobStore(store)
    small = sorted(catalog_blobs(put["demo"]))  # all small (answered from memory)
    cold, warm_small = small[0], small[1]
    big = str(put["big_sha"])
    with topology(tmp_path / "run", store) as t:
        # served once, so the origin holds them verified
        for sha in (warm_small, big):
            assert get(t.origin.port, f"/assets/{sha}").status == 200
        originals = {sha: _flip(blobs.path(sha), at=7) for sha in (cold, warm_small, big)}
        time.sleep(1.1)  # a small blob's file is re-checked at most once a second
        statuses = {}
        for sha in (cold, warm_small, big):
            direct = get(t.origin.port, f"/assets/{sha}")
            via_edge = get(t.edges[0].port, f"/assets/{sha}")
            via_front = [get(t.varnish.port, f"/assets/{sha}") for _ in range(2)]
            statuses[sha[:8]] = [direct.status, via_edge.status, *(r.status for r in via_front)]
            assert direct.status == 500
            assert "does not match its sha256" in direct.json()["error"]["message"]
            assert via_edge.status == 502
            for r in via_front:
                assert r.status >= 500
                assert r.headers.get("x-cache") != "HIT"
                assert not sha_ok(r.body, sha) or r.status != 200
        report = t.admin(t.origin, "/admin/cache").json()
        edge_entries = [edge_stats(t, i)["entries"] for i in range(2)]
        # restored: served again, after one more hash
        for sha, data in originals.items():
            blobs.path(sha).write_bytes(data)
        restored = [get(t.varnish.port, f"/assets/{sha}") for sha in originals]
    figure(
        "corrupt-store-blob",
        corrupted=3,
        statuses_origin_edge_front_front=statuses,
        origin_corrupt_detected=report["corrupt_detected"],
        edge_entries=edge_entries,
        restored_ok=sum(r.status == 200 for r in restored),
    )
    assert report["corrupt_detected"] == 3
    assert set(report["corrupt"]) == set(originals)
    assert edge_entries == [0, 0]
    assert [r.status for r in restored] == [200, 200, 200]
    assert all(sha_ok(r.body, sha) for r, sha in zip(restored, originals, strict=True))


def _cache_file(t: Topology, i: int, data: bytes) -> Path:
    for p in (t.run / f"edge{i + 1}" / "blobs").rglob("*.val"):
        if p.stat().st_size == len(data) and p.read_bytes() == data:
            return p
    raise AssertionError("blob not found in the edge cache")


def test_corrupt_edge_cache_blob_is_detected_and_refetched(
    tmp_path: Path, fresh_store: tuple[Path, dict[str, Any]]
) -> None:
    store, put = fresh_store
    big, data = str(put["big_sha"]), bytes(put["big"])  # type: ignore[call-overload]
    small = sorted(catalog_blobs(put["demo"]))[0]
    small_data = BlobStore(store).path(small).read_bytes()
    with topology(tmp_path / "run", store) as t:
        for sha in (big, small):
            assert get(t.edges[0].port, f"/assets/{sha}").status == 200
            assert get(t.varnish.port, f"/assets/{sha}").status == 200
        _flip(_cache_file(t, 0, data), at=BIG // 2)
        _flip(_cache_file(t, 0, small_data), at=3)
        before = edge_stats(t, 0)
        served = [get(t.edges[0].port, f"/assets/{sha}") for sha in (big, small)]
        after = edge_stats(t, 0)
        # the front cache holds its own (good) copies; purged, it refills from the edges
        for sha in (big, small):
            assert request(t.varnish.port, f"/assets/{sha}", "PURGE").status == 200
        front = [get(t.varnish.port, f"/assets/{sha}") for sha in (big, small)]
    figure(
        "corrupt-edge-cache-blob",
        corrupted=2,
        served_intact=sum(
            r.status == 200 and sha_ok(r.body, s) for r, s in zip(served, (big, small), strict=True)
        ),
        corrupt_detected=after["corrupt_detected"] - before["corrupt_detected"],
        refetched=after["origin_fetches"] - before["origin_fetches"],
    )
    assert [r.status for r in served] == [200, 200]
    assert sha_ok(served[0].body, big)
    assert sha_ok(served[1].body, small)
    assert after["corrupt_detected"] - before["corrupt_detected"] == 2
    assert after["origin_fetches"] - before["origin_fetches"] == 2
    assert all(r.status == 200 for r in front)
    assert sha_ok(front[0].body, big)
    assert sha_ok(front[1].body, small)
