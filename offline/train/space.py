"""The bounded space a scene's grid lives in, and the maps to and from world coordinates.

* ``box`` (synthetic 360° scenes): an axis-aligned box in world coordinates; the map is
  affine.
* ``ndc`` (forward-facing scenes): the normalized device coordinates of the average camera
  (the identity pose after the LLFF loader's recentring, looking along −Z), as NeRF does
  for LLFF: ``x' = −(fx / (W/2)) x / z``, ``y' = −(fy / (H/2)) y / z``,
  ``z' = 1 + 2 n / z`` with the near plane ``n``. The map is projective, so straight lines
  stay straight and a triangle extracted in NDC is a triangle in world space.

``unit`` coordinates are the box mapped to [0, 1]³, the grid's coordinates.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from nerfhub.errors import InputError

F64 = NDArray[np.float64]
SYNTHETIC_BOUND = 1.5  # NeRF-synthetic objects lie within [-1.5, 1.5]^3
NDC_NEAR = 1.0
NDC_Z_MAX = 0.98  # keeps extracted vertices at a finite depth (z' -> 1 is infinity)


@dataclass(frozen=True)
class SceneSpace:
    kind: Literal["box", "ndc"]
    lo: tuple[float, float, float]
    hi: tuple[float, float, float]
    #: ndc only: the average camera's focal length and image size, and the near plane
    fx: float = 1.0
    fy: float = 1.0
    width: float = 2.0
    height: float = 2.0
    near: float = NDC_NEAR

    @classmethod
    def box(cls, bound: float = SYNTHETIC_BOUND) -> SceneSpace:
        return cls("box", (-bound,) * 3, (bound,) * 3)

    @classmethod
    def ndc(
        cls, fx: float, fy: float, width: float, height: float, margin: float = 1.15
    ) -> SceneSpace:
        return cls("ndc", (-margin, -margin, -1.0), (margin, margin, 1.0), fx, fy, width, height)

    def with_bounds(self, lo: Any, hi: Any) -> SceneSpace:
        """The same space with its grid box moved to ``lo``..``hi`` (3 floats each)."""
        a, b = (
            [float(x) for x in np.asarray(lo).reshape(3)],
            [float(x) for x in np.asarray(hi).reshape(3)],
        )
        if not all(x < y for x, y in zip(a, b, strict=True)):
            raise InputError(f"a space's box needs lo < hi on every axis, got {a} and {b}")
        return replace(self, lo=(a[0], a[1], a[2]), hi=(b[0], b[1], b[2]))

    # -- maps -----------------------------------------------------------------------------
    def to_space(self, world: F64) -> F64:
        w = np.asarray(world, dtype=np.float64)
        if self.kind == "box":
            return w
        z = np.minimum(w[..., 2], -1e-6)
        return np.stack(
            [
                -(self.fx / (self.width / 2)) * w[..., 0] / z,
                -(self.fy / (self.height / 2)) * w[..., 1] / z,
                1.0 + 2.0 * self.near / z,
            ],
            axis=-1,
        )

    def to_world(self, space: F64) -> F64:
        s = np.asarray(space, dtype=np.float64)
        if self.kind == "box":
            return s
        zs = np.minimum(s[..., 2], NDC_Z_MAX)
        z = 2.0 * self.near / (zs - 1.0)
        return np.stack(
            [
                -s[..., 0] * z * (self.width / 2) / self.fx,
                -s[..., 1] * z * (self.height / 2) / self.fy,
                z,
            ],
            axis=-1,
        )

    def to_unit(self, space: F64) -> F64:
        lo, hi = np.asarray(self.lo), np.asarray(self.hi)
        return (np.asarray(space, dtype=np.float64) - lo) / (hi - lo)

    def from_unit(self, unit: F64) -> F64:
        lo, hi = np.asarray(self.lo), np.asarray(self.hi)
        return lo + np.asarray(unit, dtype=np.float64) * (hi - lo)

    # -- rays -----------------------------------------------------------------------------
    def rays_to_space(self, origins: F64, dirs: F64) -> tuple[F64, F64, F64, F64]:
        """World rays → space rays ``o' + t d'`` with the ``[t0, t1]`` inside the box.

        For ``ndc`` the ray is first moved to the near plane (NeRF's ``ndc_rays``), then
        mapped; NDC rays are straight, ``t ∈ [0, 1)`` spans near plane to infinity. Rays
        that miss the box get ``t0 >= t1``.
        """
        o = np.asarray(origins, dtype=np.float64)
        d = np.asarray(dirs, dtype=np.float64)
        if self.kind == "ndc":
            t = -(self.near + o[..., 2]) / d[..., 2]
            o = o + t[..., None] * d
            ax = -self.fx / (self.width / 2)
            ay = -self.fy / (self.height / 2)
            o_s = np.stack(
                [
                    ax * o[..., 0] / o[..., 2],
                    ay * o[..., 1] / o[..., 2],
                    1 + 2 * self.near / o[..., 2],
                ],
                -1,
            )
            d_s = np.stack(
                [
                    ax * (d[..., 0] / d[..., 2] - o[..., 0] / o[..., 2]),
                    ay * (d[..., 1] / d[..., 2] - o[..., 1] / o[..., 2]),
                    -2 * self.near / o[..., 2],
                ],
                -1,
            )
            o, d = o_s, d_s
        lo, hi = np.asarray(self.lo), np.asarray(self.hi)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / np.where(np.abs(d) < 1e-12, 1e-12, d)
            ta = (lo - o) * inv
            tb = (hi - o) * inv
        t0 = np.maximum(np.minimum(ta, tb).max(axis=-1), 0.0)
        t1 = np.maximum(ta, tb).min(axis=-1)
        return o, d, t0, t1

    def to_json(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "lo": list(self.lo),
            "hi": list(self.hi),
            "fx": self.fx,
            "fy": self.fy,
            "width": self.width,
            "height": self.height,
            "near": self.near,
        }

    @classmethod
    def from_json(cls, obj: dict[str, Any]) -> SceneSpace:
        try:
            return cls(
                kind=obj["kind"],
                lo=tuple(obj["lo"]),
                hi=tuple(obj["hi"]),
                fx=obj["fx"],
                fy=obj["fy"],
                width=obj["width"],
                height=obj["height"],
                near=obj["near"],
            )
        except (KeyError, TypeError) as exc:
            raise InputError(f"malformed scene space record: {exc}") from exc


def space_for(scene_type: str, fx: float, fy: float, width: int, height: int) -> SceneSpace:
    """The default space of a scene type (box for synthetic, NDC of the average camera)."""
    if scene_type == "synthetic":
        return SceneSpace.box()
    if scene_type == "forward":
        return SceneSpace.ndc(fx, fy, float(width), float(height))
    raise InputError(f"unknown scene type {scene_type!r}")
