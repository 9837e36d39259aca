"""The origin the benchmark loads from: ``nerfhub serve`` on a store, in a subprocess on a
free port, and the two HTTP calls the harness makes to it (catalog and negotiation reads,
LUT reports). The HTTP contract is docs/serving.md.
"""

from __future__ import annotations

import json
import os
import secrets
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from nerfhub.errors import InputError
from nerfhub.offline.evaluate.e2e.config import LUT_REPORTS_PER_MINUTE

#: ``serve`` asks ``/healthz`` every ``_POLL_S`` seconds, ``_TRIES`` times
_POLL_S, _TRIES = 0.1, 600


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextmanager
def serve(
    store: Path, log_path: Path, serve_args: Sequence[str] = (), python: str = sys.executable
) -> Iterator[str]:
    """``nerfhub serve --store STORE`` (and ``serve_args``, e.g. ``("--client-dir", DIR)``
    to measure another viewer) on a free port under ``python`` (another checkout's, to
    measure its viewer), its log in ``log_path``; yields its base URL once ``/healthz``
    answers, and stops it on exit."""
    port = free_port()
    env = {**os.environ, "NERFHUB_ADMIN_TOKEN": secrets.token_hex(16)}
    cmd = [python, "-m", "nerfhub", "serve", "--store", str(store), "--port", str(port)]
    cmd += list(serve_args)
    with log_path.open("w") as log:
        proc = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT)
        base = f"http://127.0.0.1:{port}"
        try:
            for _ in range(_TRIES):
                try:
                    with urllib.request.urlopen(f"{base}/healthz", timeout=1):
                        break
                except OSError:
                    if proc.poll() is not None:
                        raise InputError(f"nerfhub serve exited; see {log_path}") from None
                    time.sleep(_POLL_S)
            else:
                raise InputError(
                    f"nerfhub serve did not answer in {_POLL_S * _TRIES:.0f} s; see {log_path}"
                )
            yield base
        finally:
            proc.terminate()
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def get_json(url: str, headers: dict[str, str] | None = None) -> Any:
    """The JSON document at ``url`` (the server's catalogs and manifests)."""
    req = urllib.request.Request(url, headers=headers or {})
    with urllib.request.urlopen(req, timeout=30) as resp:
        return json.load(resp)


class LUTPoster:
    """POSTs LUT reports (``POST /api/lut/ID``), at most the server's limit per client and
    minute (docs/serving.md)."""

    def __init__(self) -> None:
        self.sent: list[float] = []

    def post(self, base: str, device: str, report: dict[str, Any]) -> Any:
        recent = [t for t in self.sent if time.monotonic() - t < 61.0]
        if len(recent) >= LUT_REPORTS_PER_MINUTE:
            time.sleep(61.0 - (time.monotonic() - recent[0]))
        self.sent.append(time.monotonic())
        req = urllib.request.Request(
            f"{base}/api/lut/{device}",
            data=json.dumps(report).encode(),
            headers={"Content-Type": "application/json"},
            method="POST",
        )
        try:
            with urllib.request.urlopen(req, timeout=30) as resp:
                return json.load(resp)
        except urllib.error.HTTPError as exc:
            raise InputError(f"LUT report for {device} refused: {exc.read()[:300]!r}") from exc
