"""Pseudo views: cameras between the training cameras, with the field's render as target.

A forward-facing scene has few photographs (fern: 17), and the baked mesh fits them far
better than the views between them: the field generalizes to its test views where the
mesh does not (docs/training.md § Stages). Two things go wrong between the training views:

- **holes**: visibility culling (``surface.visible_faces``) drops every triangle no
  training camera sees, and a camera between two of them sees some of those — the
  backdrop behind a fern leaf, the side of a stone (holes showing the white background);
- **noise**: each triangle's texel is fitted to the few pixels that see it, so a triangle
  seen at a grazing angle from one photograph takes whatever colour makes that photograph
  right.

Pseudo views put cameras midway between neighbouring training cameras, keep the triangles
they see, and add the field's render of them to texel training as extra targets (the
field distilled into the mesh where there is no photograph). Not in the NeRFHub paper or
MobileNeRF (whose grid is optimized from the photographs alone); nerfhub's addition for
CPU-scale forward scenes, with its effect in docs/training.md.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from nerfhub.errors import InputError
from nerfhub.offline.data.camera import Camera


def midway_cameras(cameras: list[Camera], count: int, neighbours: int = 6) -> list[Camera]:
    """Up to ``count`` cameras halfway between each camera and its ``neighbours`` nearest.

    Position: the midpoint; orientation: the rotations' spherical midpoint (slerp at ½);
    intrinsics: the first camera's of the pair. Pairs are taken shortest first (the views
    nearest the photographs, whose field render is most trustworthy) and de-duplicated;
    the result is deterministic.
    """
    if count < 0:
        raise InputError(f"pseudo view count must be >= 0, got {count}")
    if count == 0 or len(cameras) < 2:
        return []
    origins = np.stack([c.origin for c in cameras])
    dist = np.linalg.norm(origins[:, None, :] - origins[None, :, :], axis=-1)
    np.fill_diagonal(dist, np.inf)
    k = min(neighbours, len(cameras) - 1)
    nearest = np.argsort(dist, axis=1, kind="stable")[:, :k]
    pairs = {(min(i, int(j)), max(i, int(j))) for i in range(len(cameras)) for j in nearest[i]}
    ordered = sorted(pairs, key=lambda p: (float(dist[p]), p))[:count]
    out = []
    for i, j in ordered:
        a, b = cameras[i], cameras[j]
        rot = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([a.c2w[:3, :3], b.c2w[:3, :3]])))
        c2w = np.eye(4)
        c2w[:3, :3] = rot(0.5).as_matrix()
        c2w[:3, 3] = (a.origin + b.origin) / 2.0
        out.append(Camera(a.width, a.height, a.fx, a.fy, a.cx, a.cy, c2w))
    return out
