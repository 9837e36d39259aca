"""Suite-wide setup: one JAX compilation cache for the whole run, shared by the pytest-xdist
workers and every ``nerfhub`` subprocess the tests start (offline/runtime/jax_cache.py).

It starts empty in each run (a fresh folder, removed at the end), so no test depends on
an earlier run, and never touches the user's ``~/.cache/nerfhub``. Within a run the same
steps are compiled again and again (each CLI build, each resumed build, each Dask worker):
the small test scene's training took 300 s cold and 88 s warm on a busy 2-core machine.
"""

from __future__ import annotations

import os
import shutil
import tempfile

import pytest

_OWNED = "_NERFHUB_TEST_JAX_CACHE_OWNER"


def pytest_configure(config: pytest.Config) -> None:
    # the controller (or the only process) makes the folder; xdist workers, started after
    # this hook, inherit the environment
    from nerfhub.offline.runtime.jax_cache import configure, is_off

    if is_off():
        return
    if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
        os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="nerfhub-jax-cache-")
        os.environ[_OWNED] = str(os.getpid())
    configure()


def pytest_unconfigure(config: pytest.Config) -> None:
    if os.environ.get(_OWNED) == str(os.getpid()):
        shutil.rmtree(os.environ["JAX_COMPILATION_CACHE_DIR"], ignore_errors=True)
