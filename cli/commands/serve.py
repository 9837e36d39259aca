"""``nerfhub serve``: the HTTP server, origin or edge mode, until SIGINT/SIGTERM
(``server/run.py``; the HTTP contract: docs/serving.md).

Imports nothing from the offline pipeline: a serving node installs only the lean
dependencies (``scripts/setup.sh --serve``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

#: the suffixes of ``--cache-size`` (binary: 512M is 512 MiB)
UNITS = {"k": 1 << 10, "m": 1 << 20, "g": 1 << 30, "t": 1 << 40}


def byte_size(text: str) -> int:
    """An argument type: a size like 512M or 2G (k, m, g, t; a trailing B or iB allowed)."""
    t = text.strip().lower().removesuffix("b").removesuffix("i")
    mult = UNITS.get(t[-1:], 1)
    num = t[:-1] if t[-1:] in UNITS else t
    try:
        value = int(float(num) * mult)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a size like 512M or 2G, got {text!r}") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"size must be positive, got {text!r}")
    return value


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register ``serve``."""
    from nerfhub.server.settings import DEFAULT_PORT  # standard library only, no aiohttp

    serve = sub.add_parser(
        "serve",
        help="serve scenes over HTTP (origin: a local store; edge: another server's)",
        description=(
            "Origin mode (--store STORE) serves the store's catalogs and blobs; edge mode "
            "(--origin URL --cache-dir DIR --cache-size BYTES) pulls them from another "
            "nerfhub server and keeps blobs in a size-limited LRU cache. Every response of "
            "/assets is immutable and content-addressed; GET /scenes/NAME negotiates the "
            "variant from the request's context (docs/serving.md). Admin endpoints need the "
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
        type=byte_size,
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
    serve.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    """The settings of the options and the environment, served by ``nerfhub.server.run``."""
    from nerfhub.server.run import serve
    from nerfhub.server.settings import Settings

    settings = Settings(
        store=args.store,
        origin=args.origin,
        cache_dir=args.cache_dir,
        cache_size=args.cache_size,
        host=args.host,
        port=args.port,
        client_dir=args.client_dir,
        access_log=not args.no_access_log,
        content_coding=not args.no_content_coding,
    ).with_environment()
    serve(settings)
    return 0
