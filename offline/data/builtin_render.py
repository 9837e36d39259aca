"""Tracing and shading the built-in scene: straight RGBA images, anti-aliased.

``trace_rays`` finds each ray's nearest object, ``shade`` lights the hit points (Lambert
plus Blinn-Phong, hard shadows from the world light, ``offline/data/builtin_scene.py``) and
``render_view`` averages an s×s regular grid of subpixel rays per pixel: straight
(unassociated) colour with the coverage in alpha, as Blender's PNGs hold; the background
is transparent. Pure numpy: the same rays give the same bytes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from nerfhub.offline.data.builtin_scene import (
    AMBIENT,
    LIGHT_DIRECTION,
    SCENE_OBJECTS,
    BuiltinSceneConfig,
)
from nerfhub.offline.data.camera import Camera
from nerfhub.offline.data.shapes import FloatArray, Shape

IntArray = NDArray[np.int64]

#: Object id of a ray that hits nothing.
MISS = -1

_EPS_SHADOW = 1e-6  # shadow-ray origin offset along the normal, world units
_MAX_RAYS_PER_BAND = 1 << 18  # bounds memory for large images / supersampling


# -- tracing and shading ----------------------------------------------------------------


@dataclass(frozen=True)
class RayHits:
    """Nearest hits of N rays: distance (inf = miss), unit normal and object id (MISS)."""

    t: FloatArray
    normals: FloatArray
    object_ids: IntArray

    @property
    def hit(self) -> NDArray[np.bool_]:
        hit: NDArray[np.bool_] = self.object_ids != MISS
        return hit


def _bound_candidates(shape: Shape, origins: FloatArray, dirs: FloatArray) -> IntArray:
    """Indices of the rays that meet the shape's bounding sphere in front of their origin."""
    centre, radius = shape.bounds()
    oc = origins - centre
    b = np.einsum("ij,ij->i", oc, dirs)
    disc = b * b - (np.einsum("ij,ij->i", oc, oc) - radius * radius)
    return np.flatnonzero((disc >= 0.0) & (np.sqrt(np.maximum(disc, 0.0)) > b))


def trace_rays(origins: FloatArray, dirs: FloatArray) -> RayHits:
    """Nearest hit among all scene objects for (N, 3) origins and unit directions."""
    n = len(origins)
    t_best = np.full(n, np.inf)
    normals = np.zeros((n, 3))
    ids = np.full(n, MISS, dtype=np.int64)
    for i, obj in enumerate(SCENE_OBJECTS):
        idx = _bound_candidates(obj.shape, origins, dirs)
        if idx.size == 0:
            continue
        t, nrm = obj.shape.intersect(origins[idx], dirs[idx])
        closer = t < t_best[idx]
        sel = idx[closer]
        t_best[sel] = t[closer]
        normals[sel] = nrm[closer]
        ids[sel] = i
    return RayHits(t_best, normals, ids)


def _in_shadow(points: FloatArray) -> NDArray[np.bool_]:
    """Whether anything blocks the light from each (already offset) point."""
    dirs = np.broadcast_to(LIGHT_DIRECTION, points.shape)
    return trace_rays(points, np.ascontiguousarray(dirs)).hit


