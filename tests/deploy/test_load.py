"""A bounded load through the front cache (issue 8 §3): loopback only, a fixed duration.

An in-process aiohttp client keeps :data:`CONCURRENCY` requests in flight for
:data:`DURATION_S` seconds against Varnish: the demo scene's blobs and a 2 MiB blob (each
body checked against its sha256) and manifests of a few contexts. It prints requests/s,
the blob hit ratio (from the ``X-Cache`` of every answer, and Varnish's own counters) and
the errors, and requires zero errors and a blob hit ratio above 0.9.
"""

from __future__ import annotations

import asyncio
import hashlib
import json
import random
import time
from pathlib import Path
from typing import Any

import aiohttp

from nerfhub.cache.schema import catalog_blobs
from tests.deploy.conftest import build_store, need_varnish
from tests.deploy.topology import topology, varnish_counters

DURATION_S = 10.0
CONCURRENCY = 16
CONTEXTS = [
    {},
    {"NeRF-FPS-Target": "60"},
    {"NeRF-Device-Class": "fast-gpu", "NeRF-Quality-Tolerance": "1"},
    {"NeRF-Device-Class": "slow-phone"},
    {"Downlink": "2", "RTT": "150"},
    {"Save-Data": "on"},
]


async def _load(port: int, blobs: list[str], big: str) -> dict[str, Any]:
    base = f"http://127.0.0.1:{port}"
    rng = random.Random(8)
    stats = {"requests": 0, "errors": 0, "blob": 0, "blob_hits": 0, "manifest": 0, "bytes": 0}
    errors: list[str] = []
    deadline = time.monotonic() + DURATION_S

    async def one(session: aiohttp.ClientSession) -> None:
        roll = rng.random()
        if roll < 0.2:
            url, headers, sha = f"{base}/scenes/demo", rng.choice(CONTEXTS), None
        else:
            sha = big if roll < 0.22 else rng.choice(blobs)
            url, headers = f"{base}/assets/{sha}", {}
        try:
            async with session.get(url, headers=headers) as r:
                body = await r.read()
                ok = r.status == 200 and (sha is None or hashlib.sha256(body).hexdigest() == sha)
                if sha is not None:
                    stats["blob"] += 1
                    stats["blob_hits"] += r.headers.get("X-Cache") == "HIT"
                else:
                    stats["manifest"] += 1
                stats["bytes"] += len(body)
        except (aiohttp.ClientError, TimeoutError) as exc:
            ok = False
            errors.append(repr(exc))
        stats["requests"] += 1
        if not ok:
            stats["errors"] += 1

    async def worker(session: aiohttp.ClientSession) -> None:
        while time.monotonic() < deadline:
            await one(session)

    connector = aiohttp.TCPConnector(limit=CONCURRENCY)
    timeout = aiohttp.ClientTimeout(total=30)
    async with aiohttp.ClientSession(connector=connector, timeout=timeout) as session:
        start = time.monotonic()
        await asyncio.gather(*(worker(session) for _ in range(CONCURRENCY)))
        stats["seconds"] = time.monotonic() - start
    stats["first_errors"] = errors[:3]
    return stats


def test_bounded_load_through_the_front_cache(tmp_path: Path) -> None:
    need_varnish()
    store = tmp_path / "store"
    put = build_store(store)
    blobs = sorted(catalog_blobs(put["demo"]))  # type: ignore[arg-type]
    with topology(tmp_path / "run", store) as t:
        before = varnish_counters(t.run)
        stats = asyncio.run(_load(t.varnish.port, blobs, str(put["big_sha"])))
        after = varnish_counters(t.run)
        edge_fetches = sum(t.admin(e, "/admin/cache").json()["origin_fetches"] for e in t.edges)
    hits = after["cache_hit"] - before["cache_hit"]
    misses = after["cache_miss"] - before["cache_miss"]
    figure = {
        "duration_s": round(stats["seconds"], 2),
        "concurrency": CONCURRENCY,
        "requests": stats["requests"],
        "requests_per_s": round(stats["requests"] / stats["seconds"]),
        "mbytes_per_s": round(stats["bytes"] / stats["seconds"] / 1e6, 1),
        "errors": stats["errors"],
        "blob_requests": stats["blob"],
        "blob_hit_ratio": round(stats["blob_hits"] / max(stats["blob"], 1), 4),
        "manifest_requests": stats["manifest"],
        "varnish_hit_ratio": round(hits / max(hits + misses, 1), 4),
        "edge_origin_fetches": edge_fetches,
    }
    print("FIGURE front-cache-load: " + json.dumps(figure, sort_keys=True))
    assert stats["errors"] == 0, stats["first_errors"]
    assert stats["blob"] > 1000
    assert figure["blob_hit_ratio"] > 0.9
    assert edge_fetches <= len(blobs) + 1  # each blob filled once, by one edge
