"""``nerfhub demo`` (cli/commands/demo.py, offline/publish/demo.py): build once, then serve."""

from __future__ import annotations

import hashlib
import json
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from tests.cli.conftest import nerfhub
from tests.offline.training_fixtures import shared_small_training, small_overrides


@pytest.mark.slow
def test_demo_builds_publishes_and_serves_the_builtin_scene(
    tmp_path: Path, tmp_path_factory: pytest.TempPathFactory
) -> None:
    """The README's first command: build once (train, profile, publish), then serve it."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    # The README's command, made small: the built-in scene at the training tests' size (in
    # the home as the demo leaves it, so it says "already built") trained with their short
    # recipe through --set (compiled already by the suite's shared training of that very
    # scene) and a small search (the search itself is test_profiler's). The flow is what
    # this tests.
    data, _ = shared_small_training(tmp_path_factory)
    shutil.copytree(data, tmp_path / "scenes" / "builtin")
    search = ["--views", "3", "--generations", "3", "--population", "20"]
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "nerfhub",
            "demo",
            "--home",
            str(tmp_path),
            "--port",
            str(port),
            *search,
            *small_overrides(),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        manifest = None
        deadline = time.monotonic() + 900
        while time.monotonic() < deadline and proc.poll() is None:
            try:
                url = f"http://127.0.0.1:{port}/scenes/builtin"
                with urllib.request.urlopen(url, timeout=2) as resp:
                    manifest = json.load(resp)
                    break
            except OSError:
                time.sleep(1)
        assert manifest is not None, "the demo never served the scene"
        assert manifest["scene"] == "builtin"
        assert set(manifest["assets"]) == {"geometry", "feat0", "feat1", "mlp"}
        sha = manifest["assets"]["mlp"]["sha256"]
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/assets/{sha}") as resp:
            assert hashlib.sha256(resp.read()).hexdigest() == sha
    finally:
        proc.send_signal(signal.SIGINT)  # graceful shutdown
        out, err = proc.communicate(timeout=60)
    assert proc.returncode == 0, err[-2000:]
    assert f"http://127.0.0.1:{port}/?scene=builtin" in out
    assert "the built-in scene is already built" in out
    assert "training it with the tiny preset" in out
    assert "preset tiny" in out  # with the --set of the short recipe
    assert "PSNR" in out
    gens = [int(g) for g in re.findall(r"evaluated in (\d+) generations", out)]
    assert len(gens) == 4, gens  # every width
    assert max(gens) <= 3, gens  # with the search asked for
    assert (tmp_path / "store" / "catalogs" / "builtin.json").is_file()
    again = nerfhub("demo", "--home", tmp_path, "--no-serve")
    assert again.returncode == 0, again.stderr
    assert "already built" in again.stdout
    assert "already published" in again.stdout


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--set", "field.bogus=1"], "bogus"),
        (["--set", "texels.batch=0"], "batch"),
        (["--population", "2"], "pop_size"),
    ],
)
def test_demo_bad_settings_exit_2_before_writing_anything(
    tmp_path: Path, extra: list[str], message: str
) -> None:
    home = tmp_path / "home"
    res = nerfhub("demo", "--home", home, "--no-serve", *extra)
    assert res.returncode == 2
    assert message in res.stderr
    assert not home.exists()  # not even the built-in scene
