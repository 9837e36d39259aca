"""One middleware maps every failure to a JSON error (docs/conventions.md).

A ``NerfhubError`` carries its own 4xx status and message; aiohttp's HTTP exceptions keep
theirs; anything else is a logged 500 that never leaks a traceback."""

from __future__ import annotations

import json
import logging
from collections.abc import Awaitable, Callable

from aiohttp import web

from nerfhub.errors import NerfhubError

log = logging.getLogger("nerfhub.server")

Handler = Callable[[web.Request], Awaitable[web.StreamResponse]]


def error_response(status: int, message: str, **extra: object) -> web.Response:
    body = {"error": {"status": status, "message": message, **extra}}
    return web.Response(
        status=status,
        text=json.dumps(body),
        content_type="application/json",
        headers={"Cache-Control": "no-store", "Access-Control-Allow-Origin": "*"},
    )


@web.middleware
async def errors_middleware(request: web.Request, handler: Handler) -> web.StreamResponse:
    try:
        return await handler(request)
    except NerfhubError as exc:
        return error_response(exc.http_status, exc.message)
    except web.HTTPException as exc:
        if exc.status < 400:
            raise
        message = (
            exc.text if exc.text and not exc.text.startswith(f"{exc.status}:") else (exc.reason)
        )
        resp = error_response(exc.status, message or exc.reason)
        for key in ("Allow", "WWW-Authenticate", "Retry-After"):
            if key in exc.headers:
                resp.headers[key] = exc.headers[key]
        return resp
    except (ConnectionResetError, TimeoutError):
        raise
    except Exception:
        log.exception("unhandled error serving %s %s", request.method, request.path)
        return error_response(500, "internal server error (logged)")
