"""``GET /scenes`` and ``GET /scenes/{name}``: the scene list and the negotiated manifest.

The manifest (docs/serving.md § The manifest) is small JSON pointing at immutable blob
URLs: the chosen variant, why it was chosen, its predicted quality / size / fps / latency,
and its assets with sha256 and sizes. It is the only negotiated response, so it carries
``Vary`` naming exactly the request headers negotiation consulted, a short ``max-age`` (the
LUT it depends on evolves), a strong ETag of its bytes for revalidation, and ``NeRF-Context``:
the normalized context (:meth:`Context.cache_key`), for caches in front that key on the
buckets rather than on raw header values (docs/serving.md § Caches in front).
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import AsyncIterator
from typing import Any

from aiohttp import web

from nerfhub.errors import InputError
from nerfhub.server.conditional import none_match
from nerfhub.server.context import ACCEPT_CH, Context, parse_context
from nerfhub.server.negotiate import Choice, negotiate
from nerfhub.server.origin import SceneCatalog, Source
from nerfhub.server.state import METRICS, SETTINGS, SOURCE

#: the response header naming the normalized context of a manifest (Context.cache_key())
CONTEXT_HEADER = "NeRF-Context"
#: the query parameters ``GET /scenes/{name}`` understands
QUERY = ("device", "qtol", "fps", "variant")
MAX_QUERY_VALUE = 128


def check_query(query: Any) -> None:
    for key in query:
        if key not in QUERY:
            raise InputError(
                f"unknown query parameter {key[:40]!r} (GET /scenes/NAME takes {', '.join(QUERY)})"
            )
        if len(query.getall(key)) > 1:
            raise InputError(f"query parameter {key!r} given more than once")
        if len(query[key]) > MAX_QUERY_VALUE:
            raise InputError(f"query parameter {key!r} is longer than {MAX_QUERY_VALUE}")


def manifest(cat: SceneCatalog, decision: Choice, ctx: Context) -> dict[str, Any]:
    doc = cat.prepared.document
    v = decision.variant
    return {
        "scene": doc["name"],
        "type": doc["scene"]["type"],
        "resolution": doc["scene"]["resolution"],
        # the atlas's patch layout (docs/formats.md): a qt 0 viewer rebuilds UVs from it
        "patch": doc["scene"].get("patch", 1),
        "widths": doc["widths"],
        "catalog": {"sha256": cat.sha256, "generation": cat.generation},
        "variant": {
            "id": v["id"],
            "width": v["width"],
            "knobs": v["knobs"],
            "psnr_db": v["psnr_db"],
            "psnr_gt_db": v["psnr_gt_db"],
            "ssim": v["ssim"],
            "size_bytes": v["size_bytes"],
        },
        "baseline": {
            "id": "baseline",
            "psnr_db": doc["baseline"]["psnr_db"],
            "size_bytes": doc["baseline"]["size_bytes"],
        },
        "decision": {
            "rule": decision.rule,
            "reasons": list(decision.reasons),
            "critical_width": decision.critical_width,
            "predicted_fps": decision.predicted_fps,
            "predicted_psnr_db": decision.predicted_psnr_db,
            "predicted_latency_s": decision.predicted_latency_s,
            "meets_quality": decision.meets_quality,
            "meets_fps": decision.meets_fps,
            "benchmark_wanted": decision.benchmark_wanted,
        },
        "context": {
            "device_class": ctx.device_class,
            "quality_tolerance_db": ctx.tolerance_db,
            "fps_target": ctx.fps_target,
            "save_data": ctx.save_data,
            "downlink_mbps": ctx.downlink_mbps,
            "rtt_ms": ctx.rtt_ms,
        },
        "cameras": f"/scenes/{doc['name']}/cameras",
        "assets": {
            role: {
                "url": f"/assets/{b['sha256']}",
                "sha256": b["sha256"],
                "size": b["size"],
                "media_type": b["media_type"],
            }
            for role, b in sorted(v["blobs"].items())
        },
    }


async def published(source: Source) -> AsyncIterator[tuple[str, SceneCatalog]]:
    """Each published scene with its current catalog (one that cannot be read is skipped)."""
    for name in await source.scene_names():
        try:
            yield name, await source.catalog(name)
        except InputError:
            continue


async def handle_scene_list(request: web.Request) -> web.Response:
    if request.query:
        raise InputError("GET /scenes takes no query parameters")
    out = []
    async for name, cat in published(request.app[SOURCE]):
        doc = cat.prepared.document
        out.append(
            {
                "name": name,
                "type": doc["scene"]["type"],
                "widths": doc["widths"],
                "url": f"/scenes/{name}",
                "viewer": f"/?scene={name}",
                "generation": cat.generation,
            }
        )
    body = json.dumps({"scenes": out}).encode()
    return web.Response(
        body=body,
        content_type="application/json",
        headers={"Cache-Control": "public, max-age=10", "Access-Control-Allow-Origin": "*"},
    )


async def handle_scene(request: web.Request) -> web.Response:
    check_query(request.query)
    ctx = parse_context(request.headers, request.query)
    source = request.app[SOURCE]
    cat = await source.catalog(request.match_info["name"])
    lut = await source.lut(ctx.device_class)
    decision = negotiate(cat.prepared, lut, ctx, pinned=request.query.get("variant"))
    metrics = request.app[METRICS]
    metrics.inc("nerfhub_negotiations_total", width=str(decision.width), rule=decision.rule)
    body = json.dumps(manifest(cat, decision, ctx), separators=(",", ":")).encode()
    etag = f'"{hashlib.sha256(body).hexdigest()[:32]}"'
    vary = ctx.vary_headers()
    headers = {
        "ETag": etag,
        "Cache-Control": f"public, max-age={request.app[SETTINGS].manifest_max_age_s}",
        "Accept-CH": ACCEPT_CH,
        "Access-Control-Allow-Origin": "*",
        "Access-Control-Expose-Headers": "ETag, NeRF-Context",
        # the normalized context the manifest was negotiated for: what a cache in front
        # keys on (deploy/varnish/nerfhub.vcl computes the same and checks it)
        CONTEXT_HEADER: ctx.cache_key(),
    }
    if vary:
        headers["Vary"] = ", ".join(vary)
    if none_match(request.headers.get("If-None-Match"), etag):
        metrics.inc("nerfhub_requests_total", route="scene", status="304")
        return web.Response(status=304, headers=headers)
    metrics.inc("nerfhub_requests_total", route="scene", status="200")
    return web.Response(body=body, content_type="application/json", headers=headers)


class CameraNotFound(InputError):  # noqa: N818 (names what happened)
    """``?view=SPLIT:INDEX`` names no camera of the scene (404)."""

    http_status = 404


_VIEW = re.compile(r"([a-z]{1,16}):([0-9]{1,6})")


def _view(query: Any) -> tuple[str, int] | None:
    """The ``view=SPLIT:INDEX`` filter of ``/cameras`` (the viewer's own ``view`` syntax)."""
    extra = sorted(set(query) - {"view"})
    if extra:
        raise InputError(
            f"GET /scenes/NAME/cameras takes only ?view=SPLIT:INDEX, not {', '.join(extra)}"
        )
    if "view" not in query:
        return None
    values = query.getall("view")
    m = _VIEW.fullmatch(values[0]) if len(values) == 1 else None
    if m is None:
        raise InputError(f"view={values[0][:40]!r}: expected one SPLIT:INDEX, e.g. test:0")
    return m.group(1), int(m.group(2))


async def handle_cameras(request: web.Request) -> web.Response:
    """``GET /scenes/{name}/cameras``: the dataset cameras of the current catalog (split,
    index, image name, c2w, intrinsics, size), so a viewer can render exactly a dataset
    view (``/?scene=NAME&view=SPLIT:INDEX``). ``?view=SPLIT:INDEX``: only that camera (a
    deep link's first frame needs no other, and a scene's full list is large). Not
    negotiated; its ETag is the catalog's (and the view's)."""
    view = _view(request.query)
    cat = await request.app[SOURCE].catalog(request.match_info["name"])
    etag = f'"{cat.sha256}"' if view is None else f'"{cat.sha256}-{view[0]}-{view[1]}"'
    headers = {
        "ETag": etag,
        "Cache-Control": "public, max-age=60",
        "Access-Control-Allow-Origin": "*",
        "Access-Control-Expose-Headers": "ETag",
    }
    if none_match(request.headers.get("If-None-Match"), etag):
        return web.Response(status=304, headers=headers)
    doc = cat.prepared.document
    cameras = doc["cameras"]
    if view is not None:
        cameras = [c for c in cameras if c["split"] == view[0] and int(c["index"]) == view[1]]
        if not cameras:
            raise CameraNotFound(
                f"scene {doc['name']!r} has no camera {view[0]}:{view[1]}; "
                f"GET /scenes/{doc['name']}/cameras lists them"
            )
    body = json.dumps(
        {"scene": doc["name"], "type": doc["scene"]["type"], "cameras": cameras},
        separators=(",", ":"),
    ).encode()
    return web.Response(body=body, content_type="application/json", headers=headers)
