"""``nerfhub serve``: run the server (origin or edge mode) until SIGINT/SIGTERM.

Imports nothing from the offline pipeline: a serving node installs only the lean
dependencies (``scripts/setup.sh --serve``).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from pathlib import Path

from aiohttp import web
from aiohttp.abc import AbstractAccessLogger
from aiohttp.web_request import BaseRequest
from aiohttp.web_response import StreamResponse

from nerfhub.server.settings import Settings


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


def settings_from(args: argparse.Namespace) -> Settings:
    return Settings(
        store=args.store,
        origin=args.origin,
        cache_dir=args.cache_dir,
        cache_size=args.cache_size,
        host=args.host,
        port=args.port,
        client_dir=args.client_dir,
        origin_token=os.environ.get("NERFHUB_ORIGIN_TOKEN") or None,
        access_log=not args.no_access_log,
        content_coding=not getattr(args, "no_content_coding", False),
    ).validate()


def cmd_serve(args: argparse.Namespace) -> int:
    from nerfhub.server.app import create_app

    settings = settings_from(args)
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
        shutdown_timeout=10.0,
        print=None,
    )
    return 0


def _bytes(text: str) -> int:
    units = {"k": 1 << 10, "m": 1 << 20, "g": 1 << 30, "t": 1 << 40}
    t = text.strip().lower().removesuffix("b").removesuffix("i")
    mult = units.get(t[-1:], 1)
    num = t[:-1] if t[-1:] in units else t
    try:
        value = int(float(num) * mult)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a size like 512M or 2G, got {text!r}") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"size must be positive, got {text!r}")
    return value


def add_serve_parser(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    from nerfhub.server.settings import DEFAULT_PORT

    serve = sub.add_parser(
        "serve",
        help="serve scenes over HTTP (origin: a local store; edge: another server's)",
        description=(
            "Origin mode (--store STORE) serves the store's catalogs and blobs; edge mode "
            "(--origin URL --cache-dir DIR --cache-size BYTES) pulls them from another "
            "nerfhub server and keeps blobs in a size-limited LRU cache. Every response of "
            "/assets is immutable and content-addressed; GET /scenes/NAME negotiates the "
            "variant from the request's context (DESIGN §4). Admin endpoints need the "
            "bearer token from $NERFHUB_ADMIN_TOKEN or the generated file admin-token "
            "(mode 0600) in the store / cache folder. An edge sends $NERFHUB_ORIGIN_TOKEN "
            "(the origin's admin token) with forwarded LUT reports, so that the origin "
            "rate-limits them per viewer rather than per edge."
        ),
    )
    serve.add_argument("--store", type=Path, default=None, metavar="STORE")
    serve.add_argument("--origin", default=None, metavar="URL")
    serve.add_argument("--cache-dir", type=Path, default=None, metavar="DIR")
    serve.add_argument(
        "--cache-size",
        type=_bytes,
        default=1 << 30,
        metavar="BYTES",
        help="edge cache size limit, e.g. 512M or 2G (default 1G)",
    )
    serve.add_argument("--host", default="127.0.0.1", help="listen address (default 127.0.0.1)")
    serve.add_argument("--port", type=int, default=DEFAULT_PORT)
    serve.add_argument(
        "--client-dir",
        type=Path,
        default=None,
        metavar="DIR",
        help="the viewer's files (default: the checkout's client/)",
    )
    serve.add_argument("--no-access-log", action="store_true")
    serve.add_argument(
        "--no-content-coding",
        action="store_true",
        help="send JSON blobs (MLPs) as stored, never gzip'd (e.g. behind a CDN that "
        "compresses itself; docs/serving.md)",
    )
