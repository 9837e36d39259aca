"""nerfhub: context-aware serving of MobileNeRF-style neural 3D scenes.

The import names map the repository's fixed top-level folders (see pyproject.toml):
``nerfhub.offline`` (offline/), ``nerfhub.cache`` (cache/), ``nerfhub.server`` (server/).
This root package holds only the console entry point and the error base; importing it
never imports JAX, so a serving node starts lean.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("nerfhub")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0"

__all__ = ["__version__"]
