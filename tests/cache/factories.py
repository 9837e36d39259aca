"""Valid catalogs backed by real (tiny) blobs, for the cache tests and any other package's.

``make_catalog(store)`` puts small, distinct byte strings into the store as the variants'
geometry / feature / MLP blobs and returns a catalog document that passes
``validate_catalog`` and ``check_blobs_present``. Shapes follow docs/formats.md § Store and
catalog: variants of one
width share their geometry blob when their Draco knobs agree, sizes are the sums of the
blob sizes, and each width's front is sorted by size.

Only the standard library and ``nerfhub.cache`` are imported: ``publish_repeatedly`` runs
in spawned processes, which should start fast.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Protocol, cast

from nerfhub.cache.catalog import ANY, Catalogs
from nerfhub.cache.knobs import KnobRecord, Knobs
from nerfhub.cache.schema import CATALOG_SCHEMA, MEDIA_TYPES
from nerfhub.cache.store import BlobStore


class SupportsWait(Protocol):
    def wait(self) -> object: ...


def blob_ref(store: BlobStore, data: bytes, media_type: str) -> dict[str, Any]:
    """Put ``data`` and return its catalog BLOB entry."""
    return {"sha256": store.put(data), "size": len(data), "media_type": media_type}


def knobs(bd: int = 8, qp: int = 11, **overrides: int) -> KnobRecord:
    base = {"bd": bd, "cf": 5, "cs": 1, "png_cl": 9, "qp": qp, "qt": 12, "draco_cl": 6}
    return cast(KnobRecord, {**base, **overrides})


def make_variant(
    store: BlobStore,
    width: int,
    k: KnobRecord,
    *,
    psnr_db: float,
    vid: str | None = None,
) -> dict[str, Any]:
    """A variant whose blobs' bytes derive from its knobs (so equal knobs share blobs)."""
    draco = f"draco qp={k['qp']} qt={k['qt']} cl={k['draco_cl']};".encode() * k["qp"]
    blobs = {
        "geometry": blob_ref(store, draco, MEDIA_TYPES["geometry"]),
        "feat0": blob_ref(store, f"png feat0 bd={k['bd']};".encode() * k["bd"], "image/png"),
        "feat1": blob_ref(store, f"png feat1 bd={k['bd']};".encode() * k["bd"], "image/png"),
        "mlp": blob_ref(
            store,
            json.dumps({"width": width, "bits": k["bd"], "0_weights": [[0.5] * width]}).encode(),
            "application/json",
        ),
    }
    return {
        "id": vid or Knobs.from_dict(width, k).id,
        "width": width,
        "knobs": dict(k),
        "psnr_db": psnr_db,
        "psnr_gt_db": psnr_db - 5.0,
        "ssim": 0.9,
        "ssim_gt": 0.85,
        "size_bytes": sum(b["size"] for b in blobs.values()),
        "blobs": blobs,
    }


def make_catalog(
    store: BlobStore, name: str = "demo", widths: Sequence[int] = (16, 32)
) -> dict[str, Any]:
    """A valid catalog for ``name`` with two Pareto variants per width, blobs in ``store``."""
    widths = sorted(widths)
    variants: dict[str, list[dict[str, Any]]] = {}
    for width in widths:
        front = [
            make_variant(store, width, knobs(bd=bd, qp=qp), psnr_db=20.0 + bd + width / 16)
            for bd, qp in ((2, 8), (6, 12))
        ]
        variants[str(width)] = sorted(front, key=lambda v: v["size_bytes"])
    # The MobileNeRF baseline's knobs (docs/formats.md § Variant encoding).
    base_knobs = knobs(bd=8, qp=14, cf=10, cs=0, qt=14)
    baseline = make_variant(store, widths[0], base_knobs, psnr_db=30.0, vid="baseline")
    return {
        "schema": CATALOG_SCHEMA,
        "name": name,
        "scene": {"type": "synthetic", "resolution": [64, 48], "near": 2.0, "far": 6.0},
        "widths": list(widths),
        "reference": {"width": widths[-1], "bits": 8, "views": [0, 1]},
        "baseline": baseline,
        "variants": variants,
        "cameras": [make_camera("train", 0), make_camera("train", 1), make_camera("test", 0)],
        "provenance": {"preset": "tiny", "seed": 0, "timings": {"train_s": 1.5}},
    }


def make_camera(split: str, index: int) -> dict[str, Any]:
    c2w = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 4.0 + index]]
    return {
        "split": split,
        "index": index,
        "image": f"{split}/r_{index}.png",
        "c2w": [*c2w, [0.0, 0.0, 0.0, 1.0]],
        "fx": 55.4,
        "fy": 55.4,
        "cx": 32.0,
        "cy": 24.0,
        "width": 64,
        "height": 48,
    }


def publish_repeatedly(
    root: str, name: str, count: int, tag: str, start: SupportsWait | None = None
) -> None:
    """Publish ``count`` distinct generations of ``name`` (run in several processes at once).

    ``start``: a barrier (or event) to wait on first, so that the writers really overlap.
    """
    store = BlobStore(Path(root))
    catalogs = Catalogs(store)
    doc = make_catalog(store, name)
    if start is not None:
        start.wait()
    for i in range(count):
        doc["provenance"] = {"writer": tag, "i": i}
        catalogs.publish(name, doc, expect=ANY)
