"""Varnish (deploy/varnish/nerfhub.vcl) in front of two edges and an origin, on loopback.

Blobs: cached once, immutable, and every GET/HEAD row of the RFC 9110 table answered right
through the front cache, cold and warm. Manifests: the context normalized into the
server's buckets, so equivalent contexts share one object and every answer equals what an
edge says to the same raw request. Invalidation: PURGE / BAN from the ACL, 403 from
elsewhere; the edges' own purge.
"""

from __future__ import annotations

import hashlib
import json
import random
import subprocess
from typing import Any
from urllib.parse import urlencode

import pytest

from tests.deploy.topology import VARNISHD, VCL_DIR, Response, Topology, request
from tests.server.test_app import SERVED, _parse_multipart
from tests.server.test_conditional import SHA, Case

# the fixtures come from tests/deploy/conftest.py


def front_get(
    t: Topology, path: str, headers: dict[str, str] | None = None, method: str = "GET"
) -> Response:
    return request(t.varnish.port, path, method, headers)


def purge(t: Topology, path: str, source: str | None = None) -> Response:
    return request(t.varnish.port, path, "PURGE", source=source)


def edge_counts(t: Topology) -> dict[str, int]:
    total: dict[str, int] = {}
    for edge in t.edges:
        for k, v in t.admin(edge, "/admin/cache").json().items():
            if isinstance(v, int):
                total[k] = total.get(k, 0) + v
    return total


