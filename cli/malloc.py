"""The offline pipeline under jemalloc: ``nerfhub train``, ``build`` and ``profile`` start
themselves again with Debian's ``libjemalloc2`` preloaded, when it is installed.

Why: glibc's malloc gives every block above 32 MB its own ``mmap`` and returns it on
``free``, so each field training step's large buffers (XLA's and the host's ray × sample
arrays) come back as fresh pages, and a large scene's training spends much of its time in
page faults. jemalloc, told to keep what it frees (``MALLOC_CONF``: no arena apart for large
blocks, no purging), reuses them; the figures are in docs/training.md ("Memory allocator").

``NERFHUB_MALLOC=system`` keeps glibc's; an ``LD_PRELOAD`` already naming jemalloc is left
as it is. Only the console script re-executes (``nerfhub.cli.main`` with ``argv`` None):
a caller of ``main([...])`` in its own process keeps its allocator.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path

#: where distributions install the shared library (Debian/Ubuntu multiarch, Fedora, local)
JEMALLOC_PATHS = (
    "/usr/lib/x86_64-linux-gnu/libjemalloc.so.2",
    "/usr/lib/aarch64-linux-gnu/libjemalloc.so.2",
    "/usr/lib64/libjemalloc.so.2",
    "/usr/local/lib/libjemalloc.so.2",
)
#: no arena apart for large blocks (it purges them at once), and freed pages kept
MALLOC_CONF = "oversize_threshold:0,dirty_decay_ms:-1,muzzy_decay_ms:-1"
#: the subcommands whose work is training and profiling
HEAVY_COMMANDS = frozenset({"train", "build", "profile"})
#: set in the re-executed process (no second re-execution)
MARK = "NERFHUB_MALLOC_PRELOADED"


def preload_env(
    environ: Mapping[str, str], command: str | None, paths: Sequence[str] = JEMALLOC_PATHS
) -> dict[str, str] | None:
    """The environment to re-execute ``command`` with, or None to run it as it is."""
    if command not in HEAVY_COMMANDS or environ.get(MARK):
        return None
    if environ.get("NERFHUB_MALLOC", "jemalloc") == "system":
        return None
    preload = environ.get("LD_PRELOAD", "")
    if "jemalloc" in preload:
        return None
    lib = next((p for p in paths if Path(p).is_file()), None)
    if lib is None:
        return None
    env = dict(environ)
    env["LD_PRELOAD"] = f"{lib} {preload}".strip()
    env.setdefault("MALLOC_CONF", MALLOC_CONF)
    env[MARK] = "1"
    return env


def reexec_if_heavy(command: str | None) -> None:
    """Replace this process by ``python -m nerfhub ARGS`` under jemalloc (``preload_env``)."""
    env = preload_env(os.environ, command)
    if env is None:
        return
    sys.stdout.flush()
    sys.stderr.flush()
    argv = [sys.executable, "-m", "nerfhub", *sys.argv[1:]]
    try:
        os.execve(sys.executable, argv, env)
    except OSError:  # pragma: no cover - an exec that fails leaves this process running
        return
