"""Storing a profiled scene: encode its Pareto variants into the blob store and publish the
catalog (docs/formats.md § Store and catalog).

Only the stored Pareto variants of each width (and the baseline) are encoded (issue 4:
"only Pareto variants are encoded into the store and listed in the catalog"). Variants share
parts — one geometry per ``(QP, QT, Draco-CL)``, one texture pair per ``(BD, CF, CS,
PNG-CL)``, one MLP per ``(width, BD)`` — so each part is encoded once and the store
deduplicates what two scenes or two builds have in common. The catalog is published last:
a reader sees the previous catalog or the complete new one, never blobs that are missing.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, TypeVar

from nerfhub.cache.catalog import CatalogEntry, Catalogs
from nerfhub.cache.knobs import Knobs
from nerfhub.cache.schema import CATALOG_SCHEMA, MEDIA_TYPES
from nerfhub.cache.store import BlobStore
from nerfhub.offline.encode.encoders import (
    atlas_layout,
    encode_geometry,
    encode_mlp,
    encode_textures,
    layout_atlas,
    texture_key,
    variant_mlp,
)
from nerfhub.offline.profile.results import Point, SceneProfile
from nerfhub.offline.runtime.progress import progress_bar
from nerfhub.offline.scene.atlas import FeatureAtlas
from nerfhub.offline.scene.representation import Representation

T = TypeVar("T")
R = TypeVar("R")


class _PartWriter:
    """Encodes each part of one representation once and puts it in the store."""

    def __init__(self, rep: Representation, store: BlobStore) -> None:
        self.rep, self.store = rep, store
        self._parts: dict[tuple[Any, ...], dict[str, dict[str, Any]]] = {}
        self._geometry: dict[tuple[int, int, int], bytes] = {}

    def _blob(self, role: str, data: bytes) -> dict[str, Any]:
        return {"sha256": self.store.put(data), "size": len(data), "media_type": MEDIA_TYPES[role]}

    @staticmethod
    def _texture_key(k: Knobs) -> tuple[Any, ...]:
        # implicit texel addressing: the atlas in the order of these very geometry bytes
        return ("tex", *texture_key(k), *((k.qp,) if k.implicit else ()))

    def prepare(self, knobs: Sequence[Knobs], bar: Any = None, threads: int = 2) -> None:
        """Encode the parts of ``knobs`` not encoded yet, ``threads`` at a time (libpng,
        zlib and Draco release the GIL): the geometries, then the texture pairs (an
        implicit atlas follows its geometry's bytes), so a many-variant scene keeps every
        core busy."""
        gkeys = list(dict.fromkeys((k.qp, k.qt, k.draco_cl) for k in knobs))
        gkeys = [g for g in gkeys if g not in self._geometry]

        def geometry(g: tuple[int, int, int]) -> bytes:
            return encode_geometry(self.rep.mesh, *g)

        for g, data in zip(gkeys, _map(geometry, gkeys, threads), strict=True):
            self._geometry[g] = data
            if bar is not None:
                bar.update(1)
        jobs: dict[tuple[Any, ...], tuple[FeatureAtlas, Knobs]] = {}
        for k in knobs:
            tkey = self._texture_key(k)
            if tkey not in self._parts and tkey not in jobs:
                data = self._geometry[(k.qp, k.qt, k.draco_cl)]
                jobs[tkey] = (layout_atlas(self.rep, atlas_layout(k), data), k)

        def textures(job: tuple[FeatureAtlas, Knobs]) -> tuple[bytes, bytes]:
            atlas, k = job
            return encode_textures(atlas, k.bd, k.cf, k.cs, k.png_cl)

        for tkey, pair in zip(jobs, _map(textures, list(jobs.values()), threads), strict=True):
            self._parts[tkey] = {
                role: self._blob(role, d) for role, d in zip(("feat0", "feat1"), pair, strict=True)
            }
            if bar is not None:
                bar.update(1)

    def blobs(self, k: Knobs) -> dict[str, dict[str, Any]]:
        self.prepare([k])
        gkey = (k.qp, k.qt, k.draco_cl)
        data = self._geometry[gkey]
        geo = self._get(("geo", *gkey), lambda: {"geometry": self._blob("geometry", data)})
        tex = self._parts[self._texture_key(k)]

        def mlp() -> dict[str, dict[str, Any]]:
            weights, tuned = variant_mlp(self.rep, k.width, k.bd)
            return {
                "mlp": self._blob(
                    "mlp", encode_mlp(weights, width=k.width, bits=k.bd, finetuned=tuned)
                )
            }

        m = self._get(("mlp", k.width, k.bd), mlp)
        return {**geo, **tex, **m}

    def _get(self, key: tuple[Any, ...], make: Any) -> dict[str, dict[str, Any]]:
        if key not in self._parts:
            self._parts[key] = make()
        return self._parts[key]

    def parts_to_encode(self, knobs: Sequence[Knobs]) -> int:
        """How many encodes ``prepare(knobs)`` runs (geometries and texture pairs)."""
        geo = {(k.qp, k.qt, k.draco_cl) for k in knobs} - set(self._geometry)
        tex = {self._texture_key(k) for k in knobs} - set(self._parts)
        return len(geo) + len(tex)


def _map(fn: Callable[[T], R], items: Sequence[T], threads: int) -> Iterator[R]:
    """``fn`` of each item, ``threads`` at a time, in order."""
    if threads <= 1 or len(items) <= 1:
        yield from map(fn, items)
        return
    with ThreadPoolExecutor(max_workers=threads) as pool:
        yield from pool.map(fn, items)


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
    """The dataset's cameras, so that a viewer can reproduce any view (docs/formats.md)."""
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
    base_writer = writer if baseline is None else _PartWriter(baseline, store)
    knobs = [p.knobs for wp in profile.widths.values() for p in wp.variants]
    parts = (
        [(writer, [*knobs, profile.baseline.knobs])]
        if baseline is None
        else [(writer, knobs), (base_writer, [profile.baseline.knobs])]
    )
    total = sum(pw.parts_to_encode(k) for pw, k in parts)
    with progress_bar(total, "encoding the variants' parts", "part") as bar:
        for pw, k in parts:
            pw.prepare(k, bar)
    variants: dict[str, list[dict[str, Any]]] = {}
    for w, wp in sorted(profile.widths.items()):
        variants[str(w)] = [
            _variant(p, writer.blobs(p.knobs))
            for p in sorted(wp.variants, key=lambda p: p.size_bytes)
        ]
    base = _variant(profile.baseline, base_writer.blobs(profile.baseline.knobs), "baseline")
    cam0 = model.frames[0].camera if model.frames else None
    return {
        "schema": CATALOG_SCHEMA,
        "name": name,
        "scene": {
            "type": model.scene_type,
            "resolution": [int(cam0.width), int(cam0.height)] if cam0 else [0, 0],
            # the atlas's patch layout: what a qt 0 decoder rebuilds UVs from
            "patch": model.patch,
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
