"""``serve(settings)``: the server on ``settings.host:port`` until SIGINT/SIGTERM.

The one way to run the app outside tests: ``nerfhub serve`` and ``nerfhub demo`` both come
here (docs/serving.md). Each request is logged as one JSON object on stderr (logger
``nerfhub.access``) unless ``settings.access_log`` is off.
"""

from __future__ import annotations

import json
import logging
import sys

from aiohttp import web
from aiohttp.abc import AbstractAccessLogger
from aiohttp.web_request import BaseRequest
from aiohttp.web_response import StreamResponse

from nerfhub.server.app import create_app
from nerfhub.server.settings import Settings

#: seconds the server waits for open requests after SIGINT/SIGTERM
SHUTDOWN_TIMEOUT_S = 10.0


class JsonAccessLogger(AbstractAccessLogger):
    """One JSON object per request (structured access log)."""

    def log(self, request: BaseRequest, response: StreamResponse, time: float) -> None:
        self.logger.info(
            json.dumps(
                {
                    "remote": request.remote,
                    "method": request.method,
                    "path": request.path,
                    "query": request.query_string[:200],
                    "status": response.status,
                    "bytes": response.body_length,
                    "ms": round(time * 1000, 3),
                    "range": request.headers.get("Range"),
                    "ua": (request.headers.get("User-Agent") or "")[:120],
                }
            )
        )


def serve(settings: Settings) -> None:
    """Serve ``settings`` (validated) until interrupted; prints where it listens first."""
    logging.basicConfig(level=logging.INFO, format="%(message)s", stream=sys.stderr)
    app = create_app(settings)
    where = settings.store if settings.store is not None else settings.origin
    print(
        f"nerfhub serve ({settings.mode} mode, {where}) on http://{settings.host}:"
        f"{settings.port}/  (Ctrl-C stops)",
        flush=True,
    )
    web.run_app(
        app,
        host=settings.host,
        port=settings.port,
        access_log_class=JsonAccessLogger,
        access_log=logging.getLogger("nerfhub.access") if settings.access_log else None,
        shutdown_timeout=SHUTDOWN_TIMEOUT_S,
        print=None,
    )
