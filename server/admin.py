"""Bearer-token protection of ``/admin/*`` (docs/serving.md § Admin token).

The token comes from ``NERFHUB_ADMIN_TOKEN`` (or the settings), else from a token file
generated on first start with mode 0600 (never a built-in default); requests are compared
in constant time. No ``Authorization`` → 401 with ``WWW-Authenticate: Bearer``; a wrong
token → 403.
"""

from __future__ import annotations

import hmac
import os
import secrets
from pathlib import Path

from aiohttp import web

from nerfhub.errors import NerfhubError

TOKEN_ENV = "NERFHUB_ADMIN_TOKEN"
TOKEN_FILE = "admin-token"


class Unauthorized(NerfhubError):  # noqa: N818 (names what happened)
    http_status = 401


class Forbidden(NerfhubError):  # noqa: N818 (names what happened)
    http_status = 403


def resolve_token(configured: str | None, token_file: Path) -> str:
    """The admin token: configured, else ``$NERFHUB_ADMIN_TOKEN``, else the token file
    (created with a fresh random token, mode 0600, if missing)."""
    token = configured or os.environ.get(TOKEN_ENV)
    if token:
        if len(token) < 16:
            raise NerfhubError(f"{TOKEN_ENV} must be at least 16 characters")
        return token
    try:
        existing = token_file.read_text().strip()
        if existing:
            return existing
    except FileNotFoundError:
        pass
    token = secrets.token_urlsafe(32)
    token_file.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(token_file, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as fh:
        fh.write(token + "\n")
    return token


def check_bearer(request: web.Request, token: str) -> None:
    auth = request.headers.get("Authorization")
    if auth is None:
        exc = Unauthorized("admin endpoints need an Authorization: Bearer <token> header")
        raise exc
    scheme, _, given = auth.partition(" ")
    if scheme.lower() != "bearer" or not given.strip():
        raise Unauthorized("admin endpoints take Authorization: Bearer <token>")
    if not hmac.compare_digest(given.strip().encode(), token.encode()):
        raise Forbidden("wrong admin token")


def has_bearer(request: web.Request, token: str) -> bool:
    """Whether ``request`` carries the right bearer token (no error when it does not)."""
    scheme, _, given = request.headers.get("Authorization", "").partition(" ")
    return scheme.lower() == "bearer" and hmac.compare_digest(
        given.strip().encode(), token.encode()
    )
