"""One load in Chromium (``browser.browser_load``) against a real ``nerfhub serve``: the
throttle limits the scene's bytes, and a load reports its first frame or the viewer's
error, with or without the fps window."""

from __future__ import annotations

from typing import Any

import pytest

from nerfhub.errors import InputError
from nerfhub.offline.evaluate.e2e.browser import browser_load
from nerfhub.offline.evaluate.e2e.servers import get_json

QUERY = "scene=small&view=test:0&bench=off&variant=baseline"


@pytest.mark.browser
def test_the_scene_crosses_the_throttled_network(browser: Any, server: str) -> None:
    """``throttle``'s rules really limit the scene's bytes (the viewer's code is exempt): at a
    rate that gives the baseline's bytes 3 s, its blobs take at least that long, far above
    the loopback (a fixed low rate left too thin a margin for a small baseline on a loaded
    machine)."""
    manifest = get_json(f"{server}/scenes/small?variant=baseline")
    size = sum(int(a["size"]) for a in manifest["assets"].values())
    mbps = size * 8 / 3.0 / 1e6
    slow = browser_load(browser, server, QUERY, (mbps, 20.0), fps_window=False)
    fast = browser_load(browser, server, QUERY, None, fps_window=False)
    assert slow.bytes == size
    transfer_ms = slow.bytes * 8 / (mbps * 1e6) * 1000
    assert slow.network_ms is not None
    assert fast.network_ms is not None
    assert slow.network_ms >= 0.9 * transfer_ms, (slow.network_ms, transfer_ms)
    assert fast.network_ms < 0.5 * slow.network_ms, (fast.network_ms, slow.network_ms)
    assert not slow.console_errors


@pytest.mark.browser
def test_a_load_reports_its_first_frame_or_the_viewers_error(browser: Any, server: str) -> None:
    """Without an fps window a load reports back from its first frame's own task (frame,
    manifest, timings), the same frame a load with the window captures at its end; a viewer
    error fails the load with the viewer's message, either way."""
    quick = browser_load(browser, server, QUERY, None, fps_window=False)
    full = browser_load(browser, server, QUERY, None, fps_window=True)
    assert quick.variant == full.variant == "baseline"
    assert quick.frame is not None
    assert full.frame is not None
    assert quick.frame.shape == full.frame.shape
    assert (quick.frame == full.frame).all()  # the software GPU draws the same pixels
    assert quick.network_ms is not None
    assert quick.network_ms > 0
    assert quick.wire_bytes > 0
    assert quick.fps is None
    assert full.fps is not None
    for fps_window in (False, True):
        with pytest.raises(InputError, match="no scene 'nope'"):
            browser_load(
                browser, server, "scene=nope&view=test:0&bench=off", None, fps_window=fps_window
            )