def test_the_committed_vcl_compiles_with_the_sample_backends(tmp_path: Any) -> None:
    """deploy/varnish as shipped (the tests run it with generated backends)."""
    if VARNISHD is None:
        pytest.skip("varnishd is not installed (scripts/setup.sh --browser installs it)")
    res = subprocess.run(
        [
            VARNISHD,
            "-C",
            "-n",
            str(tmp_path / "n"),
            "-p",
            f"vcl_path={VCL_DIR}",
            "-f",
            str(VCL_DIR / "nerfhub.vcl"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 0, res.stderr[-2000:]


# -- blobs --------------------------------------------------------------------------------
def test_a_blob_is_fetched_once_and_then_served_by_the_front_cache(
    front: Topology, deploy_store: Any
) -> None:
    sha = deploy_store[1]["big_sha"]
    for edge in front.edges:  # cold everywhere, whatever ran before
        assert front.admin(edge, "/admin/cache/purge", {"blob": sha}).status == 200
    assert purge(front, f"/assets/{sha}").status == 200
    before = edge_counts(front)
    first = front_get(front, f"/assets/{sha}")
    second = front_get(front, f"/assets/{sha}")
    assert (first.status, second.status) == (200, 200)
    assert hashlib.sha256(first.body).hexdigest() == sha == hashlib.sha256(second.body).hexdigest()
    assert (first.headers["x-cache"], second.headers["x-cache"]) == ("MISS", "HIT")
    assert second.headers["cache-control"] == "public, max-age=31536000, immutable"
    assert second.headers["etag"] == f'"{sha}"'
    after = edge_counts(front)
    assert after["misses"] - before["misses"] == 1  # one edge filled it, once


@pytest.mark.parametrize("cold", [True, False], ids=["miss", "hit"])
@pytest.mark.parametrize("case", SERVED, ids=[c.name for c in SERVED])
def test_blob_requests_follow_rfc9110_through_the_front_cache(
    front: Topology, case: Case, cold: bool
) -> None:
    """Every GET/HEAD row of the table: on a front-cache miss (purged first) and a hit."""
    sha = case.etag.strip('"')
    path = f"/assets/{sha}"
    if cold:
        assert purge(front, path).status == 200
    else:
        front_get(front, path)
    resp = front_get(front, path, case.headers, case.method)
    assert resp.status == case.status, (case.name, resp.headers.get("x-cache"))
    for key, value in case.response_headers.items():
        assert resp.headers.get(key.lower()) == value, (case.name, key, resp.headers)
    if case.method == "HEAD":
        assert resp.body == b""
    elif case.status == 200:
        assert resp.body == case.blob
    elif case.status == 206 and case.multipart:
        parts = _parse_multipart(resp.headers["content-type"], resp.body)
        assert [p[1] for p in parts] == [case.blob[a : b + 1] for a, b in case.ranges]
    elif case.status == 206:
        ((a, b),) = case.ranges
        assert resp.body == case.blob[a : b + 1]
        assert resp.headers["content-length"] == str(b - a + 1)


# -- manifests ----------------------------------------------------------------------------
HEADER = {
    "device": "NeRF-Device-Class",
    "qtol": "NeRF-Quality-Tolerance",
    "fps": "NeRF-FPS-Target",
}
HINTS = ("Save-Data", "Downlink", "RTT", "ECT", "Device-Memory")


def as_request(ctx: dict[str, str], query: bool) -> tuple[str, dict[str, str]]:
    """A raw context as a URL and headers: device/qtol/fps as query params or headers."""
    params = {k: v for k, v in ctx.items() if k in HEADER and query}
    headers = {HEADER[k]: v for k, v in ctx.items() if k in HEADER and not query}
    headers.update({k: v for k, v in ctx.items() if k in HINTS})
    path = "/scenes/demo" + (("?" + urlencode(params)) if params else "")
    return path, headers


VALUES: dict[str, list[str | None]] = {
    "device": [None, "fast-gpu", "FAST-GPU", "slow-phone", "no-table-1"],
    "qtol": [
        None,
        "0",
        "0.4",
        "0.5",
        "0.99",
        "1",
        "1.5",
        "2",
        "2.9",
        "3",
        "4.99",
        "5",
        "9.9",
        "10",
        "55",
        "100",
    ],
    "fps": [
        None,
        "1",
        "15",
        "15.5",
        "24",
        "29.9",
        "30",
        "44",
        "45",
        "59",
        "60",
        "61",
        "90",
        "91",
        "120",
        "500",
        "1000",
    ],
    "Save-Data": [None, "on", "OFF", "On"],
    "Downlink": [None, "0.01", "0.05", "0.3", "1", "2.4", "2.5", "9", "10", "49", "50", "500"],
    "RTT": [None, "0", "50", "51", "100", "250", "3200", "9999"],
    "ECT": [None, "2g", "4G", "slow-2g", "3g"],
    "Device-Memory": [None, "0.1", "4", "8"],
}


def contexts() -> list[tuple[dict[str, str], bool]]:
    """Every value of every field alone, then 120 seeded random combinations; each with
    device/qtol/fps as headers or as query parameters."""
    out: list[tuple[dict[str, str], bool]] = []
    for name, values in VALUES.items():
        for v in values:
            if v is not None:
                out.append(({name: v}, len(out) % 2 == 0))
    rng = random.Random(8)
    for _ in range(120):
        ctx = {k: v for k, vs in VALUES.items() if (v := rng.choice(vs)) is not None}
        out.append((ctx, rng.random() < 0.5))
    return out


def test_every_context_gets_the_manifest_an_edge_gives_it(front: Topology) -> None:
    """Through the front cache, cold and then cached, each raw context gets exactly the
    manifest an edge negotiates for it, and the front cache's key is the server's."""
    assert purge(front, "/scenes/demo").status == 200
    keys: dict[str, bytes] = {}
    hits = 0
    for ctx, query in contexts():
        path, headers = as_request(ctx, query)
        direct = request(front.edges[0].port, path, headers=headers)
        assert direct.status == 200, (ctx, direct.body)
        for _ in range(2):
            via = front_get(front, path, headers)
            assert via.status == 200, (ctx, via.body)
            assert json.loads(via.body) == json.loads(direct.body), (ctx, query)
            assert via.headers["nerf-context"] == direct.headers["nerf-context"], ctx
            assert via.headers["etag"] == direct.headers["etag"]
            hits += via.headers["x-cache"] == "HIT"
        key = via.headers["nerf-context"]
        # one object per normalized context, whatever the raw spelling
        assert keys.setdefault(key, via.body) == via.body, (key, ctx)
    assert hits >= len(contexts())  # every second request, and more: equivalents share
    assert len(keys) > 50  # the table really spans many buckets
    assert len({json.loads(b)["variant"]["id"] for b in keys.values()}) > 1


@pytest.mark.parametrize(
    "group",
    [
        [
            ({"qtol": "1.3"}, True),
            ({"qtol": "1.9"}, False),
            ({"qtol": "1"}, False),
            ({"qtol": "1.0"}, True),
        ],
        [
            ({}, False),
            ({"qtol": "0", "fps": "30"}, True),
            ({"fps": "25"}, False),
            ({"Save-Data": "off"}, False),
        ],
        [({"device": "FAST-GPU", "fps": "50"}, False), ({"device": "fast-gpu", "fps": "60"}, True)],
        [
            ({"Downlink": "2.6", "RTT": "120", "ECT": "2g"}, False),
            ({"Downlink": "4", "RTT": "200"}, False),
        ],
    ],
    ids=["tolerance", "defaults", "device-and-fps", "network"],
)
def test_equivalent_contexts_share_one_cached_manifest(
    front: Topology, group: list[tuple[dict[str, str], bool]]
) -> None:
    assert purge(front, "/scenes/demo").status == 200
    seen = []
    for ctx, query in group:
        path, headers = as_request(ctx, query)
        seen.append(front_get(front, path, headers))
    assert [r.status for r in seen] == [200] * len(group)
    assert [r.headers["x-cache"] for r in seen] == ["MISS"] + ["HIT"] * (len(group) - 1)
    assert len({r.body for r in seen}) == 1
    assert len({r.headers["nerf-context"] for r in seen}) == 1


def test_the_manifest_keeps_its_vary_and_max_age_through_the_front_cache(front: Topology) -> None:
    resp = front_get(front, "/scenes/demo", {"NeRF-FPS-Target": "60"})
    assert resp.status == 200
    vary = [v.strip() for v in resp.headers["vary"].split(",")]
    assert {"NeRF-Device-Class", "NeRF-Quality-Tolerance", "NeRF-FPS-Target"} <= set(vary)
    assert resp.headers["cache-control"] == "public, max-age=60"


MALFORMED = [
    ("/scenes/demo?qtol=abc", {}),
    ("/scenes/demo?qtol=", {}),
    ("/scenes/demo?qtol=1&qtol=2", {}),
    ("/scenes/demo?bogus=1", {}),
    ("/scenes/demo?qtol", {}),
    ("/scenes/demo", {"NeRF-Quality-Tolerance": "100.5"}),
    ("/scenes/demo", {"NeRF-Quality-Tolerance": "-1"}),
    ("/scenes/demo", {"NeRF-FPS-Target": "0"}),
    ("/scenes/demo", {"NeRF-FPS-Target": "1001"}),
    ("/scenes/demo", {"NeRF-FPS-Target": "1e3"}),
    ("/scenes/demo", {"NeRF-Device-Class": "bad_class"}),
    ("/scenes/demo", {"NeRF-Device-Class": "-lead"}),
    ("/scenes/demo", {"Save-Data": "maybe"}),
    ("/scenes/demo", {"RTT": "1.5"}),
    ("/scenes/demo", {"Downlink": "fast"}),
    ("/scenes/demo", {"ECT": "5g"}),
    ("/scenes/demo", {"Device-Memory": "lots"}),
    ("/scenes/demo?variant=NOPE", {}),
    ("/scenes/demo?variant=no-such-variant", {}),
    ("/scenes/Bad%20Name", {}),
    ("/scenes/nosuchscene", {}),
]


@pytest.mark.parametrize(("path", "headers"), MALFORMED, ids=[f"{p}-{h}" for p, h in MALFORMED])
def test_malformed_contexts_get_the_edges_4xx_never_a_cached_manifest(
    front: Topology, path: str, headers: dict[str, str]
) -> None:
    assert front_get(front, "/scenes/demo").status == 200  # a manifest is cached
    direct = request(front.edges[0].port, path, headers=headers)
    for _ in range(2):
        via = front_get(front, path, headers)
        assert 400 <= via.status < 500
        assert via.status == direct.status
        assert via.headers["x-cache"] in ("PASS", "MISS")
        assert via.json()["error"]["status"] == via.status


def test_context_params_the_vcl_cannot_read_are_passed_and_answered_by_the_edge(
    front: Topology,
) -> None:
    path = "/scenes/demo?qtol=%31"  # "1", escaped: the edge decodes it
    via = front_get(front, path)
    direct = request(front.edges[0].port, path)
    assert via.status == direct.status == 200
    assert via.headers["x-cache"] == "PASS"
    assert json.loads(via.body) == json.loads(direct.body)


def test_a_client_cannot_choose_the_cache_key(front: Topology) -> None:
    assert purge(front, "/scenes/demo").status == 200
    a = front_get(front, "/scenes/demo", {"NeRF-Quality-Tolerance": "5"})
    b = front_get(front, "/scenes/demo", {"NeRF-Context": a.headers["nerf-context"]})
    assert b.headers["nerf-context"] != a.headers["nerf-context"]
    assert b.body != a.body


# -- invalidation -------------------------------------------------------------------------
def test_purge_drops_one_blob(front: Topology) -> None:
    path = f"/assets/{SHA}"
    front_get(front, path)
    assert front_get(front, path).headers["x-cache"] == "HIT"
    resp = purge(front, path)
    assert resp.status == 200
    assert resp.json() == {"status": 200, "result": "Purged"}
    assert front_get(front, path).headers["x-cache"] == "MISS"


def test_purge_and_ban_only_from_the_acl(front: Topology) -> None:
    path = f"/assets/{SHA}"
    front_get(front, path)
    denied = purge(front, path, source="127.0.0.2")  # loopback, outside the ACL
    assert denied.status == 403
    assert "purgers" in denied.json()["error"]["message"]
    ban = request(front.varnish.port, "/", "BAN", {"NeRF-Ban-Path": "^/"}, source="127.0.0.2")
    assert ban.status == 403
    assert front_get(front, path).headers["x-cache"] == "HIT"


def test_purging_a_scene_bans_all_its_manifests_and_nothing_else(front: Topology) -> None:
    contexts_ = [{}, {"NeRF-FPS-Target": "90"}, {"NeRF-Device-Class": "fast-gpu"}]
    for headers in contexts_:
        front_get(front, "/scenes/demo", headers)
        front_get(front, "/scenes/demo?variant=baseline", headers)
    front_get(front, "/scenes/demo/cameras")
    front_get(front, "/scenes/other.scene")
    front_get(front, "/scenes/other.scene/cameras")
    assert front_get(front, "/scenes/other.scene").headers["x-cache"] == "HIT"
    resp = purge(front, "/scenes/demo")
    assert resp.status == 200
    assert resp.json()["result"] == "Banned"
    for headers in contexts_:
        assert front_get(front, "/scenes/demo", headers).headers["x-cache"] == "MISS"
        assert (
            front_get(front, "/scenes/demo?variant=baseline", headers).headers["x-cache"] == "MISS"
        )
    assert front_get(front, "/scenes/demo/cameras").headers["x-cache"] == "MISS"
    assert front_get(front, "/scenes/other.scene").headers["x-cache"] == "HIT"
    assert front_get(front, "/scenes/other.scene/cameras").headers["x-cache"] == "HIT"
    assert purge(front, "/scenes/other.scene").status == 200
    assert front_get(front, "/scenes/other.scene").headers["x-cache"] == "MISS"


def test_ban_by_path_regex(front: Topology, deploy_store: Any) -> None:
    blobs = [f"/assets/{SHA}", f"/assets/{deploy_store[1]['big_sha']}"]
    for path in [*blobs, "/scenes/demo"]:
        front_get(front, path)
    resp = request(front.varnish.port, "/", "BAN", {"NeRF-Ban-Path": "^/assets/"})
    assert resp.status == 200
    for path in blobs:
        assert front_get(front, path).headers["x-cache"] == "MISS"
    assert front_get(front, "/scenes/demo").headers["x-cache"] == "HIT"


@pytest.mark.parametrize(
    "headers",
    [{}, {"NeRF-Ban-Path": "("}, {"NeRF-Ban-Path": '^/" || obj.status ~ .'}],
    ids=["missing", "bad-regex", "injection"],
)
def test_bad_bans_are_400(front: Topology, headers: dict[str, str]) -> None:
    resp = request(front.varnish.port, "/", "BAN", headers)
    assert resp.status == 400
    assert resp.json()["error"]["status"] == 400


def test_bad_scene_purge_is_400(front: Topology) -> None:
    assert purge(front, "/scenes/Bad!").status == 400


def test_edge_purge_then_front_purge_refetches_from_the_origin(front: Topology) -> None:
    """The two levels are purged separately: POST /admin/cache/purge on each edge (bearer
    token, docs/serving.md), PURGE on the front cache."""
    path = f"/assets/{SHA}"
    front_get(front, path)
    for edge in front.edges:
        resp = front.admin(edge, "/admin/cache/purge", {"blob": SHA})
        assert resp.status == 200
    before = edge_counts(front)["origin_fetches"]
    assert front_get(front, path).headers["x-cache"] == "HIT"  # the front still has it
    assert purge(front, path).status == 200
    again = front_get(front, path)
    assert (again.status, again.headers["x-cache"]) == (200, "MISS")
    assert edge_counts(front)["origin_fetches"] == before + 1


def test_admin_and_reports_pass_through_uncached(front: Topology) -> None:
    for _ in range(2):
        resp = request(
            front.varnish.port,
            "/admin/cache",
            headers={"Authorization": "Bearer wrong-token-0123456789"},
        )
        assert resp.status == 403
        assert resp.headers["x-cache"] == "PASS"
    assert front_get(front, "/healthz").headers["x-cache"] in ("PASS", "MISS")
    body = json.dumps({"scene_type": "synthetic", "fps": "nope"}).encode()
    resp = request(
        front.varnish.port, "/api/lut/fast-gpu", "POST", {"Content-Type": "application/json"}, body
    )
    assert resp.status == 400


def test_the_topology_is_what_docs_deploy_describes(front: Topology) -> None:
    assert all(s.running for s in front.services)
    modes = [request(s.port, "/healthz").json()["mode"] for s in [front.origin, *front.edges]]
    assert modes == ["origin", "edge", "edge"]
