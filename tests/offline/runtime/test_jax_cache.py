"""The persistent compilation cache every offline command turns on (runtime/jax_cache.py)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

#: configure, then compile one small function, as an offline command would
SNIPPET = (
    "from nerfhub.offline.runtime.jax_cache import configure; configure(); "
    "import jax, jax.numpy as jnp; "
    "print(float(jax.jit(lambda x: (x * 3.0 + 1.0).sum())(jnp.arange(4.0))))"
)


def _run(home: Path, **env: str) -> subprocess.CompletedProcess[str]:
    clean = {k: v for k, v in os.environ.items() if not k.startswith(("JAX_", "NERFHUB_"))}
    return subprocess.run(
        [sys.executable, "-c", SNIPPET],
        env={**clean, "NERFHUB_HOME": str(home), **env},
        capture_output=True,
        text=True,
        timeout=120,
    )


def _entries(folder: Path) -> set[str]:
    return {p.name for p in folder.glob("*-cache")} if folder.is_dir() else set()


def test_a_second_process_reuses_the_first_ones_compilations(tmp_path: Path) -> None:
    first = _run(tmp_path)
    assert first.returncode == 0, first.stderr
    assert first.stdout.strip() == "22.0"
    cached = _entries(tmp_path / "jax-cache")
    assert cached, "nothing was cached in NERFHUB_HOME/jax-cache"
    stamps = {p: p.stat().st_mtime_ns for p in (tmp_path / "jax-cache").glob("*-cache")}
    second = _run(tmp_path)
    assert second.returncode == 0, second.stderr
    assert second.stdout.strip() == "22.0"
    # the same computations: read back, nothing compiled and written anew
    assert _entries(tmp_path / "jax-cache") == cached
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps


def test_an_explicit_jax_folder_wins_and_off_turns_it_off(tmp_path: Path) -> None:
    chosen = tmp_path / "chosen"
    res = _run(tmp_path / "home", JAX_COMPILATION_CACHE_DIR=str(chosen))
    assert res.returncode == 0, res.stderr
    assert _entries(chosen)
    assert not (tmp_path / "home" / "jax-cache").exists()
    res = _run(tmp_path / "off", NERFHUB_JAX_CACHE="off")
    assert res.returncode == 0, res.stderr
    assert not (tmp_path / "off" / "jax-cache").exists()


@pytest.mark.parametrize("value", ["0", "off", "false", "no", " OFF "])
def test_off_values(value: str, monkeypatch: pytest.MonkeyPatch) -> None:
    from nerfhub.offline.runtime import jax_cache

    monkeypatch.setenv("NERFHUB_JAX_CACHE", value)
    assert jax_cache.is_off()
    assert jax_cache.configure() is None
