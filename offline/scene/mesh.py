"""Triangle geometry with per-vertex texture coordinates.

Vertices are in the dataset's world frame (``offline/data/camera.py``), float32. UVs are in
[0, 1] with ``v`` up (see ``offline/scene/atlas.py`` for the texel convention); MobileNeRF puts
them at texel centres. Faces index vertices counter-clockwise; rendering is two-sided.
"""

from __future__ import annotations

import io
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from nerfhub.errors import InputError


@dataclass(frozen=True)
class Mesh:
    vertices: NDArray[np.float32]  # (V, 3)
    uvs: NDArray[np.float32]  # (V, 2)
    faces: NDArray[np.int32]  # (F, 3)

    def __post_init__(self) -> None:
        v = np.ascontiguousarray(self.vertices, dtype=np.float32)
        t = np.ascontiguousarray(self.uvs, dtype=np.float32)
        f = np.ascontiguousarray(self.faces)
        if v.ndim != 2 or v.shape[1] != 3:
            raise InputError(f"mesh vertices must be (V, 3), got {v.shape}")
        if t.shape != (v.shape[0], 2):
            raise InputError(f"mesh uvs must be (V, 2) = ({v.shape[0]}, 2), got {t.shape}")
        if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer):
            raise InputError(f"mesh faces must be integer (F, 3), got {f.dtype} {f.shape}")
        if f.size and (f.min() < 0 or f.max() >= v.shape[0]):
            raise InputError(f"mesh faces index vertices outside 0..{v.shape[0] - 1}")
        if not (np.all(np.isfinite(v)) and np.all(np.isfinite(t))):
            raise InputError("mesh vertices or uvs contain NaN or infinite values")
        f = f.astype(np.int32)
        for a in (v, t, f):
            a.setflags(write=False)
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "uvs", t)
        object.__setattr__(self, "faces", f)

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    @property
    def n_vertices(self) -> int:
        return int(self.vertices.shape[0])

    def to_npz_bytes(self) -> bytes:
        buf = io.BytesIO()
        np.savez_compressed(buf, vertices=self.vertices, uvs=self.uvs, faces=self.faces)
        return buf.getvalue()

    @classmethod
    def from_npz_bytes(cls, data: bytes) -> Mesh:
        try:
            with np.load(io.BytesIO(data), allow_pickle=False) as z:
                return cls(vertices=z["vertices"], uvs=z["uvs"], faces=z["faces"])
        except (KeyError, ValueError, OSError) as exc:
            raise InputError(f"malformed geometry file: {exc}") from exc

    def to_obj(self, axis_swizzle: bool = False) -> str:
        """Wavefront OBJ text as MobileNeRF writes it (``v``, ``vt``, ``f a/a b/b c/c``).

        ``axis_swizzle`` writes vertices as (x, z, −y): MobileNeRF's synthetic-scene files
        are Y-up for three.js (docs/facts.md); its shader swaps the view direction back.
        """
        v = self.vertices.astype(np.float64)
        if axis_swizzle:
            v = np.stack([v[:, 0], v[:, 2], -v[:, 1]], axis=1)
        out = io.StringIO()
        np.savetxt(out, v, fmt="v %.6f %.6f %.6f")
        np.savetxt(out, self.uvs.astype(np.float64), fmt="vt %.6f %.6f")
        f = self.faces.astype(np.int64) + 1
        np.savetxt(out, np.repeat(f, 2, axis=1), fmt="f %d/%d %d/%d %d/%d")
        return out.getvalue()
