"""``GET|HEAD /assets/{sha256}``: immutable blobs with strict RFC 9110 semantics.

The decision (status, ranges, validators) is ``conditional.evaluate``'s, a pure function;
this module only does the I/O: the body goes out with ``loop.sendfile`` straight from the
store's (or the edge cache's) file — zero-copy where the transport allows it — and
``multipart/byteranges`` bodies interleave the part headers with sendfile'd slices.
JSON blobs also have a gzip representation (``coding``), sent to clients that accept it.
"""

from __future__ import annotations

import asyncio
from typing import IO, Any

from aiohttp import web

from nerfhub.errors import NerfhubError
from nerfhub.server.coding import Coded, CodedMemo, codable, code, coded_etag, wants_gzip
from nerfhub.server.conditional import (
    IMMUTABLE_CACHE_CONTROL,
    etag_for,
    evaluate,
    parse_repr_digest_value,
)
from nerfhub.server.edge import EdgeSource
from nerfhub.server.fills import Fill
from nerfhub.server.metrics import Metrics
from nerfhub.server.origin import BlobFile, Source, sniff_media_type
from nerfhub.server.ranges import (
    make_boundary,
    multipart_content_type,
    multipart_length,
    multipart_parts,
    multipart_trailer,
)
from nerfhub.server.state import CODED, METRICS, SETTINGS, SOURCE

#: headers a browser script may read from a blob response (CORS exposes nothing beyond
#: the safelisted ones unless told: docs/facts.md § Browsers and HTTP)
EXPOSE = "Content-Range, Content-Length, ETag, Repr-Digest, Accept-Ranges"


def cors(headers: dict[str, str]) -> dict[str, str]:
    headers["Access-Control-Allow-Origin"] = "*"
    headers["Access-Control-Expose-Headers"] = EXPOSE
    return headers


async def _send(
    request: web.Request, resp: web.StreamResponse, fobj: IO[bytes], offset: int, count: int
) -> None:
    """``count`` bytes of ``fobj`` from ``offset``: sendfile, else chunked reads off-loop."""
    if count <= 0:
        return
    loop = asyncio.get_running_loop()
    transport = request.transport
    if transport is None or transport.is_closing():
        raise ConnectionResetError("client went away")
    try:
        await loop.sendfile(transport, fobj, offset, count)
        return
    except NotImplementedError:  # e.g. TLS transports
        pass
    pos, end = offset, offset + count
    while pos < end:
        chunk = await loop.run_in_executor(None, _pread, fobj, pos, min(1 << 18, end - pos))
        if not chunk:
            raise ConnectionResetError("blob shorter than its size")
        await resp.write(chunk)
        pos += len(chunk)


def _pread(fobj: IO[bytes], pos: int, n: int) -> bytes:
    fobj.seek(pos)
    return fobj.read(n)


def _open(path: object) -> IO[bytes]:
    return open(path, "rb")  # type: ignore[call-overload,no-any-return]


def _read_all(path: object) -> bytes:
    with open(path, "rb") as fh:  # type: ignore[call-overload]
        return fh.read()  # type: ignore[no-any-return]


def _status_only(status: int, headers: dict[str, str]) -> web.Response:
    """The bodiless or error answers: 304, 412, 416."""
    if status == 416:
        headers["Content-Type"] = "application/json"
        body = b'{"error": {"status": 416, "message": "range not satisfiable"}}'
        return web.Response(status=416, body=body, headers=headers)
    if status == 412:
        headers["Content-Type"] = "application/json"
        body = b'{"error": {"status": 412, "message": "precondition failed"}}'
        return web.Response(status=412, body=body, headers=headers)
    return web.Response(status=304, headers=headers)


async def _coded(memo: CodedMemo, blob: BlobFile) -> Coded:
    """``blob``'s gzip representation, deflated off the loop once per blob and memoized."""
    hit = memo.get(blob.sha256)
    if hit is not None:
        return hit
    loop = asyncio.get_running_loop()
    data = (
        blob.data
        if blob.data is not None
        else await loop.run_in_executor(None, _read_all, blob.path)
    )
    coded = await loop.run_in_executor(None, code, data)
    memo.put(blob.sha256, coded)
    return coded


