"""An edge's link to its origin: one aiohttp session, the headers every request carries,
the errors of talking to it, and the background requests it runs.

Every origin request of the edge (a catalog or LUT refresh, a blob fill) runs in a task of
its own started by :meth:`Upstream.spawn`, so that a client that goes away cancels nothing;
:meth:`Upstream.close` cancels what is still running, then closes the session. The edge's
side of the protocol is docs/serving.md § The edge cache; the deployment is docs/deploy.md.
"""

from __future__ import annotations

import asyncio
from collections.abc import Coroutine
from typing import Any

import aiohttp

from nerfhub.errors import NerfhubError

#: the header the origin sends with a catalog's generation number
GENERATION_HEADER = "NeRF-Catalog-Generation"


class OriginUnavailable(NerfhubError):  # noqa: N818 (names what happened)
    """The origin could not be reached, or answered with an error, and nothing cached helps."""

    http_status = 502


class OriginMismatch(NerfhubError):  # noqa: N818 (names what happened)
    """The origin sent bytes that are not what their name says (a hash or length mismatch)."""

    http_status = 502


class Upstream:
    """The origin at ``url``, reached with ``token`` (a bearer token) when one is set."""

    def __init__(self, url: str, *, token: str | None, timeout_s: float) -> None:
        self.url = url.rstrip("/")
        self.token = token
        self.session = aiohttp.ClientSession(
            timeout=aiohttp.ClientTimeout(total=None, connect=timeout_s, sock_read=timeout_s),
            raise_for_status=False,
            headers={"User-Agent": "nerfhub-edge"},
        )
        self.tasks: set[asyncio.Task[Any]] = set()

    def headers(self, etag: str | None = None) -> dict[str, str]:
        """The request headers: the bearer token, and ``If-None-Match`` to revalidate."""
        headers = {}
        if etag:
            headers["If-None-Match"] = etag
        if self.token:
            headers["Authorization"] = f"Bearer {self.token}"
        return headers

    def spawn(self, work: Coroutine[Any, Any, Any], name: str) -> asyncio.Task[Any]:
        """``work`` in a task of its own, cancelled by :meth:`close` if still running."""
        task = asyncio.create_task(work, name=name)
        self.tasks.add(task)
        task.add_done_callback(self.tasks.discard)
        return task

    async def close(self) -> None:
        for task in list(self.tasks):
            task.cancel()
        if self.tasks:
            await asyncio.gather(*self.tasks, return_exceptions=True)
        await self.session.close()
