"""A deterministic CPU triangle rasterizer with the GPU's semantics (numba).

What it reproduces of a WebGL draw of the representation (docs/facts.md § MobileNeRF's encoding):

* sample points at pixel centres ``(i + 0.5, j + 0.5)``; a consistent tie-breaking rule on
  edges (the role of the GPU's top-left rule), so a pixel centre on an edge shared by two
  triangles is covered by exactly one of them: no holes, no double hits;
* perspective-correct interpolation of UVs and a closest-depth test;
* nearest texel lookup (``offline/scene/atlas.py``'s convention) and **alpha discard before the
  depth write**: a fragment on a transparent texel (feature 0 == 0) leaves the pixel to
  whatever lies behind it, as MobileNeRF's ``discard`` does;
* two-sided triangles (no back-face culling); clipping against the near plane.

The output is, per sample, the index of the texel that won (``row * W + col``, −1 where
nothing was drawn), so the shading that follows (``offline/render/shading.py``) can be written
once for numpy and for JAX and gradients can flow into texels and the MLP.

Work is split into horizontal bands rasterized in parallel; each band visits triangles in
index order and only it writes its pixels, so results never depend on thread timing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import NDArray

from nerfhub.offline.data.camera import Camera
from nerfhub.offline.scene.mesh import Mesh

DEFAULT_NEAR = 1e-3


@dataclass(frozen=True)
class Fragments:
    """The visible texel per sample of a rasterized view (sizes of the camera given)."""

    texel: NDArray[np.int32]  # (H, W), row * atlas_width + col, or -1
    face: NDArray[np.int32]  # (H, W) winning triangle index, or -1
    depth: NDArray[np.float32]  # (H, W) view-space depth, inf where empty

    @property
    def covered(self) -> NDArray[np.bool_]:
        return self.texel >= 0


@numba.njit(cache=True, parallel=True)
def _clipped_counts(cam_xyz, faces, near):
    """How many screen triangles each face becomes after clipping to ``d >= near``: 0 (all
    three vertices behind), 1 (all in front, or one: a triangle) or 2 (two: a quad, fanned)."""
    n = faces.shape[0]
    out = np.empty(n, np.int64)
    for f in numba.prange(n):
        n_in = 0
        for k in range(3):
            if -cam_xyz[faces[f, k], 2] >= near:
                n_in += 1
        out[f] = 2 if n_in == 2 else (0 if n_in == 0 else 1)
    return out


@numba.njit(cache=True, parallel=True)
def _setup_triangles(cam_xyz, uvs, faces, fx, fy, cx, cy, near, width, height, n_chunks):
    """Clip to the near plane and project: screen-space triangles with 1/d and UV/d.

    Returns per output triangle: x, y (T,3) pixel coords, invd (T,3), uod/vod (T,3),
    face id (T,), pixel bbox (T,4) = col0, col1, row0, row1 (inclusive; empty if col0>col1).
    The output is in face order whatever the threads: each face's slots come from the
    prefix sum of ``_clipped_counts``, and ``n_chunks`` runs of faces are set up in
    parallel, each writing only its own faces' slots, so the arrays are the same bit for
    bit with any number of threads.
    """
    n = faces.shape[0]
    counts = _clipped_counts(cam_xyz, faces, near)
    start = np.empty(n + 1, np.int64)
    start[0] = 0
    for f in range(n):
        start[f + 1] = start[f] + counts[f]
    total = start[n]
    tx = np.empty((total, 3))
    ty = np.empty((total, 3))
    tinv = np.empty((total, 3))
    tu = np.empty((total, 3))
    tv = np.empty((total, 3))
    tface = np.empty(total, np.int32)
    bbox = np.empty((total, 4), np.int64)
    per = (n + n_chunks - 1) // n_chunks
    for chunk in numba.prange(n_chunks):
        poly = np.empty((4, 5))  # clipped polygon: xc, yc, d, u, v
        src = np.empty((3, 5))
        for f in range(chunk * per, min(n, (chunk + 1) * per)):
            if counts[f] == 0:
                continue
            n_in = 0
            for k in range(3):
                vi = faces[f, k]
                src[k, 0] = cam_xyz[vi, 0]
                src[k, 1] = cam_xyz[vi, 1]
                src[k, 2] = -cam_xyz[vi, 2]  # depth in front of the camera
                src[k, 3] = uvs[vi, 0]
                src[k, 4] = uvs[vi, 1]
                if src[k, 2] >= near:
                    n_in += 1
            m = 0
            if n_in == 3:
                for k in range(3):
                    for c in range(5):
                        poly[k, c] = src[k, c]
                m = 3
            else:  # Sutherland-Hodgman against d >= near
                for k in range(3):
                    a = src[k]
                    b = src[(k + 1) % 3]
                    a_in = a[2] >= near
                    b_in = b[2] >= near
                    if a_in:
                        for c in range(5):
                            poly[m, c] = a[c]
                        m += 1
                    if a_in != b_in:
                        t = (near - a[2]) / (b[2] - a[2])
                        for c in range(5):
                            poly[m, c] = a[c] + t * (b[c] - a[c])
                        m += 1
            count = start[f]
            for s in range(1, m - 1):  # fan triangulation of the clipped polygon
                ids = (0, s, s + 1)
                xmin = 1e30
                xmax = -1e30
                ymin = 1e30
                ymax = -1e30
                for k in range(3):
                    p = poly[ids[k]]
                    inv = 1.0 / p[2]
                    x = cx + fx * p[0] * inv
                    y = cy - fy * p[1] * inv
                    tx[count, k] = x
                    ty[count, k] = y
                    tinv[count, k] = inv
                    tu[count, k] = p[3] * inv
                    tv[count, k] = p[4] * inv
                    xmin = min(xmin, x)
                    xmax = max(xmax, x)
                    ymin = min(ymin, y)
                    ymax = max(ymax, y)
                bbox[count, 0] = max(0, int(np.ceil(xmin - 0.5)))
                bbox[count, 1] = min(width - 1, int(np.floor(xmax - 0.5)))
                bbox[count, 2] = max(0, int(np.ceil(ymin - 0.5)))
                bbox[count, 3] = min(height - 1, int(np.floor(ymax - 0.5)))
                tface[count] = f
                count += 1
    return tx, ty, tinv, tu, tv, tface, bbox


@numba.njit(cache=True, inline="always")
def _tie_ok(ax, ay, bx, by):
    # An edge a->b of a positively oriented triangle owns the centres lying exactly on it
    # iff it points "down" (or exactly left). The rule is antisymmetric in a<->b, so of the
    # two triangles sharing an edge (which traverse it in opposite directions) exactly one
    # owns such a centre.
    dy = by - ay
    return dy > 0.0 or (dy == 0.0 and bx - ax < 0.0)


@numba.njit(cache=True, parallel=True)
def _raster_bands(tx, ty, tinv, tu, tv, tface, bbox, alpha, width, height, n_bands):
    texel = np.full((height, width), -1, np.int32)
    face = np.full((height, width), -1, np.int32)
    zinv = np.zeros((height, width))  # 1/depth; 0 = nothing yet (infinitely far)
    at_h = alpha.shape[0]
    at_w = alpha.shape[1]
    rows_per = (height + n_bands - 1) // n_bands
    for band in numba.prange(n_bands):
        r0 = band * rows_per
        r1 = min(height, r0 + rows_per) - 1
        for t in range(tx.shape[0]):
            if bbox[t, 0] > bbox[t, 1] or bbox[t, 3] < r0 or bbox[t, 2] > r1:
                continue
            x0, x1, x2 = tx[t, 0], tx[t, 1], tx[t, 2]
            y0, y1, y2 = ty[t, 0], ty[t, 1], ty[t, 2]
            w0, w1, w2 = tinv[t, 0], tinv[t, 1], tinv[t, 2]
            u0, u1, u2 = tu[t, 0], tu[t, 1], tu[t, 2]
            v0, v1, v2 = tv[t, 0], tv[t, 1], tv[t, 2]
            area = (x1 - x0) * (y2 - y0) - (y1 - y0) * (x2 - x0)
            if area == 0.0:
                continue
            if area < 0.0:  # orient positively: swap vertices 1 and 2
                x1, x2 = x2, x1
                y1, y2 = y2, y1
                w1, w2 = w2, w1
                u1, u2 = u2, u1
                v1, v2 = v2, v1
                area = -area
            tie0 = _tie_ok(x1, y1, x2, y2)
            tie1 = _tie_ok(x2, y2, x0, y0)
            tie2 = _tie_ok(x0, y0, x1, y1)
            inv_area = 1.0 / area
            for j in range(max(r0, bbox[t, 2]), min(r1, bbox[t, 3]) + 1):
                py = j + 0.5
                for i in range(bbox[t, 0], bbox[t, 1] + 1):
                    px = i + 0.5
                    e0 = (x2 - x1) * (py - y1) - (y2 - y1) * (px - x1)
                    if e0 < 0.0 or (e0 == 0.0 and not tie0):
                        continue
                    e1 = (x0 - x2) * (py - y2) - (y0 - y2) * (px - x2)
                    if e1 < 0.0 or (e1 == 0.0 and not tie1):
                        continue
                    e2 = (x1 - x0) * (py - y0) - (y1 - y0) * (px - x0)
                    if e2 < 0.0 or (e2 == 0.0 and not tie2):
                        continue
                    l0 = e0 * inv_area
                    l1 = e1 * inv_area
                    l2 = e2 * inv_area
                    zi = l0 * w0 + l1 * w1 + l2 * w2
                    if zi <= zinv[j, i]:
                        continue
                    u = (l0 * u0 + l1 * u1 + l2 * u2) / zi
                    v = (l0 * v0 + l1 * v1 + l2 * v2) / zi
                    col = int(np.floor(u * at_w))
                    row = int(np.floor((1.0 - v) * at_h))
                    col = min(max(col, 0), at_w - 1)
                    row = min(max(row, 0), at_h - 1)
                    if not alpha[row, col]:
                        continue  # alpha discard: the fragment never reaches the depth test
                    zinv[j, i] = zi
                    texel[j, i] = row * at_w + col
                    face[j, i] = tface[t]
    return texel, face, zinv


def rasterize(
    mesh: Mesh,
    camera: Camera,
    alpha: NDArray[np.bool_],
    *,
    near: float = DEFAULT_NEAR,
    n_bands: int | None = None,
) -> Fragments:
    """Rasterize ``mesh`` into ``camera``'s image (already at the sampling resolution).

    Args:
        mesh: triangles with UVs.
        camera: the camera whose width × height are the *sample* grid (pass
            ``camera.scaled(2)`` for the viewer's 2× supersampled G-buffer).
        alpha: (H_atlas, W_atlas) binary opacity; fragments on transparent texels are
            discarded.
        near: near-plane depth; geometry in front of it is clipped away.
        n_bands: parallel work units (default: 4 per numba thread). Does not change the
            result.
    """
    w2c = camera.w2c
    v = mesh.vertices.astype(np.float64)
    cam_xyz = v @ w2c[:3, :3].T + w2c[:3, 3]
    tris = _setup_triangles(
        cam_xyz,
        mesh.uvs.astype(np.float64),
        mesh.faces,
        float(camera.fx),
        float(camera.fy),
        float(camera.cx),
        float(camera.cy),
        float(near),
        int(camera.width),
        int(camera.height),
        4 * numba.get_num_threads(),
    )
    bands = n_bands if n_bands is not None else 4 * numba.get_num_threads()
    bands = max(1, min(int(bands), camera.height))
    texel, face, zinv = _raster_bands(  # type: ignore[call-arg]  # numba's Dispatcher
        *tris, np.ascontiguousarray(alpha, dtype=np.bool_), camera.width, camera.height, bands
    )
    with np.errstate(divide="ignore"):
        depth = np.where(zinv > 0, 1.0 / np.where(zinv > 0, zinv, 1.0), np.inf).astype(np.float32)
    return Fragments(texel=texel, face=face, depth=depth)