def shade(
    points: FloatArray, normals: FloatArray, object_ids: IntArray, ray_dirs: FloatArray
) -> FloatArray:
    """Straight RGB in [0, 1] of surface points hit by rays travelling along ``ray_dirs``.

    Albedo × (AMBIENT + (1 - AMBIENT) × lit × max(0, n·l)) plus, for specular objects,
    ``specular × lit × max(0, n·h)^shininess`` with h the Blinn half vector between the
    light and the viewer. ``lit`` is 0 where another object shadows the point.
    """
    n = np.where(np.einsum("ij,ij->i", normals, ray_dirs)[:, None] > 0.0, -normals, normals)
    n_dot_l = n @ LIGHT_DIRECTION
    lit = (n_dot_l > 0.0) & ~_in_shadow(points + _EPS_SHADOW * n)
    diffuse = np.where(lit, n_dot_l, 0.0)
    half = LIGHT_DIRECTION - ray_dirs
    half /= np.maximum(np.linalg.norm(half, axis=1, keepdims=True), 1e-12)
    n_dot_h = np.maximum(np.einsum("ij,ij->i", n, half), 0.0)
    rgb = np.zeros_like(points)
    for i, obj in enumerate(SCENE_OBJECTS):
        sel = object_ids == i
        if not np.any(sel):
            continue
        albedo = obj.texture(points[sel])
        col = albedo * (AMBIENT + (1.0 - AMBIENT) * diffuse[sel])[:, None]
        if obj.specular > 0.0:
            spec = np.where(lit[sel], obj.specular * n_dot_h[sel] ** obj.shininess, 0.0)
            col = col + spec[:, None]
        rgb[sel] = col
    return np.clip(rgb, 0.0, 1.0)


def radiance(origins: FloatArray, dirs: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Straight RGB (N, 3) and coverage alpha (N,) of single rays (background: 0, 0)."""
    hits = trace_rays(origins, dirs)
    rgb = np.zeros_like(origins)
    sel = hits.hit
    if np.any(sel):
        points = origins[sel] + hits.t[sel, None] * dirs[sel]
        rgb[sel] = shade(points, hits.normals[sel], hits.object_ids[sel], dirs[sel])
    return rgb, sel.astype(np.float64)


# -- rendering --------------------------------------------------------------------------


def subpixel_directions(camera: Camera, s: int, row0: int, row1: int) -> FloatArray:
    """Unit world directions of the s×s subpixel centres of pixel rows [row0, row1).

    Shape ((row1-row0)·s, W·s, 3). Subpixel (k, l) of pixel (i, j) goes through
    (i + (k + 0.5)/s, j + (l + 0.5)/s), so s = 1 is ``camera.pixel_directions()``.
    """
    u = (np.arange(camera.width * s, dtype=np.float64) + 0.5) / s
    v = (np.arange(row0 * s, row1 * s, dtype=np.float64) + 0.5) / s
    i, j = np.meshgrid(u, v, indexing="xy")
    d_cam = np.stack(
        [(i - camera.cx) / camera.fx, -(j - camera.cy) / camera.fy, -np.ones_like(i)], axis=-1
    )
    d_world = d_cam @ camera.c2w[:3, :3].T
    unit: FloatArray = d_world / np.linalg.norm(d_world, axis=-1, keepdims=True)
    return unit


def render_view(camera: Camera, config: BuiltinSceneConfig) -> NDArray[np.float32]:
    """Straight RGBA float32 (H, W, 4) of the scene seen by ``camera``.

    Only ``config.supersample`` is used (the camera gives the size). Colour is the
    premultiplied subpixel average divided by alpha, 0 where alpha is 0.
    """
    s = config.supersample
    w, h = camera.width, camera.height
    rows_per_band = max(1, _MAX_RAYS_PER_BAND // (w * s * s))
    out = np.zeros((h, w, 4), dtype=np.float32)
    origin = camera.origin
    for row0 in range(0, h, rows_per_band):
        row1 = min(h, row0 + rows_per_band)
        dirs = subpixel_directions(camera, s, row0, row1).reshape(-1, 3)
        origins = np.ascontiguousarray(np.broadcast_to(origin, dirs.shape))
        rgb, alpha = radiance(origins, dirs)
        premult = np.concatenate([rgb * alpha[:, None], alpha[:, None]], axis=1)
        band = premult.reshape(row1 - row0, s, w, s, 4).mean(axis=(1, 3))
        a = band[..., 3:]
        straight = np.where(a > 0.0, band[..., :3] / np.where(a > 0.0, a, 1.0), 0.0)
        out[row0:row1, :, :3] = np.clip(straight, 0.0, 1.0)
        out[row0:row1, :, 3] = a[..., 0]
    return out
