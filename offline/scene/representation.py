"""The MobileNeRF-style scene representation and its folder format (docs/formats.md).

A representation is one trained scene: triangle geometry with UVs, the 8-channel feature
atlas (two RGBA8 images, binary alpha folded into feature 0) and a slimmable colour MLP
``11 → W → W → 3`` with hidden channels in importance order, plus the dataset's cameras
so any dataset view can be re-rendered. On disk (written atomically as a whole folder)::

    representation.json   format/version, scene type, counts, frames, provenance
    geometry.npz          vertices (V,3) f32, uvs (V,2) f32, faces (F,3) i32
    feat0.png, feat1.png  RGBA8 feature textures (features 0-3, 4-7)
    mlp.json              {"widths", "master": MobileNeRF keys, "finetuned": {"W:D": ...}}

``export_mobilenerf`` writes MobileNeRF's own viewer layout (``shape0.obj``,
``shape0.pngfeat0.png``, ``shape0.pngfeat1.png``, ``mlp.json`` with ``obj_num``).
"""

from __future__ import annotations

import io
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from PIL import Image, UnidentifiedImageError

from nerfhub.atomic import atomic_directory
from nerfhub.errors import InputError
from nerfhub.offline.data.dataset import Frame, SceneType
from nerfhub.offline.scene.atlas import FeatureAtlas, truncate_bits
from nerfhub.offline.scene.mesh import Mesh
from nerfhub.offline.scene.mlp import SlimmableMLP

FORMAT_NAME = "nerfhub-representation"
FORMAT_VERSION = 1
_FILES = ("representation.json", "geometry.npz", "feat0.png", "feat1.png", "mlp.json")


class RepresentationError(InputError):
    """A representation folder is missing a file or holds a malformed one."""