async def _serve_coded(
    request: web.Request, blob: BlobFile, memo: CodedMemo, metrics: Metrics
) -> web.Response:
    """The gzip representation of ``blob`` (no Range in the request: see ``coding``)."""
    coded = await _coded(memo, blob)
    decision = evaluate(request.method, coded_etag(blob.sha256), request.headers, len(coded.data))
    headers = cors(dict(decision.headers))
    headers["Vary"] = "Accept-Encoding"
    status = decision.status
    metrics.inc("nerfhub_requests_total", route="assets", status=str(status))
    if status != 200:
        return _status_only(status, headers)
    headers["Content-Encoding"] = "gzip"
    headers["Content-Type"] = blob.media_type
    headers["Repr-Digest"] = parse_repr_digest_value(coded.sha256)
    sent = len(coded.data) if request.method != "HEAD" else 0
    metrics.inc("nerfhub_response_bytes_total", sent, route="assets")
    metrics.inc("nerfhub_coded_responses_total", route="assets", coding="gzip")
    # aiohttp sends the body as is (it codes only where enable_compression() is called)
    return web.Response(status=200, body=coded.data, headers=headers)


async def serve_blob(
    request: web.Request, blob: BlobFile, metrics: Metrics, memo: CodedMemo | None = None
) -> web.StreamResponse:
    """Answer ``request`` for ``blob`` (complete and verified, on local disk): its gzip
    representation where the blob is JSON and the request accepts gzip without a Range,
    else the identity bytes (whole, ranges, or a conditional answer)."""
    vary = memo is not None and codable(blob.media_type, blob.size)
    if (
        memo is not None
        and vary
        and "Range" not in request.headers
        and wants_gzip(", ".join(request.headers.getall("Accept-Encoding", [])) or None)
    ):
        return await _serve_coded(request, blob, memo, metrics)
    decision = evaluate(request.method, etag_for(blob.sha256), request.headers, blob.size)
    headers = cors(dict(decision.headers))
    if vary:
        headers["Vary"] = "Accept-Encoding"
    status = decision.status
    metrics.inc("nerfhub_requests_total", route="assets", status=str(status))
    if status in (304, 412, 416):
        return _status_only(status, headers)

    headers["Repr-Digest"] = parse_repr_digest_value(blob.sha256)
    if blob.data is not None:
        return _from_memory(request, blob, blob.data, decision, headers, status, metrics)
    loop = asyncio.get_running_loop()
    fobj = await loop.run_in_executor(None, _open, blob.path)
    try:
        if blob.media_type:
            media = blob.media_type
        else:
            media = sniff_media_type(await loop.run_in_executor(None, _pread, fobj, 0, 8))
        resp = web.StreamResponse(status=status, headers=headers)
        if status == 206 and decision.multipart:
            boundary = make_boundary()
            resp.content_type = multipart_content_type(boundary)
            resp.content_length = multipart_length(decision.ranges, blob.size, media, boundary)
            await resp.prepare(request)
            if request.method != "HEAD":
                for part_head, (start, end) in multipart_parts(
                    decision.ranges, blob.size, media, boundary
                ):
                    await resp.write(part_head)
                    await _send(request, resp, fobj, start, end - start + 1)
                await resp.write(multipart_trailer(boundary))
            sent = resp.content_length or 0
        else:
            start, end = decision.ranges[0] if status == 206 else (0, blob.size - 1)
            count = end - start + 1 if blob.size else 0
            resp.content_type = media
            resp.content_length = count
            await resp.prepare(request)
            if request.method != "HEAD":
                await _send(request, resp, fobj, start, count)
            sent = count if request.method != "HEAD" else 0
        await resp.write_eof()
        metrics.inc("nerfhub_response_bytes_total", sent, route="assets")
        return resp
    finally:
        fobj.close()  # closing a read-only descriptor does not block; never leak it on cancel


