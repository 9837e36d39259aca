"""A throttling HTTP proxy in front of an origin, so that a fill takes seconds, not
milliseconds (the edge can then be killed in the middle of one).

    python -m tests.deploy.slow_origin UPSTREAM_URL PORT BYTES_PER_SECOND

Every GET/HEAD is forwarded to UPSTREAM with its headers; bodies of ``/assets/`` answers
are sent in 64 KiB chunks paced to BYTES_PER_SECOND (0: unpaced). ``POST /_throttle``
with ``{"bps": N}`` changes the pace for the transfers that start afterwards.
"""

from __future__ import annotations

import asyncio
import sys

import aiohttp
from aiohttp import web

CHUNK = 64 * 1024
HOP = {"connection", "keep-alive", "transfer-encoding", "content-length", "host"}


def make_app(upstream: str, bps: int) -> web.Application:
    app = web.Application()
    pace = {"bps": bps}
    sessions: list[aiohttp.ClientSession] = []

    async def session_ctx(app: web.Application):  # type: ignore[no-untyped-def]
        sessions.append(aiohttp.ClientSession(auto_decompress=False))
        yield
        await sessions[0].close()

    async def throttle(request: web.Request) -> web.Response:
        pace["bps"] = int((await request.json())["bps"])
        return web.json_response(pace)

    async def forward(request: web.Request) -> web.StreamResponse:
        headers = {k: v for k, v in request.headers.items() if k.lower() not in HOP}
        bps = pace["bps"] if request.path.startswith("/assets/") else 0
        async with sessions[0].request(
            request.method, upstream + request.path_qs, headers=headers, allow_redirects=False
        ) as r:
            out = web.StreamResponse(
                status=r.status,
                headers={k: v for k, v in r.headers.items() if k.lower() not in HOP},
            )
            if r.content_length is not None:
                out.content_length = r.content_length
            await out.prepare(request)
            async for chunk in r.content.iter_chunked(CHUNK):
                await out.write(chunk)
                if bps:
                    await asyncio.sleep(len(chunk) / bps)
            await out.write_eof()
            return out

    app.cleanup_ctx.append(session_ctx)
    app.router.add_post("/_throttle", throttle)
    app.router.add_route("*", "/{tail:.*}", forward)
    return app


def main() -> None:
    upstream, port, bps = sys.argv[1].rstrip("/"), int(sys.argv[2]), int(sys.argv[3])
    web.run_app(make_app(upstream, bps), host="127.0.0.1", port=port, print=None)


if __name__ == "__main__":
    main()