@dataclass(frozen=True)
class Representation:
    scene_type: SceneType
    mesh: Mesh
    atlas: FeatureAtlas
    mlp: SlimmableMLP
    frames: tuple[Frame, ...] = ()
    #: Provenance and anything else worth keeping (preset, seed, timings, dataset path).
    metadata: Mapping[str, Any] = field(default_factory=dict)
    #: texels along a triangle's side of the atlas' patch layout (``offline/scene/patches.py``;
    #: 1: one texel per triangle). The UVs carry the layout; implicit texel addressing
    #: (``qt`` 0) rebuilds them from it.
    patch: int = 1

    def __post_init__(self) -> None:
        if not isinstance(self.patch, int) or isinstance(self.patch, bool) or self.patch < 1:
            raise RepresentationError(f"patch must be an integer >= 1, got {self.patch!r}")

    @property
    def widths(self) -> tuple[int, ...]:
        return self.mlp.widths

    def atlas_at(self, bits: int) -> FeatureAtlas:
        """The atlas a variant with ``bits`` bit depth renders with."""
        return self.atlas if bits == 8 else truncate_bits(self.atlas, bits)

    def frames_of(self, split: str) -> tuple[Frame, ...]:
        frames = tuple(f for f in self.frames if f.split == split)
        if not frames:
            known = sorted({f.split for f in self.frames}) or ["none"]
            raise InputError(
                f"representation has no {split!r} cameras (it has: {', '.join(known)})"
            )
        return frames

    # -- folder I/O ---------------------------------------------------------------------
    def save(self, folder: Path | str, *, overwrite: bool = False) -> Path:
        """Write the folder atomically: all files appear together or not at all."""
        folder = Path(folder)
        header = {
            "format": FORMAT_NAME,
            "version": FORMAT_VERSION,
            "scene_type": self.scene_type,
            "widths": list(self.widths),
            "atlas": {
                "width": self.atlas.width,
                "height": self.atlas.height,
                "patch": self.patch,
            },
            "mesh": {"vertices": self.mesh.n_vertices, "faces": self.mesh.n_faces},
            "frames": [f.to_json() for f in self.frames],
            "metadata": dict(self.metadata),
        }
        with atomic_directory(folder, overwrite=overwrite) as tmp:
            (tmp / "geometry.npz").write_bytes(self.mesh.to_npz_bytes())
            (tmp / "feat0.png").write_bytes(png_bytes(self.atlas.feat0))
            (tmp / "feat1.png").write_bytes(png_bytes(self.atlas.feat1))
            (tmp / "mlp.json").write_text(json.dumps(self.mlp.to_json()))
            (tmp / "representation.json").write_text(json.dumps(header, indent=1))
        return folder

    @classmethod
    def load(cls, folder: Path | str) -> Representation:
        folder = Path(folder)
        if not folder.is_dir():
            raise RepresentationError(f"{folder}: not a representation folder")
        for name in _FILES:
            if not (folder / name).is_file():
                raise RepresentationError(
                    f"{folder / name}: missing (not a complete representation)"
                )
        header = _read_json(folder / "representation.json")
        if header.get("format") != FORMAT_NAME:
            raise RepresentationError(f"{folder / 'representation.json'}: not a {FORMAT_NAME} file")
        if header.get("version") != FORMAT_VERSION:
            raise RepresentationError(
                f"{folder / 'representation.json'}: format version {header.get('version')!r}, "
                f"this nerfhub reads version {FORMAT_VERSION}"
            )
        scene_type = header.get("scene_type")
        if scene_type not in ("synthetic", "forward"):
            raise RepresentationError(f"{folder}: unknown scene type {scene_type!r}")
        try:
            mesh = Mesh.from_npz_bytes((folder / "geometry.npz").read_bytes())
            atlas = FeatureAtlas(
                feat0=read_rgba8(folder / "feat0.png"), feat1=read_rgba8(folder / "feat1.png")
            )
            mlp = SlimmableMLP.from_json(_read_json(folder / "mlp.json"))
            frames = tuple(Frame.from_json(f) for f in header.get("frames", []))
            atlas_info = header.get("atlas", {})
            patch = atlas_info.get("patch", 1) if isinstance(atlas_info, dict) else 1
        except RepresentationError:
            raise
        except InputError as exc:
            raise RepresentationError(f"{folder}: {exc}") from exc
        return cls(
            scene_type=scene_type,
            mesh=mesh,
            atlas=atlas,
            mlp=mlp,
            frames=frames,
            metadata=dict(header.get("metadata", {})),
            patch=patch,
        )

    def export_mobilenerf(
        self, folder: Path | str, *, width: int | None = None, bits: int = 8
    ) -> Path:
        """Write MobileNeRF's viewer layout for one (width, bit depth) variant."""
        width = self.widths[-1] if width is None else width
        weights = self.mlp.for_variant(width, bits)
        atlas = self.atlas_at(bits)
        mlp = {**weights.to_mobilenerf(), "obj_num": 1}
        folder = Path(folder)
        with atomic_directory(folder) as tmp:
            obj = self.mesh.to_obj(axis_swizzle=self.scene_type == "synthetic")
            (tmp / "shape0.obj").write_text(obj)
            (tmp / "shape0.pngfeat0.png").write_bytes(png_bytes(atlas.feat0))
            (tmp / "shape0.pngfeat1.png").write_bytes(png_bytes(atlas.feat1))
            (tmp / "mlp.json").write_text(json.dumps(mlp))
        return folder


def png_bytes(rgba: NDArray[np.uint8]) -> bytes:
    """Lossless RGBA8 PNG (Pillow/zlib defaults; the variant encoders choose their own knobs)."""
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(rgba)).save(buf, format="PNG")
    return buf.getvalue()


def read_rgba8(path: Path) -> NDArray[np.uint8]:
    try:
        with Image.open(path) as im:
            if im.mode != "RGBA":
                raise RepresentationError(f"{path}: expected an 8-bit RGBA PNG, got mode {im.mode}")
            return np.asarray(im, dtype=np.uint8).copy()
    except (UnidentifiedImageError, OSError, SyntaxError) as exc:
        raise RepresentationError(f"{path}: unreadable PNG ({exc})") from exc


def _read_json(path: Path) -> dict[str, Any]:
    try:
        obj = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise RepresentationError(f"{path}: malformed JSON ({exc})") from exc
    if not isinstance(obj, dict):
        raise RepresentationError(f"{path}: expected a JSON object")
    return obj
