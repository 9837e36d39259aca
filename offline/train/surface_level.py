"""The iso level the mesh is extracted at, as a per-voxel opacity of the grid field.

The surface stage runs marching cubes on ``FieldResult.log_density`` at
``FieldResult.surface_level(alpha)``; this module picks ``alpha`` (``surface_opacity``):
a binarized field's own threshold, else the preset's ``surface_alpha``, else the level
the training views choose among ``SURFACE_ALPHAS`` (``choose_surface_alpha``: the masks'
silhouette IoU, or for photographs the most opaque level that leaves no holes). The mesh
is the geometry of the MobileNeRF-style model (paper §4); docs/training.md § Stages says
why the level is chosen on views.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from nerfhub.errors import InputError
from nerfhub.offline.scene.mesh import Mesh
from nerfhub.offline.train.field import FieldResult
from nerfhub.offline.train.presets import TrainConfig

SURFACE_ALPHAS = (0.5, 0.35, 0.2, 0.12, 0.07, 0.04)


def surface_opacity(
    config: TrainConfig,
    field: FieldResult,
    cameras: list[Any],
    masks: list[NDArray[np.float32]] | None,
) -> float:
    """The per-voxel opacity the mesh is extracted at: a binarized field's threshold (it
    was trained with hard surfaces there), else ``config.surface_alpha`` when set, else the
    one the training views choose (``choose_surface_alpha``)."""
    if config.field.binary_steps > 0:
        return config.field.binary_alpha
    if config.surface_alpha is not None:
        return config.surface_alpha
    return choose_surface_alpha(field, cameras, masks)


FULL_COVERAGE = 0.98


def choose_surface_alpha(
    field: FieldResult,
    cameras: list[Any],
    alphas: list[NDArray[np.float32]] | None,
    n_views: int = 8,
) -> float:
    """The iso level (as a per-voxel opacity) of the mesh, chosen on training views.

    A soft, under-trained density has no single right level, so the training images decide
    among a few: with masks (synthetic scenes), the level whose mesh silhouettes best match
    them (IoU); without (photographs, where the scene fills every pixel), the highest level
    whose mesh still covers ``FULL_COVERAGE`` of the pixels (the most opaque surface that
    leaves no holes), else the one covering the most.
    """
    from nerfhub.offline.render.raster import rasterize
    from nerfhub.offline.train.surface import extract_surface

    picks = np.linspace(0, len(cameras) - 1, min(n_views, len(cameras))).round().astype(int)
    best, best_iou = SURFACE_ALPHAS[0], -1.0
    grid = field.log_density()
    for a in SURFACE_ALPHAS:
        try:
            verts, faces = extract_surface(grid, field.space, field.surface_level(a))
        except InputError:
            continue
        mesh = Mesh(verts, np.full((len(verts), 2), 0.5, np.float32), faces)
        inter = union = 0
        for k in picks:
            hit = rasterize(mesh, cameras[k], np.ones((1, 1), bool)).texel >= 0
            mask = alphas[k] > 0.5 if alphas is not None else np.ones_like(hit)
            inter += int((hit & mask).sum())
            union += int((hit | mask).sum())
        iou = inter / max(union, 1)
        if alphas is None and iou >= FULL_COVERAGE:
            return a  # SURFACE_ALPHAS run from the most opaque level down
        if iou > best_iou:
            best, best_iou = a, iou
    return best
