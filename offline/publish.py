"""Storing a profiled scene: encode its Pareto variants into the blob store and publish the
catalog (DESIGN §1.2, §3).

Only the stored Pareto variants of each width (and the baseline) are encoded (issue 4:
"only Pareto variants are encoded into the store and listed in the catalog"). Variants share
parts — one geometry per ``(QP, QT, Draco-CL)``, one texture pair per ``(BD, CF, CS,
PNG-CL)``, one MLP per ``(width, BD)`` — so each part is encoded once and the store
deduplicates what two scenes or two builds have in common. The catalog is published last:
a reader sees the previous catalog or the complete new one, never blobs that are missing.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from nerfhub.cache.catalog import CatalogEntry, Catalogs
from nerfhub.cache.schema import CATALOG_SCHEMA
from nerfhub.cache.store import BlobStore
from nerfhub.offline.encode import (
    MEDIA_TYPES,
    Knobs,
    encode_geometry,
    encode_mlp,
    encode_textures,
    layout_atlas,
    variant_mlp,
)
from nerfhub.offline.profile import Point, SceneProfile
from nerfhub.offline.progress import progress_bar
from nerfhub.offline.representation import Representation


class _PartWriter:
    """Encodes each part of one representation once and puts it in the store."""

    def __init__(self, rep: Representation, store: BlobStore) -> None:
        self.rep, self.store = rep, store
        self._parts: dict[tuple[Any, ...], dict[str, dict[str, Any]]] = {}
        self._geometry: dict[tuple[int, int, int], bytes] = {}

    def _blob(self, role: str, data: bytes) -> dict[str, Any]:
        return {"sha256": self.store.put(data), "size": len(data), "media_type": MEDIA_TYPES[role]}

    def _get(self, key: tuple[Any, ...], make: Any) -> dict[str, dict[str, Any]]:
        if key not in self._parts:
            self._parts[key] = make()
        return self._parts[key]

    def blobs(self, k: Knobs) -> dict[str, dict[str, Any]]:
        gkey = (k.qp, k.qt, k.draco_cl)
        if gkey not in self._geometry:
            self._geometry[gkey] = encode_geometry(self.rep.mesh, *gkey)
        data = self._geometry[gkey]
        geo = self._get(("geo", *gkey), lambda: {"geometry": self._blob("geometry", data)})
        # implicit texel addressing: the atlas in the order of these very geometry bytes
        tkey = ("tex", *k.texture_key, *((k.qp,) if k.implicit else ()))
        tex = self._get(
            tkey,
            lambda: dict(
                zip(
                    ("feat0", "feat1"),
                    (
                        self._blob("feat0", d)
                        for d in encode_textures(
                            layout_atlas(self.rep, k.layout, data), k.bd, k.cf, k.cs, k.png_cl
                        )
                    ),
                    strict=True,
                )
            ),
        )

        def mlp() -> dict[str, dict[str, Any]]:
            weights, tuned = variant_mlp(self.rep, k.width, k.bd)
            return {
                "mlp": self._blob(
                    "mlp", encode_mlp(weights, width=k.width, bits=k.bd, finetuned=tuned)
                )
            }

        m = self._get(("mlp", k.width, k.bd), mlp)
        return {**geo, **tex, **m}


def _variant(point: Point, blobs: dict[str, dict[str, Any]], vid: str | None = None) -> dict:
    size = sum(int(b["size"]) for b in blobs.values())
    return {
        "id": vid or point.knobs.id,
        "width": point.knobs.width,
        "knobs": point.knobs.as_dict(),
        "psnr_db": point.score.psnr_db,
        "psnr_gt_db": point.score.psnr_gt_db,
        "ssim": point.score.ssim,
        "ssim_gt": point.score.ssim_gt,
        "size_bytes": size,
        "blobs": blobs,
    }


def camera_records(rep: Representation) -> list[dict[str, Any]]:
    """The dataset's cameras, so that a viewer can reproduce any view (DESIGN §3)."""
    out = []
    for f in rep.frames:
        c = f.camera
        out.append(
            {
                "split": f.split,
                "index": f.index,
                "image": f.image_name,
                "c2w": [[float(x) for x in row] for row in c.c2w],
                "fx": float(c.fx),
                "fy": float(c.fy),
                "cx": float(c.cx),
                "cy": float(c.cy),
                "width": int(c.width),
                "height": int(c.height),
            }
        )
    return out


def build_catalog(
    name: str,
    model: Representation,
    baseline: Representation | None,
    profile: SceneProfile,
    store: BlobStore,
    provenance: Mapping[str, Any],
) -> dict[str, Any]:
    """Encode every stored variant into ``store`` and return the catalog document."""
    writer = _PartWriter(model, store)
    total = sum(len(wp.front) for wp in profile.widths.values()) + 1
    variants: dict[str, list[dict[str, Any]]] = {}
    with progress_bar(total, "storing variants", "variant") as bar:
        for w, wp in sorted(profile.widths.items()):
            variants[str(w)] = []
            for p in sorted(wp.variants, key=lambda p: p.size_bytes):
                variants[str(w)].append(_variant(p, writer.blobs(p.knobs)))
                bar.update(1)
        base_writer = writer if baseline is None else _PartWriter(baseline, store)
        base = _variant(profile.baseline, base_writer.blobs(profile.baseline.knobs), "baseline")
        bar.update(1)
    cam0 = model.frames[0].camera if model.frames else None
    return {
        "schema": CATALOG_SCHEMA,
        "name": name,
        "scene": {
            "type": model.scene_type,
            "resolution": [int(cam0.width), int(cam0.height)] if cam0 else [0, 0],
        },
        "widths": list(model.widths),
        "reference": {"width": model.widths[-1], "bits": 8, "views": list(profile.views)},
        "baseline": base,
        "variants": variants,
        "cameras": camera_records(model),
        "provenance": dict(provenance),
    }


def publish_scene(
    store_root: Path | str,
    name: str,
    model: Representation,
    baseline: Representation | None,
    profile: SceneProfile,
    provenance: Mapping[str, Any],
) -> CatalogEntry:
    """Encode, store and publish; the catalog replaces the previous one atomically."""
    store = BlobStore(store_root)
    doc = build_catalog(name, model, baseline, profile, store, provenance)
    return Catalogs(store).publish(name, doc)
