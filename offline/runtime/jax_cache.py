"""JAX's persistent compilation cache, on for every offline command and its worker processes.

Training and profiling jit a few dozen steps per scene (one per grid size, batch bucket and
MLP width). On a small scene compiling is most of the work (the test scene's training,
``tests/offline/training_fixtures.small_config``, is several times faster with a warm
cache). A warm cache helps every rerun: a resumed ``nerfhub build``, a second
``nerfhub train``, each Dask worker after the first (they inherit the environment set
here).

The cache lives in ``$NERFHUB_HOME/jax-cache`` (default ``~/.cache/nerfhub/jax-cache``),
is bounded (least recently used entries evicted past ``MAX_BYTES``, under a file lock so
concurrent processes never read a half-written entry) and keyed by JAX on the computation,
the compiler options, the jax/jaxlib versions and the device, so a stale entry is never
used. ``JAX_COMPILATION_CACHE_DIR`` and the other ``JAX_*`` variables keep their meaning
when set; ``NERFHUB_JAX_CACHE=off`` turns the cache off.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

#: the cache's size bound (a scene's training writes far less)
MAX_BYTES = 1 << 30
#: every compilation is cached: the slow ones are few, the many short ones add up
MIN_COMPILE_SECONDS = 0.0
_OFF = ("0", "off", "false", "no")


def home() -> Path:
    """``$NERFHUB_HOME``, or ``~/.cache/nerfhub``."""
    env = os.environ.get("NERFHUB_HOME")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "nerfhub"


def is_off() -> bool:
    """Whether ``NERFHUB_JAX_CACHE`` turns the cache off."""
    return os.environ.get("NERFHUB_JAX_CACHE", "").strip().lower() in _OFF


def configure() -> Path | None:
    """Turn the cache on for this process and its children (no-op when turned off);
    returns its folder. Settings go through the environment, which JAX reads when it is
    imported and child processes inherit; a JAX already imported is configured directly."""
    if is_off():
        return None
    folder = os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(home() / "jax-cache"))
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", str(MIN_COMPILE_SECONDS))
    os.environ.setdefault("JAX_COMPILATION_CACHE_MAX_SIZE", str(MAX_BYTES))
    if "jax" in sys.modules:
        import jax

        jax.config.update("jax_compilation_cache_dir", folder)
        jax.config.update(
            "jax_persistent_cache_min_compile_time_secs",
            float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]),
        )
        jax.config.update(
            "jax_compilation_cache_max_size", int(os.environ["JAX_COMPILATION_CACHE_MAX_SIZE"])
        )
    return Path(folder)
