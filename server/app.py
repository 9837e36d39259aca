"""``create_app(settings)``: the one aiohttp application the CLI (``server/run.py``), the
Docker image and the tests use (docs/conventions.md). Typed app state through
``web.AppKey``; the source (the local store in origin mode, the origin behind a diskcache in
edge mode) opens and closes in a ``cleanup_ctx``.
"""

from __future__ import annotations

import hashlib
import ipaddress
import json
import logging
import time
from collections import defaultdict, deque
from collections.abc import AsyncIterator
from pathlib import Path

from aiohttp import web

from nerfhub.cache.lut import check_device_class, validate_report
from nerfhub.cache.schema import canonical_bytes, check_scene_name
from nerfhub.cache.store import check_sha256
from nerfhub.errors import InputError, NerfhubError
from nerfhub.server.admin import check_bearer, has_bearer, resolve_token
from nerfhub.server.assets import EXPOSE, handle_asset
from nerfhub.server.coding import CodedMemo
from nerfhub.server.conditional import none_match
from nerfhub.server.context import ACCEPT_CH, HEADER_DEVICE, HEADER_FPS, HEADER_TOLERANCE
from nerfhub.server.edge import EdgeSource, NotInEdgeMode, check_admin_body
from nerfhub.server.errors import errors_middleware
from nerfhub.server.metrics import HELP, Metrics
from nerfhub.server.origin import OriginSource, Source
from nerfhub.server.scenes import handle_cameras, handle_scene, handle_scene_list, published
from nerfhub.server.settings import MAX_BODY_BYTES, Settings
from nerfhub.server.state import CODED, METRICS, RATE, SETTINGS, SOURCE, STARTED, TOKEN
from nerfhub.server.upstream import GENERATION_HEADER

log = logging.getLogger("nerfhub.server")


PACKAGED_CLIENT = Path(__file__).resolve().parent.parent / "client"


class TooManyRequests(NerfhubError):  # noqa: N818 (names what happened)
    http_status = 429


# -- small endpoints ----------------------------------------------------------------------
async def handle_health(request: web.Request) -> web.Response:
    s = request.app[SETTINGS]
    return web.json_response(
        {"status": "ok", "mode": s.mode, "uptime_s": time.monotonic() - request.app[STARTED]},
        headers={"Cache-Control": "no-store"},
    )


async def handle_metrics(request: web.Request) -> web.Response:
    m = request.app[METRICS]
    gauges = {"nerfhub_uptime_seconds": time.monotonic() - request.app[STARTED]}
    source = request.app[SOURCE]
    stats = getattr(source, "stats", None)
    if callable(stats):
        for k, v in (await stats()).items():
            if isinstance(v, int | float):
                gauges[f"nerfhub_cache_{k}"] = float(v)
    return web.Response(
        text=m.render(gauges),
        content_type="text/plain",
        charset="utf-8",
        headers={"Cache-Control": "no-store"},
    )


async def handle_preflight(request: web.Request) -> web.Response:
    """CORS preflight (custom context headers and multi-range requests trigger one)."""
    return web.Response(
        status=204,
        headers={
            "Access-Control-Allow-Origin": "*",
            "Access-Control-Allow-Methods": "GET, HEAD, POST, OPTIONS",
            "Access-Control-Allow-Headers": ", ".join(
                (
                    HEADER_DEVICE,
                    HEADER_TOLERANCE,
                    HEADER_FPS,
                    "Range",
                    "If-Range",
                    "If-None-Match",
                    "If-Match",
                    "Content-Type",
                    "Save-Data",
                    "Downlink",
                    "RTT",
                    "ECT",
                    "Device-Memory",
                )
            ),
            "Access-Control-Expose-Headers": EXPOSE,
            "Access-Control-Max-Age": "86400",
        },
    )


async def read_json(request: web.Request, limit: int = MAX_BODY_BYTES) -> object:
    if request.content_length is not None and request.content_length > limit:
        raise InputError(f"request body over {limit} bytes")
    if request.content_type != "application/json":
        raise InputError(f"expected Content-Type application/json, got {request.content_type!r}")
    data = bytearray()
    async for chunk in request.content.iter_chunked(1 << 14):
        data += chunk
        if len(data) > limit:
            raise InputError(f"request body over {limit} bytes")
    try:
        return json.loads(data)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"request body is not JSON: {exc}") from None


