"""Catalog refs: publish/get, optimistic concurrency, locking, refusals that change nothing."""

from __future__ import annotations

import copy
import errno
import hashlib
import json
import multiprocessing
import os
import re
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import pytest

from nerfhub.cache import catalog as catalog_module
from nerfhub.cache.catalog import (
    CATALOG_SCHEMA,
    CatalogConflict,
    CatalogCorrupt,
    CatalogEntry,
    CatalogError,
    Catalogs,
    InvalidSceneName,
    SceneNotFound,
    canonical_bytes,
    check_blobs_present,
    validate_catalog,
)
from nerfhub.cache.store import BlobStore, InvalidBlobName, StoreWriteError
from nerfhub.cache.verify import BlobCorrupt
from tests.cache.factories import make_catalog, publish_repeatedly


@pytest.fixture
def store(tmp_path: Path) -> BlobStore:
    return BlobStore(tmp_path / "store")


@pytest.fixture
def catalogs(store: BlobStore) -> Catalogs:
    return Catalogs(store)


@pytest.fixture
def doc(store: BlobStore) -> dict[str, Any]:
    return make_catalog(store, "demo")


def snapshot(store: BlobStore) -> tuple[list[str], list[str]]:
    """Everything a refused operation must leave as it was: blobs and catalog files."""
    cat = store.root / "catalogs"
    files = sorted(p.name for p in cat.iterdir()) if cat.is_dir() else []
    return list(store), [f for f in files if not f.endswith(".lock")]


def ref_of(store: BlobStore, name: str) -> dict[str, Any]:
    data: dict[str, Any] = json.loads((store.root / "catalogs" / f"{name}.json").read_text())
    return data


# -- publish and get ------------------------------------------------------------------------


def test_publish_then_get_round_trips(catalogs: Catalogs, doc: dict[str, Any]) -> None:
    published = catalogs.publish("demo", doc)
    got = catalogs.get("demo")
    assert got == published
    assert got.document == validate_catalog(doc)
    assert got.generation == 1


def test_the_catalog_is_a_blob_of_its_canonical_bytes(
    catalogs: Catalogs, store: BlobStore, doc: dict[str, Any]
) -> None:
    entry = catalogs.publish("demo", doc)
    data = canonical_bytes(validate_catalog(doc))
    assert entry.sha256 == hashlib.sha256(data).hexdigest()
    assert store.read(entry.sha256) == data


def test_the_ref_file_names_the_blob_and_generation(
    catalogs: Catalogs, store: BlobStore, doc: dict[str, Any]
) -> None:
    entry = catalogs.publish("demo", doc)
    ref = ref_of(store, "demo")
    assert ref == {
        "name": "demo",
        "sha256": entry.sha256,
        "generation": 1,
        "updated": entry.updated,
    }
    assert entry.updated.endswith("+00:00")


def test_each_publish_increments_the_generation(catalogs: Catalogs, doc: dict[str, Any]) -> None:
    generations = [catalogs.publish("demo", doc).generation for _ in range(3)]
    assert generations == [1, 2, 3]


def test_equal_documents_publish_the_same_blob(catalogs: Catalogs, doc: dict[str, Any]) -> None:
    first = catalogs.publish("demo", doc)
    reordered = {k: doc[k] for k in reversed(list(doc))}
    reordered["baseline"] = {**doc["baseline"], "psnr_db": int(doc["baseline"]["psnr_db"])}
    assert catalogs.publish("demo", reordered).sha256 == first.sha256


def test_names_lists_published_scenes_sorted(catalogs: Catalogs, store: BlobStore) -> None:
    assert catalogs.names() == []
    for name in ("zeta", "alpha", "m.1"):
        catalogs.publish(name, make_catalog(store, name))
    assert catalogs.names() == ["alpha", "m.1", "zeta"]


def test_remove_unpublishes_but_keeps_blobs(
    catalogs: Catalogs, store: BlobStore, doc: dict[str, Any]
) -> None:
    entry = catalogs.publish("demo", doc)
    catalogs.remove("demo")
    assert catalogs.names() == []
    assert store.has(entry.sha256)
    with pytest.raises(SceneNotFound):
        catalogs.get("demo")
    with pytest.raises(SceneNotFound):
        catalogs.remove("demo")


def test_get_of_unknown_scene_is_404_listing_known_ones(
    catalogs: Catalogs, store: BlobStore
) -> None:
    catalogs.publish("lego", make_catalog(store, "lego"))
    catalogs.publish("fern", make_catalog(store, "fern"))
    with pytest.raises(SceneNotFound) as info:
        catalogs.get("chair")
    assert info.value.http_status == 404
    assert str(info.value) == "no scene 'chair'; known scenes: fern, lego"


