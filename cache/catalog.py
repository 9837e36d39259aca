"""Per-scene catalogs: a document stored as a blob, named through a small ref file.

The format is docs/formats.md § Store and catalog.

The catalog document (its schema lives in :mod:`nerfhub.cache.schema`) is serialized
canonically and put in the :class:`~nerfhub.cache.store.BlobStore` like any other blob, so
a published catalog is immutable and its sha256 is its version. What moves is the ref::

    catalogs/<name>.json   {"name", "sha256", "generation", "updated"}   replaced atomically
    catalogs/<name>.lock   the flock that serializes writers of <name> (never deleted)

A reader reads the ref, then the blob it names: it sees one whole published generation,
old or new, never a mix. Writers take an exclusive ``flock`` on the scene's lock file, so
two publishers (threads or processes on one host) cannot both read generation N and both
write N + 1; ``expect`` adds optimistic concurrency on top (compare-and-swap on the sha),
for a writer that read a catalog, changed it, and must not overwrite someone else's
publish in between. ``publish`` validates the document and checks that the store holds
every blob it references before writing anything, so a published catalog never points at
a missing blob.

Standard library only (the lean server imports this).
"""

from __future__ import annotations

import contextlib
import enum
import json
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Final

from nerfhub.atomic import _fsync_dir, atomic_write_text
from nerfhub.cache.locking import exclusive_lock
from nerfhub.cache.schema import (
    CATALOG_SCHEMA,
    BlobRef,
    CatalogDocument,
    CatalogError,
    InvalidSceneName,
    canonical_bytes,
    catalog_blobs,
    check_scene_name,
    validate_catalog,
)
from nerfhub.cache.store import BlobNotFound, BlobStore, StoreWriteError, check_sha256
from nerfhub.errors import InputError, NerfhubError

__all__ = [
    "ANY",
    "CATALOG_SCHEMA",
    "CatalogConflict",
    "CatalogCorrupt",
    "CatalogEntry",
    "CatalogError",
    "Catalogs",
    "InvalidSceneName",
    "SceneNotFound",
    "canonical_bytes",
    "catalog_blobs",
    "check_blobs_present",
    "check_scene_name",
    "validate_catalog",
]

#: How many missing blobs or known scenes an error message spells out before "and N more".
_LIST_AT_MOST = 10


class _Any(enum.Enum):
    ANY = "ANY"


#: ``publish(..., expect=ANY)``: publish whatever the current generation is.
ANY: Final = _Any.ANY


class SceneNotFound(NerfhubError):  # noqa: N818 (names what happened)
    """No catalog of that name."""

    http_status = 404

    def __init__(self, name: str, known: list[str]) -> None:
        if known:
            listing = ", ".join(known[:_LIST_AT_MOST])
            if len(known) > _LIST_AT_MOST:
                listing += f" and {len(known) - _LIST_AT_MOST} more"
            hint = f"known scenes: {listing}"
        else:
            hint = "the store has no scenes yet"
        super().__init__(f"no scene {name!r}; {hint}")
        self.name = name
        self.known = known


class CatalogConflict(NerfhubError):  # noqa: N818 (names what happened)
    """``publish(expect=...)`` lost a race: the catalog changed since the caller read it."""

    http_status = 409


class CatalogCorrupt(NerfhubError):  # noqa: N818 (names what happened)
    """A ref file or the catalog blob it names is unreadable (damage, a manual edit)."""

    http_status = 500
    exit_code = 1


@dataclass(frozen=True)
class CatalogEntry:
    """One published generation of a scene's catalog."""

    name: str
    #: The catalog blob's sha256: the version to pass back as ``publish(expect=...)``.
    sha256: str
    #: 1 for the first publish of the name, +1 for each publish after.
    generation: int
    document: CatalogDocument
    #: When this generation was published (ISO 8601, UTC).
    updated: str


@dataclass(frozen=True)
class _Ref:
    name: str
    sha256: str
    generation: int
    updated: str


def check_blobs_present(doc: CatalogDocument, store: BlobStore) -> None:
    """Raise :class:`CatalogError` unless ``store`` holds every blob ``doc`` references.

    A present blob whose size differs from the catalog's ``size`` counts as wrong too: the
    server would announce one length and send another.
    """
    problems: list[str] = []
    first_path = ""
    for path, blob in _blob_refs(doc):
        sha = blob["sha256"]
        try:
            actual = store.size(sha)
        except BlobNotFound:
            problems.append(f"{sha} ({path}) is missing")
        else:
            if actual == blob["size"]:
                continue
            problems.append(f"{sha} ({path}) has {actual} bytes, the catalog says {blob['size']}")
        first_path = first_path or path
    if problems:
        shown = "; ".join(problems[:_LIST_AT_MOST])
        if len(problems) > _LIST_AT_MOST:
            shown += f"; and {len(problems) - _LIST_AT_MOST} more"
        raise CatalogError(
            f"{first_path}: the store does not hold the blobs the catalog references "
            f"(put them first): {shown}",
            path=first_path,
        )


