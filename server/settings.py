"""Server settings: one frozen dataclass, validated once at the edge (docs/conventions.md).

Origin mode serves a local store (``store``); edge mode (``origin``) pulls catalogs, LUTs
and blobs from another nerfhub server and keeps blobs in a size-limited diskcache
(``cache_dir``, ``cache_size``).
"""

from __future__ import annotations

import ipaddress
import os
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from urllib.parse import urlsplit

from nerfhub.errors import InputError

DEFAULT_PORT = 8080
#: the largest request body any endpoint accepts (LUT reports, admin commands)
MAX_BODY_BYTES = 64 * 1024
#: the environment variable an edge takes its origin token from (``Settings.origin_token``)
ORIGIN_TOKEN_ENV = "NERFHUB_ORIGIN_TOKEN"


@dataclass(frozen=True)
class Settings:
    #: origin mode: the content-addressed store to serve
    store: Path | None = None
    #: edge mode: the origin's base URL (http://host:port)
    origin: str | None = None
    #: edge mode: where the blob cache lives, and its size limit in bytes
    cache_dir: Path | None = None
    cache_size: int = 1 << 30
    #: listen address (127.0.0.1 unless told otherwise) and port
    host: str = "127.0.0.1"
    port: int = DEFAULT_PORT
    #: the admin bearer token (``NERFHUB_ADMIN_TOKEN``); None: generated into ``token_file``
    admin_token: str | None = None
    #: where a generated admin token is written (mode 0600); default: beside the store/cache
    token_file: Path | None = None
    #: the viewer's static files (``client/``); None: the packaged checkout's client/
    client_dir: Path | None = None
    #: seconds a catalog is served before its ref is checked again (the edge: revalidated
    #: against the origin by ETag; the origin: re-read from disk when it changed)
    catalog_ttl_s: float = 2.0
    #: ``Cache-Control: max-age`` of negotiated manifests (short: they depend on the LUT)
    manifest_max_age_s: int = 60
    #: edge mode: the origin's admin token (``NERFHUB_ORIGIN_TOKEN``), sent as a bearer
    #: token so that the origin rate-limits forwarded LUT reports per viewer, not per edge
    origin_token: str | None = None
    #: edge mode: seconds to wait for the origin per request
    origin_timeout_s: float = 30.0
    #: origin mode: blobs up to this many bytes are answered from memory (0: always sendfile)
    inline_blob_bytes: int = 64 * 1024
    #: LUT reports accepted per client address per minute
    lut_reports_per_minute: int = 6
    access_log: bool = True
    #: JSON blobs (MLPs) gzip'd for clients that accept it (``server/coding.py``)
    content_coding: bool = True

    def validate(self) -> Settings:
        if (self.store is None) == (self.origin is None):
            raise InputError(
                "give exactly one of --store STORE (origin mode) or --origin URL (edge mode)"
            )
        if self.origin is not None:
            parts = urlsplit(self.origin)
            if parts.scheme not in ("http", "https") or not parts.netloc:
                raise InputError(f"--origin must be an http(s) URL, got {self.origin!r}")
            if self.cache_dir is None:
                raise InputError("edge mode needs --cache-dir DIR for its blob cache")
            if self.cache_size < 1 << 20:
                raise InputError(f"--cache-size must be at least 1 MiB, got {self.cache_size}")
        if self.store is not None and not self.store.is_dir():
            raise InputError(
                f"{self.store}: no such store folder (build one with nerfhub build ... "
                "--store STORE)"
            )
        if not 0 <= self.port <= 65535:
            raise InputError(f"--port must be 0..65535, got {self.port}")
        try:
            ipaddress.ip_address(self.host)
        except ValueError:
            if not self.host or len(self.host) > 253:
                raise InputError(f"--host {self.host!r} is not an address or host name") from None
        if self.catalog_ttl_s < 0 or self.manifest_max_age_s < 0:
            raise InputError("catalog_ttl_s and manifest_max_age_s must be >= 0")
        return self

    def with_environment(self, environ: Mapping[str, str] = os.environ) -> Settings:
        """These settings with the origin token ``environ`` gives (``$NERFHUB_ORIGIN_TOKEN``;
        unset or empty: none), validated: how ``nerfhub serve`` and ``demo`` make theirs."""
        return replace(self, origin_token=environ.get(ORIGIN_TOKEN_ENV) or None).validate()

    @property
    def mode(self) -> str:
        return "origin" if self.store is not None else "edge"

    @property
    def state_dir(self) -> Path:
        """Where the server keeps its own files (LUTs, the generated admin token)."""
        base = self.store if self.store is not None else self.cache_dir
        assert base is not None
        return base
