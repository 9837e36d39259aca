"""Where the quality goes, stage by stage, on the test views (``train_report.json``'s
``eval.stages``).

- ``field``: the grid field's own volume render (``field_views.render_field_views``), the
  ceiling the geometry is extracted from;
- ``bake``: the extracted mesh showing the field's colour at each texel (the features texel
  training starts from, ``stages.initial_logits``) with nearest texels, binary alpha and the
  viewer's 2× supersampled coverage, no MLP: what the geometry and the field's colours give
  before any texel is trained;
- ``model``: the trained atlas at 8 bits through the MLP (``pipeline.evaluate``, per width).

Each figure is the mean PSNR over the same views, against the same ground truth.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from nerfhub.offline.data.camera import Camera
from nerfhub.offline.render.metrics import psnr
from nerfhub.offline.render.raster import rasterize
from nerfhub.offline.render.shading import to_blocks
from nerfhub.offline.train.field import FieldResult
from nerfhub.offline.train.field_views import render_field_views
from nerfhub.offline.train.surface import TexelMesh

#: the field's render spacing here, in voxels (the field's own test figure in
#: ``benchmarks/bench_field.py`` uses the same)
FIELD_STEP_VOXELS = 0.5


def bake_render(
    surface: TexelMesh, logits: NDArray[np.floating], camera: Camera, supersample: int = 2
) -> NDArray[np.float32]:
    """(H, W, 3) the mesh with each texel's colour ``sigmoid(logits[:, :3])``, averaged over
    the supersampled samples and blended with white by coverage."""
    colour = (1.0 / (1.0 + np.exp(-np.asarray(logits, np.float64)[:, :3]))).astype(np.float32)
    frags = rasterize(surface.mesh, camera.scaled(supersample), surface.used)
    s = supersample
    blocks = to_blocks(np, frags.texel, s).reshape(camera.height * camera.width, s * s)
    covered = blocks >= 0
    rgb = np.where(covered[..., None], colour[np.where(covered, blocks, 0)], 1.0).mean(axis=1)
    return rgb.reshape(camera.height, camera.width, 3).astype(np.float32)


def stage_scores(
    field: FieldResult,
    surface: TexelMesh,
    initial: NDArray[np.floating],
    cameras: Sequence[Camera],
    images: Sequence[NDArray[np.floating]],
    supersample: int = 2,
) -> dict[str, Any]:
    """``{"views", "field_psnr_db", "bake_psnr_db"}`` over the given test views."""
    fields = render_field_views(field, list(cameras), FIELD_STEP_VOXELS)
    field_db = [psnr(f, img) for f, img in zip(fields, images, strict=True)]
    bake_db = [
        psnr(bake_render(surface, initial, cam, supersample), img)
        for cam, img in zip(cameras, images, strict=True)
    ]
    return {
        "views": len(field_db),
        "field_psnr_db": float(np.mean(field_db)),
        "bake_psnr_db": float(np.mean(bake_db)),
    }
