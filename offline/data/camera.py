"""Pinhole cameras in the one convention every part of nerfhub uses.

Convention (documented in docs/formats.md and relied on by the renderer and the viewer):

* ``c2w`` is a 4×4 camera-to-world matrix with OpenGL / Blender camera axes: the camera
  looks along its local −Z, +Y is up and +X is right. World units are the dataset's
  (after the LLFF loader's normalization, see ``offline/data/llff.py``).
* Intrinsics are in pixels: ``fx, fy`` focal lengths, ``(cx, cy)`` principal point, with
  image rows going down. Pixel ``(col i, row j)`` covers ``[i, i+1) × [j, j+1)``; its
  centre is ``(i + 0.5, j + 0.5)``. (The original NeRF code casts rays through pixel
  corners; we use centres, which is what Blender renders and what a GPU rasterizes.)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from nerfhub.errors import InputError

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class Camera:
    """A pinhole camera: image size, intrinsics (pixels) and a camera-to-world pose."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    c2w: FloatArray = field(repr=False)

    def __post_init__(self) -> None:
        c2w = np.asarray(self.c2w, dtype=np.float64)
        if c2w.shape == (3, 4):
            c2w = np.vstack([c2w, [0.0, 0.0, 0.0, 1.0]])
        if c2w.shape != (4, 4):
            raise InputError(f"camera pose must be 3x4 or 4x4, got shape {c2w.shape}")
        if not np.all(np.isfinite(c2w)):
            raise InputError("camera pose contains NaN or infinite values")
        if self.width <= 0 or self.height <= 0:
            raise InputError(f"camera size must be positive, got {self.width}x{self.height}")
        if not (np.isfinite(self.fx) and np.isfinite(self.fy) and self.fx > 0 and self.fy > 0):
            raise InputError(f"focal length must be positive and finite, got {self.fx}, {self.fy}")
        c2w.setflags(write=False)
        object.__setattr__(self, "c2w", c2w)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Camera):
            return NotImplemented
        return (self.width, self.height, self.fx, self.fy, self.cx, self.cy) == (
            other.width,
            other.height,
            other.fx,
            other.fy,
            other.cx,
            other.cy,
        ) and bool(np.array_equal(self.c2w, other.c2w))

    def __hash__(self) -> int:
        return hash(
            (self.width, self.height, self.fx, self.fy, self.cx, self.cy, self.c2w.tobytes())
        )

    # -- derived quantities -------------------------------------------------------------
    @property
    def origin(self) -> FloatArray:
        """Camera centre in world coordinates, shape (3,)."""
        return self.c2w[:3, 3].copy()

    @property
    def w2c(self) -> FloatArray:
        """World-to-camera matrix, shape (4, 4)."""
        return np.asarray(np.linalg.inv(self.c2w), dtype=np.float64)

    @property
    def fov_y_degrees(self) -> float:
        return float(np.degrees(2.0 * np.arctan(0.5 * self.height / self.fy)))

    def scaled(self, factor: float) -> Camera:
        """The same camera with an image ``factor`` times larger (or smaller) on each side.

        Used for downscaling datasets (factor 1/k) and for the renderer's 2× supersampled
        G-buffer (factor 2). Width and height must come out integral.
        """
        w, h = self.width * factor, self.height * factor
        if abs(w - round(w)) > 1e-9 or abs(h - round(h)) > 1e-9:
            raise InputError(
                f"scaling a {self.width}x{self.height} camera by {factor} gives a "
                f"non-integral size {w}x{h}"
            )
        return Camera(
            width=round(w),
            height=round(h),
            fx=self.fx * factor,
            fy=self.fy * factor,
            cx=self.cx * factor,
            cy=self.cy * factor,
            c2w=self.c2w,
        )

    def pixel_directions(self) -> FloatArray:
        """Unit world-space ray directions through every pixel centre, shape (H, W, 3)."""
        i, j = np.meshgrid(
            np.arange(self.width, dtype=np.float64) + 0.5,
            np.arange(self.height, dtype=np.float64) + 0.5,
            indexing="xy",
        )
        return self.directions_at(i, j)

    def directions_at(self, x: FloatArray, y: FloatArray) -> FloatArray:
        """Unit world-space ray directions through image points ``(x, y)`` (pixel units,
        centres at +0.5), any matching shapes; returns shape (..., 3)."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        d_cam = np.stack([(x - self.cx) / self.fx, -(y - self.cy) / self.fy, -np.ones_like(x)], -1)
        d_world = d_cam @ self.c2w[:3, :3].T
        return d_world / np.linalg.norm(d_world, axis=-1, keepdims=True)

    # -- serialization ------------------------------------------------------------------
    def to_json(self) -> dict[str, Any]:
        return {
            "width": self.width,
            "height": self.height,
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
            "c2w": self.c2w.tolist(),
        }

    @classmethod
    def from_json(cls, obj: dict[str, Any]) -> Camera:
        try:
            return cls(
                width=int(obj["width"]),
                height=int(obj["height"]),
                fx=float(obj["fx"]),
                fy=float(obj["fy"]),
                cx=float(obj["cx"]),
                cy=float(obj["cy"]),
                c2w=np.asarray(obj["c2w"], dtype=np.float64),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"malformed camera record: {exc}") from exc


def look_at(eye: FloatArray, target: FloatArray, up: FloatArray | None = None) -> FloatArray:
    """Camera-to-world matrix (OpenGL axes) for a camera at ``eye`` looking at ``target``."""
    eye = np.asarray(eye, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    up_v = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, dtype=np.float64)
    back = eye - target
    back /= np.linalg.norm(back)
    right = np.cross(up_v, back)
    if np.linalg.norm(right) < 1e-9:  # looking straight along `up`: pick any right vector
        right = np.cross(np.array([0.0, 1.0, 0.0]), back)
    right /= np.linalg.norm(right)
    true_up = np.cross(back, right)
    c2w = np.eye(4)
    c2w[:3, 0], c2w[:3, 1], c2w[:3, 2], c2w[:3, 3] = right, true_up, back, eye
    return c2w