def test_get_of_an_empty_store_says_there_are_no_scenes(catalogs: Catalogs) -> None:
    with pytest.raises(SceneNotFound, match="no scenes yet"):
        catalogs.get("lego")


@pytest.mark.parametrize("name", ["../etc/passwd", "Lego", "", "a/b", ".hidden", "x" * 65])
@pytest.mark.parametrize("action", ["get", "publish", "remove"])
def test_bad_scene_names_are_refused(
    catalogs: Catalogs, doc: dict[str, Any], action: str, name: str
) -> None:
    args = (name, doc) if action == "publish" else (name,)
    with pytest.raises(InvalidSceneName, match="starting with a letter or digit"):
        getattr(catalogs, action)(*args)
    assert not catalogs.root.exists()


# -- optimistic concurrency -----------------------------------------------------------------


def test_expect_none_creates_only(catalogs: Catalogs, doc: dict[str, Any]) -> None:
    catalogs.publish("demo", doc, expect=None)
    with pytest.raises(CatalogConflict, match="someone else published generation 1") as info:
        catalogs.publish("demo", doc, expect=None)
    assert info.value.http_status == 409


def test_expect_current_sha_publishes(catalogs: Catalogs, doc: dict[str, Any]) -> None:
    first = catalogs.publish("demo", doc)
    doc["provenance"]["seed"] = 1
    assert catalogs.publish("demo", doc, expect=first.sha256).generation == 2


def test_expect_stale_sha_conflicts_and_changes_nothing(
    catalogs: Catalogs, store: BlobStore, doc: dict[str, Any]
) -> None:
    first = catalogs.publish("demo", doc)
    doc["provenance"]["seed"] = 1
    second = catalogs.publish("demo", doc)
    doc["provenance"]["seed"] = 2
    before = snapshot(store)
    with pytest.raises(CatalogConflict, match="someone else published generation 2"):
        catalogs.publish("demo", doc, expect=first.sha256)
    assert snapshot(store) == before
    assert catalogs.get("demo") == second


def test_expect_sha_of_a_removed_scene_conflicts(catalogs: Catalogs, doc: dict[str, Any]) -> None:
    first = catalogs.publish("demo", doc)
    catalogs.remove("demo")
    with pytest.raises(CatalogConflict, match="does not exist"):
        catalogs.publish("demo", doc, expect=first.sha256)


def test_expect_must_be_a_sha256(catalogs: Catalogs, doc: dict[str, Any]) -> None:
    with pytest.raises(InvalidBlobName, match="invalid blob name"):
        catalogs.publish("demo", doc, expect="../x")


