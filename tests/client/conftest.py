"""A trained, profiled store served by a real ``nerfhub serve`` and Debian's Chromium driven
by Playwright (docs/facts.md: never ``playwright install``; SwiftShader gives WebGL2 headless).

The store holds scene ``small`` (the small built-in scene, trained and profiled with the
CI-sized settings of the offline tests) and scene ``broken`` (``small``'s catalog with a
geometry blob that is not Draco, for the decode-error path).
"""

from __future__ import annotations

import copy
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from nerfhub.cache.catalog import Catalogs
from nerfhub.cache.store import BlobStore
from nerfhub.offline.evaluate.e2e.config import CHROMIUM, CHROMIUM_ARGS
from nerfhub.offline.evaluate.e2e.servers import serve
from nerfhub.offline.profile.profiler import ProfileConfig
from nerfhub.offline.profile.search import SearchConfig
from nerfhub.offline.publish.build import profile_stored, scene_work
from tests.offline.training_fixtures import copy_of_small_training

PROFILE = ProfileConfig(search=SearchConfig(pop_size=20, max_generations=4), views=3, workers=1)


@pytest.fixture(scope="session")
def viewer_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("store")
    copy_of_small_training(tmp_path_factory, scene_work(root, "small") / "train")
    profile_stored(root, "small", PROFILE, log=lambda _: None)
    blobs = BlobStore(root)
    catalogs = Catalogs(blobs)
    doc: dict[str, Any] = copy.deepcopy(dict(catalogs.get("small").document))
    doc["name"] = "broken"
    garbage = b"this is not a Draco mesh" * 40
    ref = {
        "sha256": blobs.put(garbage),
        "size": len(garbage),
        "media_type": "application/vnd.google.draco",
    }
    doc["variants"] = {w: vs[:1] for w, vs in doc["variants"].items()}
    for v in [doc["baseline"], *(vs[0] for vs in doc["variants"].values())]:
        v["size_bytes"] += len(garbage) - v["blobs"]["geometry"]["size"]
        v["blobs"]["geometry"] = dict(ref)
    catalogs.publish("broken", json.loads(json.dumps(doc)))
    return root


@pytest.fixture(scope="session")
def server(viewer_store: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """``nerfhub serve`` on the store (the harness's own launcher); yields its base URL."""
    with serve(viewer_store, tmp_path_factory.mktemp("server") / "serve.log") as base:
        yield base


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    """Chromium, for one test module at a time: Playwright's sync API runs an event loop
    in this thread while it is started, which the asyncio tests that follow must not
    find still running."""
    if not CHROMIUM.exists():
        pytest.fail(
            "Debian's chromium is missing: `make test` installs it (scripts/setup.sh --browser)"
        )
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()


@pytest.fixture
def page(browser: Any) -> Iterator[Any]:
    """A fresh context (empty cache and localStorage); console errors are collected."""
    context = browser.new_context(viewport={"width": 1100, "height": 900})
    pg = context.new_page()
    pg.console_errors = []
    pg.on("console", lambda m: pg.console_errors.append(m.text) if m.type == "error" else None)
    pg.on("pageerror", lambda e: pg.console_errors.append(str(e)))
    try:
        yield pg
    finally:
        context.close()
