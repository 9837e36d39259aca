"""The browser fixtures of the viewer's tests (``tests/client/conftest.py``): a trained,
profiled store, ``nerfhub serve`` on it and Debian's Chromium."""

from tests.client.conftest import browser, server, viewer_store

__all__ = ["browser", "server", "viewer_store"]