def test_threads_publishing_at_once_serialize(catalogs: Catalogs, doc: dict[str, Any]) -> None:
    barrier = threading.Barrier(4)

    def writer(i: int) -> None:
        mine = copy.deepcopy(doc)
        mine["provenance"]["writer"] = i
        barrier.wait()
        for _ in range(5):
            catalogs.publish("demo", mine)

    threads = [threading.Thread(target=writer, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert catalogs.get("demo").generation == 20


def test_processes_publishing_at_once_never_corrupt_the_ref(
    catalogs: Catalogs, store: BlobStore, doc: dict[str, Any]
) -> None:
    catalogs.publish("demo", doc)
    ctx = multiprocessing.get_context("spawn")
    start = ctx.Barrier(3)
    procs = [
        ctx.Process(target=publish_repeatedly, args=(str(store.root), "demo", 15, tag, start))
        for tag in ("a", "b")
    ]
    for p in procs:
        p.start()
    start.wait()
    # Meanwhile a reader always sees one whole generation, never going backwards.
    seen: list[CatalogEntry] = []
    while any(p.is_alive() for p in procs):
        seen.append(catalogs.get("demo"))
    for p in procs:
        p.join()
        assert p.exitcode == 0
    assert [e.generation for e in seen] == sorted(e.generation for e in seen)
    final = catalogs.get("demo")
    assert final.generation == 1 + 2 * 15
    assert final.document["provenance"]["writer"] in ("a", "b")


# -- refusals change nothing ----------------------------------------------------------------


def test_an_invalid_document_writes_nothing(
    catalogs: Catalogs, store: BlobStore, doc: dict[str, Any]
) -> None:
    doc["variants"]["16"][0]["size_bytes"] = -1
    before = snapshot(store)
    with pytest.raises(CatalogError, match=r"variants\.16\[0\]\.size_bytes"):
        catalogs.publish("demo", doc)
    assert snapshot(store) == before


def test_a_document_for_another_scene_is_refused(catalogs: Catalogs, doc: dict[str, Any]) -> None:
    with pytest.raises(CatalogError, match="for scene 'demo', not 'lego'") as info:
        catalogs.publish("lego", doc)
    assert info.value.path == "name"


def test_a_catalog_referencing_a_missing_blob_is_refused(
    catalogs: Catalogs, store: BlobStore, doc: dict[str, Any]
) -> None:
    catalogs.publish("demo", doc)
    missing = doc["variants"]["32"][1]["blobs"]["mlp"]["sha256"]
    store.remove(missing)
    before = snapshot(store)
    generation = ref_of(store, "demo")["generation"]
    doc["provenance"]["seed"] = 7
    expected = re.escape(f"{missing} (variants.32[1].blobs.mlp) is missing")
    with pytest.raises(CatalogError, match=expected):
        catalogs.publish("demo", doc)
    assert snapshot(store) == before
    assert ref_of(store, "demo")["generation"] == generation


def test_a_blob_of_the_wrong_size_counts_as_wrong(store: BlobStore, doc: dict[str, Any]) -> None:
    blob = doc["baseline"]["blobs"]["feat0"]
    blob["size"] += 1
    doc["baseline"]["size_bytes"] += 1
    with pytest.raises(CatalogError, match="the catalog says"):
        check_blobs_present(validate_catalog(doc), store)


def test_a_newer_schema_is_refused_by_publish(catalogs: Catalogs, doc: dict[str, Any]) -> None:
    doc["schema"] = CATALOG_SCHEMA + 1
    with pytest.raises(CatalogError, match="upgrade nerfhub"):
        catalogs.publish("demo", doc)
    assert catalogs.names() == []


def test_a_newer_schema_in_the_store_is_refused_by_get(
    catalogs: Catalogs, store: BlobStore, doc: dict[str, Any]
) -> None:
    entry = catalogs.publish("demo", doc)
    newer = {**doc, "schema": CATALOG_SCHEMA + 1}
    sha = store.put(json.dumps(newer).encode())
    ref_path = store.root / "catalogs" / "demo.json"
    ref_path.write_text(json.dumps({**ref_of(store, "demo"), "sha256": sha}))
    with pytest.raises(CatalogError, match="upgrade nerfhub"):
        catalogs.get("demo")
    assert entry.sha256 != sha


def test_a_full_disk_while_writing_the_ref_keeps_the_old_generation(
    catalogs: Catalogs, store: BlobStore, doc: dict[str, Any], monkeypatch: pytest.MonkeyPatch
) -> None:
    first = catalogs.publish("demo", doc)

    def full(*args: object, **kwargs: object) -> None:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(catalog_module, "atomic_write_text", full)
    doc["provenance"]["seed"] = 3
    with pytest.raises(StoreWriteError, match="No space left on device") as info:
        catalogs.publish("demo", doc)
    assert info.value.http_status == 507
    assert catalogs.get("demo") == first


# -- damage is reported, not served ---------------------------------------------------------


def test_a_damaged_ref_is_catalog_corrupt(catalogs: Catalogs, store: BlobStore) -> None:
    (store.root / "catalogs").mkdir(parents=True)
    (store.root / "catalogs" / "demo.json").write_text('{"name": "demo", "sha256": "../x"}')
    with pytest.raises(CatalogCorrupt, match="damaged") as info:
        catalogs.get("demo")
    assert info.value.http_status == 500


def test_get_verifies_the_catalog_blob(
    catalogs: Catalogs, store: BlobStore, doc: dict[str, Any]
) -> None:
    entry = catalogs.publish("demo", doc)
    path = store.path(entry.sha256)
    path.chmod(0o644)
    data = bytearray(path.read_bytes())
    data[10] ^= 0x20
    path.write_bytes(bytes(data))
    with pytest.raises(BlobCorrupt, match=entry.sha256):
        catalogs.get("demo")


def test_a_ref_to_a_vanished_blob_is_catalog_corrupt(
    catalogs: Catalogs, store: BlobStore, doc: dict[str, Any]
) -> None:
    entry = catalogs.publish("demo", doc)
    store.remove(entry.sha256)
    with pytest.raises(CatalogCorrupt, match="which the store lacks"):
        catalogs.get("demo")


# -- the lean server's import ---------------------------------------------------------------

LEAN_IMPORT = """
import sys
before = set(sys.modules)
import nerfhub.cache.catalog
new = {m.split(".")[0] for m in set(sys.modules) - before}
print(",".join(sorted(new - set(sys.stdlib_module_names))))
"""


def test_the_cache_imports_only_the_standard_library_and_nerfhub() -> None:
    out = subprocess.run(
        [sys.executable, "-c", LEAN_IMPORT], capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "nerfhub"