def client_address(request: web.Request) -> str:
    """Who a request is for: the peer, or the viewer an authenticated edge forwards for."""
    peer = request.remote or "?"
    forwarded = request.headers.get("X-Forwarded-For")
    if forwarded and has_bearer(request, request.app[TOKEN]):
        first = forwarded.split(",", 1)[0].strip()
        try:
            return str(ipaddress.ip_address(first))
        except ValueError:
            return peer
    return peer


async def handle_lut_report(request: web.Request) -> web.Response:
    """``POST /api/lut/{device_class}``: one client's smoothness benchmark (paper §3.2.1)."""
    s = request.app[SETTINGS]
    peer = client_address(request)
    window: deque[float] = request.app[RATE][peer]
    now = time.monotonic()
    while window and now - window[0] > 60:
        window.popleft()
    if len(window) >= s.lut_reports_per_minute:
        raise TooManyRequests(
            f"at most {s.lut_reports_per_minute} LUT reports per minute per client"
        )
    body = await read_json(request)
    report = validate_report(body, device_class=request.match_info["device_class"])
    window.append(now)
    update = await request.app[SOURCE].add_report(report, client=peer)
    m = request.app[METRICS]
    m.inc("nerfhub_lut_reports_total", outcome="accepted" if update.accepted else "rejected")
    return web.json_response(
        {
            "accepted": update.accepted,
            "reason": update.reason,
            "scene_type": report.scene_type,
            "table": {str(w): f for w, f in update.table.fps.items()},
            "samples": {str(w): n for w, n in update.table.samples.items()},
            "reports": update.table.reports,
            "rejected": update.table.rejected,
            "updated": update.table.updated,
        },
        status=200 if update.accepted else 422,
        headers={"Cache-Control": "no-store", "Access-Control-Allow-Origin": "*"},
    )


async def handle_lut_table(request: web.Request) -> web.Response:
    """``GET /api/lut/{device_class}``: the class's medians (edges and clients read it)."""
    dclass = check_device_class(request.match_info["device_class"], path="device class")
    table = await request.app[SOURCE].lut(dclass) or {}
    body = json.dumps(
        {
            "device_class": dclass,
            "tables": {t: {str(w): f for w, f in sorted(row.items())} for t, row in table.items()},
        },
        separators=(",", ":"),
    ).encode()
    etag = f'"{hashlib.sha256(body).hexdigest()[:32]}"'
    headers = {"ETag": etag, "Cache-Control": "no-cache", "Access-Control-Allow-Origin": "*"}
    if none_match(request.headers.get("If-None-Match"), etag):
        return web.Response(status=304, headers=headers)
    return web.Response(body=body, content_type="application/json", headers=headers)


async def handle_catalog_list(request: web.Request) -> web.Response:
    """``GET /catalogs``: every published scene with its catalog's sha256 and generation."""
    if request.query:
        raise InputError("GET /catalogs takes no query parameters")
    out = [
        {"name": name, "sha256": cat.sha256, "generation": cat.generation}
        async for name, cat in published(request.app[SOURCE])
    ]
    return web.json_response({"scenes": out}, headers={"Cache-Control": "no-cache"})


async def handle_catalog(request: web.Request) -> web.Response:
    """``GET /catalogs/{name}``: the scene's catalog document, byte for byte as stored
    (its sha256 is the ETag), for edges to pull and revalidate (``If-None-Match``)."""
    if request.query:
        raise InputError("GET /catalogs/NAME takes no query parameters")
    cat = await request.app[SOURCE].catalog(request.match_info["name"])
    etag = f'"{cat.sha256}"'
    headers = {
        "ETag": etag,
        "Cache-Control": "no-cache",
        GENERATION_HEADER: str(cat.generation),
        "Access-Control-Allow-Origin": "*",
    }
    if none_match(request.headers.get("If-None-Match"), etag):
        return web.Response(status=304, headers=headers)
    body = canonical_bytes(cat.prepared.document)
    return web.Response(body=body, content_type="application/json", headers=headers)


def _edge(request: web.Request) -> EdgeSource:
    check_bearer(request, request.app[TOKEN])
    source = request.app[SOURCE]
    if not isinstance(source, EdgeSource):
        raise NotInEdgeMode(
            "this server is an origin (nerfhub serve --store): it has no edge cache to "
            "purge or warm; send this to an edge (nerfhub serve --origin URL)"
        )
    return source


