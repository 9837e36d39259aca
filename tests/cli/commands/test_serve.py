"""``nerfhub serve`` (cli/commands/serve.py, server/run.py): sizes, refused settings, and a
real server that answers, logs JSON per request and stops on SIGINT."""

from __future__ import annotations

import argparse
import json
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from nerfhub.cli.commands.serve import byte_size
from tests.cli.conftest import nerfhub


@pytest.mark.parametrize(
    ("text", "size"),
    [("512M", 512 << 20), ("2G", 2 << 30), ("2GiB", 2 << 30), ("1.5k", 1536), ("4096", 4096)],
)
def test_cache_sizes_take_binary_suffixes(text: str, size: int) -> None:
    assert byte_size(text) == size


@pytest.mark.parametrize("text", ["", "lots", "0", "-1G"])
def test_bad_cache_sizes_are_usage_errors(text: str) -> None:
    with pytest.raises(argparse.ArgumentTypeError):
        byte_size(text)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        ([], "exactly one of --store"),
        (["--store", "nowhere"], "no such store folder"),
        (["--origin", "ftp://x"], "http(s) URL"),
        (["--origin", "http://x:1"], "--cache-dir"),
    ],
)
def test_refused_settings_exit_2(tmp_path: Path, args: list[str], message: str) -> None:
    res = nerfhub("serve", *args, cwd=tmp_path)
    assert res.returncode == 2
    assert message in res.stderr


def test_serve_answers_logs_json_and_stops_on_sigint(tmp_path: Path) -> None:
    store = tmp_path / "store"
    store.mkdir()
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    proc = subprocess.Popen(
        [sys.executable, "-m", "nerfhub", "serve", "--store", str(store), "--port", str(port)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        health = None
        deadline = time.monotonic() + 60
        while health is None and time.monotonic() < deadline and proc.poll() is None:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/healthz", timeout=2) as r:
                    health = json.load(r)
            except OSError:
                time.sleep(0.2)
        assert health is not None, "the server never answered"
        assert health["mode"] == "origin"
    finally:
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err[-2000:]
    assert f"nerfhub serve (origin mode, {store}) on http://127.0.0.1:{port}/" in out
    logged = [json.loads(line) for line in err.splitlines() if line.startswith("{")]
    assert any(e["path"] == "/healthz" and e["status"] == 200 for e in logged), err
