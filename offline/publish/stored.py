"""A stored variant decoded back into a representation: what a client downloads, rendered by
the reference renderer (``nerfhub render --store STORE --name NAME --variant ID``).

The geometry comes from its Draco blob, the atlas from its two PNG blobs (already truncated
to the variant's bit depth), the MLP from its JSON blob (the SMF copy when BD ≤ D), the
cameras from the catalog — nothing from the training folders, so these renders show
exactly the bytes the server hands out.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from nerfhub.cache.catalog import Catalogs
from nerfhub.cache.store import BlobStore
from nerfhub.errors import InputError
from nerfhub.offline.data.camera import Camera
from nerfhub.offline.data.dataset import Frame
from nerfhub.offline.encode.encoders import decode_geometry, decode_mlp, decode_png
from nerfhub.offline.scene.atlas import FeatureAtlas
from nerfhub.offline.scene.mlp import SlimmableMLP
from nerfhub.offline.scene.representation import Representation


def find_variant(doc: dict[str, Any], which: str) -> dict[str, Any]:
    """``which``: a variant id, ``baseline``, or ``best`` (the highest quality stored)."""
    if which == "baseline":
        return dict(doc["baseline"])
    every = [v for vs in doc["variants"].values() for v in vs]
    if which == "best":
        return dict(max(every, key=lambda v: (v["psnr_db"], -v["size_bytes"])))
    for v in every:
        if v["id"] == which:
            return dict(v)
    ids = ", ".join(v["id"] for v in every[:5])
    raise InputError(
        f"scene {doc['name']!r} has no variant {which!r} (use baseline, best, or an id of its "
        f"catalog, e.g. {ids})"
    )


def frames_of(doc: dict[str, Any]) -> tuple[Frame, ...]:
    return tuple(
        Frame(
            split=c["split"],
            index=int(c["index"]),
            image_name=c["image"],
            camera=Camera(
                width=int(c["width"]),
                height=int(c["height"]),
                fx=float(c["fx"]),
                fy=float(c["fy"]),
                cx=float(c["cx"]),
                cy=float(c["cy"]),
                c2w=np.asarray(c["c2w"], np.float64),
            ),
        )
        for c in doc["cameras"]
    )


def load_variant(store: Path | str, name: str, which: str) -> tuple[Representation, dict[str, Any]]:
    """The representation a client decodes for ``which``, and its catalog record."""
    blobs = BlobStore(store)
    doc: dict[str, Any] = dict(Catalogs(blobs).get(name).document)
    v = find_variant(doc, which)

    def blob(role: str) -> bytes:
        return blobs.read(v["blobs"][role]["sha256"], verify=True)

    mlp = decode_mlp(blob("mlp"))
    patch = int(doc["scene"].get("patch", 1))
    atlas = FeatureAtlas(feat0=decode_png(blob("feat0")), feat1=decode_png(blob("feat1")))
    rep = Representation(
        scene_type=doc["scene"]["type"],
        # qt 0 (no texture coordinates): triangle k takes patch slot k of this atlas
        mesh=decode_geometry(blob("geometry"), (atlas.width, atlas.height), patch),
        atlas=atlas,
        mlp=SlimmableMLP(master=mlp, widths=(mlp.width,)),
        frames=frames_of(doc),
        metadata={"scene": name, "variant": v["id"], "knobs": v["knobs"]},
        patch=patch,
    )
    return rep, v
