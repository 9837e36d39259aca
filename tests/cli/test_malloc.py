"""Training and profiling re-execute under jemalloc (``nerfhub.cli.malloc``)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from nerfhub.cli.malloc import MALLOC_CONF, MARK, preload_env


def test_heavy_commands_restart_under_jemalloc_once(tmp_path: Path) -> None:
    lib = tmp_path / "libjemalloc.so.2"
    lib.write_bytes(b"")
    paths = [str(tmp_path / "missing.so"), str(lib)]
    env = preload_env({"PATH": "/bin", "LD_PRELOAD": "libother.so"}, "build", paths)
    assert env is not None
    assert env["LD_PRELOAD"] == f"{lib} libother.so"  # first, the caller's kept
    assert env["MALLOC_CONF"] == MALLOC_CONF
    assert env[MARK] == "1"
    assert env["PATH"] == "/bin"
    kept = preload_env({"MALLOC_CONF": "narenas:1"}, "train", paths)
    assert kept is not None
    assert kept["MALLOC_CONF"] == "narenas:1"  # a caller's jemalloc settings win
    for command in ("serve", "bench", "demo", "render", None):
        assert preload_env({}, command, paths) is None
    assert preload_env({MARK: "1"}, "train", paths) is None  # the re-executed process
    assert preload_env({"NERFHUB_MALLOC": "system"}, "train", paths) is None
    assert preload_env({"LD_PRELOAD": "/opt/libjemalloc.so"}, "train", paths) is None
    assert preload_env({}, "profile", [str(tmp_path / "missing.so")]) is None


def test_the_console_script_still_explains_bad_input(tmp_path: Path) -> None:
    """Re-executed or not, a bad ``profile`` is exit 2 with the message."""
    for malloc in ("jemalloc", "system"):
        env = {**os.environ, "NERFHUB_MALLOC": malloc}
        env.pop(MARK, None)
        proc = subprocess.run(
            [sys.executable, "-m", "nerfhub", "profile", "--store", str(tmp_path), "--name", "x"],
            capture_output=True,
            text=True,
            env=env,
            timeout=120,
            check=False,
        )
        assert proc.returncode == 2, proc.stderr
        assert "scene 'x' has no trained model" in proc.stderr