class Catalogs:
    """The scenes' catalogs of one store (refs under ``<store root>/catalogs/``)."""

    def __init__(self, store: BlobStore) -> None:
        self.store = store
        self.root = store.root / "catalogs"

    def __repr__(self) -> str:
        return f"Catalogs({self.store!r})"

    def names(self) -> list[str]:
        """The published scene names, sorted."""
        if not self.root.is_dir():
            return []
        out = []
        for entry in self.root.iterdir():
            # Skips lock files and atomic_write's dot-named temporaries.
            stem = entry.name.removesuffix(".json")
            if stem != entry.name and _is_scene_name(stem):
                out.append(stem)
        return sorted(out)

    def get(self, name: str) -> CatalogEntry:
        """The current generation of ``name``, its document verified and validated."""
        name = check_scene_name(name)
        ref = self._read_ref(name)
        if ref is None:
            raise SceneNotFound(name, self.names())
        try:
            data = self.store.read(ref.sha256, verify=True)
        except BlobNotFound:
            raise CatalogCorrupt(
                f"catalog {name!r} generation {ref.generation} names blob {ref.sha256}, "
                "which the store lacks"
            ) from None
        try:
            raw = json.loads(data)
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise CatalogCorrupt(f"catalog {name!r} blob {ref.sha256} is not JSON: {exc}") from exc
        document = validate_catalog(raw)
        return CatalogEntry(name, ref.sha256, ref.generation, document, ref.updated)

    def publish(
        self, name: str, document: Mapping[str, object], *, expect: str | _Any | None = ANY
    ) -> CatalogEntry:
        """Make ``document`` the next generation of ``name``; return what was published.

        ``expect``: :data:`ANY` publishes over whatever is current; ``None`` publishes only
        if ``name`` has no catalog yet; a sha256 publishes only if it is still the current
        one. Otherwise :class:`CatalogConflict`, and nothing is written.
        """
        name = check_scene_name(name)
        if isinstance(expect, str):
            check_sha256(expect)
        doc = validate_catalog(document)
        if doc["name"] != name:
            raise CatalogError(
                f"name: the document is for scene {doc['name']!r}, not {name!r}", path="name"
            )
        check_blobs_present(doc, self.store)
        data = canonical_bytes(doc)
        with self._locked(name):
            current = self._read_ref(name)
            _check_expect(name, current, expect)
            sha = self.store.put(data)
            ref = _Ref(
                name=name,
                sha256=sha,
                generation=1 if current is None else current.generation + 1,
                updated=datetime.now(UTC).isoformat(timespec="milliseconds"),
            )
            self._write_ref(ref)
        return CatalogEntry(name, sha, ref.generation, doc, ref.updated)

    def remove(self, name: str) -> None:
        """Unpublish ``name``. Its blobs stay until a gc finds nothing references them.

        A later publish of the same name starts again at generation 1; use the sha256, not
        the generation, to tell catalogs apart across a removal.
        """
        name = check_scene_name(name)
        with self._locked(name):
            path = self._ref_path(name)
            try:
                path.unlink()
            except FileNotFoundError:
                raise SceneNotFound(name, self.names()) from None
            except OSError as exc:
                raise StoreWriteError.from_os_error(
                    self.store.root, f"removal of catalog {name!r}", exc
                ) from exc
            _fsync_dir(self.root)

    # -- refs and locks ----------------------------------------------------------------

    def _ref_path(self, name: str) -> Path:
        return self.root / f"{name}.json"

    def _read_ref(self, name: str) -> _Ref | None:
        path = self._ref_path(name)
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            return None
        try:
            raw = json.loads(text)
            ref = _Ref(raw["name"], raw["sha256"], raw["generation"], raw["updated"])
            valid = (
                ref.name == name
                and isinstance(ref.sha256, str)
                and check_sha256(ref.sha256) == ref.sha256
                and type(ref.generation) is int
                and ref.generation >= 1
                and isinstance(ref.updated, str)
            )
        except (ValueError, KeyError, TypeError, InputError):
            valid = False
        if not valid:
            raise CatalogCorrupt(
                f"catalog ref catalogs/{path.name} is damaged: expected "
                '{"name", "sha256", "generation", "updated"} for scene ' + repr(name)
            )
        return ref

    def _write_ref(self, ref: _Ref) -> None:
        body = {
            "name": ref.name,
            "sha256": ref.sha256,
            "generation": ref.generation,
            "updated": ref.updated,
        }
        try:
            atomic_write_text(self._ref_path(ref.name), json.dumps(body, indent=1) + "\n")
        except OSError as exc:
            raise StoreWriteError.from_os_error(
                self.store.root, f"catalog ref {ref.name!r}", exc
            ) from exc

    def _locked(self, name: str) -> contextlib.AbstractContextManager[None]:
        """Hold the exclusive flock of ``name`` (released on close, or when the holder dies)."""
        return exclusive_lock(
            self.root / f"{name}.lock", root=self.store.root, what=f"the lock of catalog {name!r}"
        )


def _check_expect(name: str, current: _Ref | None, expect: str | _Any | None) -> None:
    if expect is ANY:
        return
    if current is None:
        if expect is None:
            return
        raise CatalogConflict(
            f"catalog {name!r} was expected at {expect} but it does not exist "
            "(someone else removed it); re-read and try again"
        )
    if expect == current.sha256:
        return
    expected = "no catalog yet" if expect is None else str(expect)
    raise CatalogConflict(
        f"catalog {name!r} changed: someone else published generation {current.generation} "
        f"({current.sha256}) while you expected {expected}; re-read it and try again"
    )


def _blob_refs(doc: CatalogDocument) -> Iterator[tuple[str, BlobRef]]:
    """(JSON path, blob) for every blob reference, in document order."""
    for role, blob in doc["baseline"]["blobs"].items():
        yield f"baseline.blobs.{role}", blob
    for width in doc["widths"]:
        for i, variant in enumerate(doc["variants"][str(width)]):
            for role, blob in variant["blobs"].items():
                yield f"variants.{width}[{i}].blobs.{role}", blob


def _is_scene_name(text: str) -> bool:
    try:
        check_scene_name(text)
    except InvalidSceneName:
        return False
    return True