async def handle_purge(request: web.Request) -> web.Response:
    """``POST /admin/cache/purge`` with ``{"all": true}``, ``{"scene": NAME}`` or
    ``{"blob": SHA256}``."""
    source = _edge(request)
    body = check_admin_body(await read_json(request), ("all", "scene", "blob"))
    if len(body) != 1 or body.get("all", True) is not True:
        raise InputError('give exactly one of {"all": true}, {"scene": NAME}, {"blob": SHA256}')
    if "scene" in body:
        if not isinstance(body["scene"], str):
            raise InputError("scene: expected a scene name")
        result = await source.purge(scene=check_scene_name(body["scene"]))
    elif "blob" in body:
        if not isinstance(body["blob"], str):
            raise InputError("blob: expected a sha256")
        result = await source.purge(blob=check_sha256(body["blob"]))
    else:
        result = await source.purge()
    request.app[METRICS].inc("nerfhub_cache_purged_total", result["removed"])
    return web.json_response({"purged": body, **result}, headers={"Cache-Control": "no-store"})


async def handle_warm(request: web.Request) -> web.Response:
    """``POST /admin/cache/warm`` with ``{"scene": NAME}``: fetch its Pareto blobs."""
    source = _edge(request)
    body = check_admin_body(await read_json(request), ("scene",))
    if not isinstance(body.get("scene"), str):
        raise InputError('expected {"scene": NAME}')
    result = await source.warm(check_scene_name(body["scene"]))
    return web.json_response(result, headers={"Cache-Control": "no-store"})


async def handle_admin_cache(request: web.Request) -> web.Response:
    check_bearer(request, request.app[TOKEN])
    source = request.app[SOURCE]
    stats = getattr(source, "stats", None)
    out = {"mode": request.app[SETTINGS].mode}
    if callable(stats):
        out.update(await stats())
    return web.json_response(out, headers={"Cache-Control": "no-store"})


async def handle_viewer(request: web.Request) -> web.StreamResponse:
    s = request.app[SETTINGS]
    root = s.client_dir or PACKAGED_CLIENT
    index = root / "index.html"
    if not index.exists():
        return web.Response(
            text="<!doctype html><title>nerfhub</title><p>The viewer is not installed; "
            "see <a href='/scenes'>/scenes</a>.</p>",
            content_type="text/html",
        )
    return web.FileResponse(index, headers={"Cache-Control": "no-cache"})


# -- the application ------------------------------------------------------------------------
def _make_source(settings: Settings, metrics: Metrics) -> Source:
    if settings.store is not None:
        return OriginSource(
            settings.store, ttl=settings.catalog_ttl_s, small_blob=settings.inline_blob_bytes
        )
    return EdgeSource(settings, metrics)


def create_app(settings: Settings) -> web.Application:
    settings = settings.validate()
    app = web.Application(middlewares=[errors_middleware], client_max_size=MAX_BODY_BYTES)
    app[SETTINGS] = settings
    app[METRICS] = Metrics(help=dict(HELP))
    app[STARTED] = time.monotonic()
    app[RATE] = defaultdict(deque)
    app[CODED] = CodedMemo()
    app[TOKEN] = resolve_token(
        settings.admin_token, settings.token_file or settings.state_dir / "admin-token"
    )

    async def source_ctx(app: web.Application) -> AsyncIterator[None]:
        source = _make_source(settings, app[METRICS])
        app[SOURCE] = source
        yield
        await source.close()

    app.cleanup_ctx.append(source_ctx)
    r = app.router
    r.add_get("/healthz", handle_health)
    r.add_get("/metrics", handle_metrics)
    r.add_get("/scenes", handle_scene_list)
    r.add_get("/scenes/{name}", handle_scene)
    r.add_route("OPTIONS", "/scenes/{name}", handle_preflight)
    r.add_get("/scenes/{name}/cameras", handle_cameras)
    r.add_get("/assets/{sha256}", handle_asset)  # add_get also answers HEAD
    r.add_route("OPTIONS", "/assets/{sha256}", handle_preflight)
    r.add_post("/api/lut/{device_class}", handle_lut_report)
    r.add_route("OPTIONS", "/api/lut/{device_class}", handle_preflight)
    r.add_get("/api/lut/{device_class}", handle_lut_table)
    r.add_get("/catalogs", handle_catalog_list)
    r.add_get("/catalogs/{name}", handle_catalog)
    r.add_get("/admin/cache", handle_admin_cache)
    r.add_post("/admin/cache/purge", handle_purge)
    r.add_post("/admin/cache/warm", handle_warm)
    r.add_get("/", handle_viewer)
    client = settings.client_dir or PACKAGED_CLIENT
    if client.is_dir():
        r.add_static("/client/", client, follow_symlinks=False, append_version=False)
    return app


__all__ = ["ACCEPT_CH", "CODED", "METRICS", "SETTINGS", "SOURCE", "TOKEN", "create_app"]