#: request headers that make a response depend on the blob's size or validators; a request
#: with any of them waits for a fill to complete rather than streaming it
_NEEDS_WHOLE = (
    "Range",
    "If-Range",
    "If-Match",
    "If-None-Match",
    "If-Modified-Since",
    "If-Unmodified-Since",
)


async def stream_fill(
    request: web.Request, source: EdgeSource, fill: Fill, metrics: Metrics, *, coding: bool = True
) -> web.StreamResponse:
    """A plain ``GET`` of a blob the edge is still fetching: a 200 whose body follows the
    fill chunk by chunk (docs/serving.md § The edge cache). It
    carries the origin's ``Content-Length`` (so viewers can show progress); if the fill
    fails, the connection is cut short of it, so a client never takes a partial blob for a
    whole one."""
    headers = cors(
        {
            "ETag": etag_for(fill.sha256),
            "Cache-Control": IMMUTABLE_CACHE_CONTROL,
            "Accept-Ranges": "bytes",
            "Repr-Digest": parse_repr_digest_value(fill.sha256),
        }
    )
    resp = web.StreamResponse(status=200, headers=headers)
    resp.content_length = fill.size
    metrics.inc("nerfhub_streamed_fills_total")
    started = False
    sent = 0

    async def write(chunk: bytes) -> None:
        nonlocal started, sent
        if not started:
            resp.content_type = sniff_media_type(chunk[:8])
            if coding and codable(resp.content_type, fill.size):
                # identity while it fills; once kept, this blob also goes out gzip'd
                resp.headers["Vary"] = "Accept-Encoding"
            await resp.prepare(request)
            started = True
        await resp.write(chunk)
        sent += len(chunk)

    try:
        await source.stream(fill, write)
    except NerfhubError:
        if not started:
            raise  # nothing sent yet: an ordinary JSON error
        if request.transport is not None:
            request.transport.abort()  # short of Content-Length: never a clean end
        raise ConnectionResetError("origin fill failed mid-stream") from None
    if not started:  # an empty blob
        resp.content_type = "application/octet-stream"
        await resp.prepare(request)
    await resp.write_eof()
    metrics.inc("nerfhub_requests_total", route="assets", status="200")
    metrics.inc("nerfhub_response_bytes_total", sent, route="assets")
    return resp


def _from_memory(
    request: web.Request,
    blob: BlobFile,
    data: bytes,
    decision: Any,
    headers: dict[str, str],
    status: int,
    metrics: Metrics,
) -> web.Response:
    """The same answer as the sendfile path, for a small blob held in memory."""
    media = blob.media_type or sniff_media_type(data[:8])
    if status == 206 and decision.multipart:
        boundary = make_boundary()
        chunks = []
        for part_head, (start, end) in multipart_parts(decision.ranges, blob.size, media, boundary):
            chunks += [part_head, data[start : end + 1]]
        body = b"".join([*chunks, multipart_trailer(boundary)])
        headers["Content-Type"] = multipart_content_type(boundary)
    else:
        start, end = decision.ranges[0] if status == 206 else (0, blob.size - 1)
        body = data[start : end + 1] if status == 206 else data
        headers["Content-Type"] = media
    metrics.inc(
        "nerfhub_response_bytes_total", len(body) if request.method != "HEAD" else 0, route="assets"
    )
    return web.Response(status=status, body=body, headers=headers)


async def handle_asset(request: web.Request) -> web.StreamResponse:
    source: Source = request.app[SOURCE]
    metrics = request.app[METRICS]
    memo = request.app[CODED] if request.app[SETTINGS].content_coding else None
    sha = request.match_info["sha256"]
    if (
        isinstance(source, EdgeSource)
        and request.method == "GET"
        and not any(h in request.headers for h in _NEEDS_WHOLE)
    ):
        fill = await source.fill(sha)
        if fill is not None:
            return await stream_fill(request, source, fill, metrics, coding=memo is not None)
    for attempt in (1, 2):
        blob = await source.blob(sha)
        try:
            return await serve_blob(request, blob, metrics, memo)
        except FileNotFoundError:  # evicted (edge) or swept (origin) since the lookup
            source.forget(blob.sha256)
            if attempt == 2:
                raise
    raise AssertionError("unreachable")
