"""Ray-traced primitive shapes: nearest hit and outward normal of many rays at once.

The solids the built-in scene (``offline/data/builtin_scene.py``) is made of. Every shape's
``intersect(origins, dirs)`` takes (N, 3) ray origins and unit directions and returns
(t, normals): the nearest hit distance (inf where none) and the outward unit normal there
(N, 3). Rays are assumed to start outside the (closed) shapes. ``bounds()`` is a bounding
sphere (centre, radius) the tracer uses to skip rays that cannot hit. World +Z is up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

_EPS_T = 1e-9  # smallest ray parameter that counts as a hit


def _rot_z(degrees: float) -> FloatArray:
    """3×3 rotation about world +Z; its columns are the rotated local axes."""
    a = math.radians(degrees)
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class Sphere:
    """A solid sphere."""

    center: tuple[float, float, float]
    radius: float

    def intersect(self, origins: FloatArray, dirs: FloatArray) -> tuple[FloatArray, FloatArray]:
        c = np.asarray(self.center)
        oc = origins - c
        b = np.einsum("ij,ij->i", oc, dirs)
        disc = b * b - (np.einsum("ij,ij->i", oc, oc) - self.radius**2)
        t = -b - np.sqrt(np.maximum(disc, 0.0))
        t = np.where((disc >= 0.0) & (t > _EPS_T), t, np.inf)
        normals = (origins + np.where(np.isfinite(t), t, 0.0)[:, None] * dirs - c) / self.radius
        return t, normals

    def bounds(self) -> tuple[FloatArray, float]:
        """A bounding sphere (centre, radius)."""
        return np.asarray(self.center, dtype=np.float64), self.radius


@dataclass(frozen=True)
class Disk:
    """A flat, zero-thickness disk in the horizontal plane ``z = height`` (two-sided)."""

    center_xy: tuple[float, float]
    height: float
    radius: float

    def intersect(self, origins: FloatArray, dirs: FloatArray) -> tuple[FloatArray, FloatArray]:
        dz = dirs[:, 2]
        safe = np.where(dz == 0.0, 1.0, dz)
        t = np.where(dz == 0.0, np.inf, (self.height - origins[:, 2]) / safe)
        tt = np.where(np.isfinite(t), t, 0.0)
        x = origins[:, 0] + tt * dirs[:, 0] - self.center_xy[0]
        y = origins[:, 1] + tt * dirs[:, 1] - self.center_xy[1]
        t = np.where((t > _EPS_T) & (x * x + y * y <= self.radius**2), t, np.inf)
        normals = np.zeros_like(origins)
        normals[:, 2] = 1.0
        return t, normals

    def bounds(self) -> tuple[FloatArray, float]:
        """A bounding sphere (centre, radius)."""
        return np.array([*self.center_xy, self.height]), self.radius


@dataclass(frozen=True)
class OrientedBox:
    """A box of half-extents ``half`` centred at ``center``, turned ``yaw_deg`` about Z."""

    center: tuple[float, float, float]
    half: tuple[float, float, float]
    yaw_deg: float = 0.0

    @property
    def rotation(self) -> FloatArray:
        return _rot_z(self.yaw_deg)

    def to_local(self, points: FloatArray) -> FloatArray:
        """World points in the box frame (origin at the centre, axes along the edges)."""
        local: FloatArray = (points - np.asarray(self.center)) @ self.rotation
        return local

    def intersect(self, origins: FloatArray, dirs: FloatArray) -> tuple[FloatArray, FloatArray]:
        rot = self.rotation
        o = self.to_local(origins)
        d = dirs @ rot
        d = np.where(d == 0.0, 1e-30, d)
        h = np.asarray(self.half)
        t0, t1 = (-h - o) / d, (h - o) / d
        t_near, t_far = np.minimum(t0, t1), np.maximum(t0, t1)
        axis = np.argmax(t_near, axis=1)
        rows = np.arange(len(origins))
        t_enter, t_exit = t_near[rows, axis], np.min(t_far, axis=1)
        t = np.where((t_enter <= t_exit) & (t_enter > _EPS_T), t_enter, np.inf)
        n_local = np.zeros_like(origins)
        n_local[rows, axis] = -np.sign(d[rows, axis])
        return t, n_local @ rot.T

    def bounds(self) -> tuple[FloatArray, float]:
        """A bounding sphere (centre, radius)."""
        return np.asarray(self.center, dtype=np.float64), float(np.linalg.norm(self.half))


@dataclass(frozen=True)
class VerticalCylinder:
    """A capped cylinder with a vertical axis through ``center_xy``, from z0 up to z1."""

    center_xy: tuple[float, float]
    radius: float
    z0: float
    z1: float

    def intersect(self, origins: FloatArray, dirs: FloatArray) -> tuple[FloatArray, FloatArray]:
        ox = origins[:, 0] - self.center_xy[0]
        oy = origins[:, 1] - self.center_xy[1]
        dx, dy, dz = dirs[:, 0], dirs[:, 1], dirs[:, 2]
        a = dx * dx + dy * dy
        b = ox * dx + oy * dy
        disc = b * b - a * (ox * ox + oy * oy - self.radius**2)
        t_side = (-b - np.sqrt(np.maximum(disc, 0.0))) / np.where(a > 1e-18, a, 1.0)
        z_side = origins[:, 2] + t_side * dz
        ok = (a > 1e-18) & (disc >= 0.0) & (t_side > _EPS_T)
        ok &= (z_side >= self.z0) & (z_side <= self.z1)
        t_at = np.where(ok, t_side, 0.0)
        n_side = np.stack([ox + t_at * dx, oy + t_at * dy, np.zeros_like(ox)], axis=1)
        n_side = np.where(ok[:, None], n_side / self.radius, 0.0)
        t_side = np.where(ok, t_side, np.inf)

        t, normals = t_side, n_side
        for z_cap, n_z in ((self.z1, 1.0), (self.z0, -1.0)):
            cap = Disk(self.center_xy, z_cap, self.radius)
            t_cap, _ = cap.intersect(origins, dirs)
            closer = t_cap < t
            t = np.where(closer, t_cap, t)
            normals = np.where(closer[:, None], np.array([0.0, 0.0, n_z]), normals)
        return t, normals

    def bounds(self) -> tuple[FloatArray, float]:
        """A bounding sphere (centre, radius)."""
        half_height = 0.5 * (self.z1 - self.z0)
        centre = np.array([*self.center_xy, 0.5 * (self.z0 + self.z1)])
        return centre, math.hypot(half_height, self.radius)


Shape = Sphere | Disk | OrientedBox | VerticalCylinder
