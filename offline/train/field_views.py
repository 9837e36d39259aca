"""A trained field's volume render of camera views, rendered as it trained.

``render_field_views`` renders a ``FieldResult`` at any cameras: the forward-facing scenes'
pseudo views (``offline/train/pseudo.py``) that join the texels' training images, and the
field's own test PSNR in ``benchmarks/bench_field.py``. The grids are interpolated before
their activations, as training does (``FieldResult.log_density``), so the render is the
field that was trained, not a smoothed copy of it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from nerfhub.errors import InputError
from nerfhub.offline.data.camera import Camera
from nerfhub.offline.train.field import FieldResult
from nerfhub.offline.train.rays import RaySet, pack_samples
from nerfhub.offline.train.volume import composite, trilinear


def render_field_views(
    result: FieldResult,
    cameras: list[Camera],
    step_voxels: float = 0.5,
    batch: int = 4096,
    progress: Callable[[int, int, dict[str, Any]], None] | None = None,
) -> list[NDArray[np.float32]]:
    """The field's volume render of each camera's view, (H, W, 3) in [0, 1] over white.

    Rendered as training interpolates the grids (softplus and sigmoid after the trilinear
    interpolation) with samples ``step_voxels`` apart (jittered, seed 0) in the cells whose
    density reaches opacity 1e-3 (dilated by one node); a ray that meets none is white.
    ``progress(done, total, {})`` after each view."""
    import jax
    import jax.numpy as jnp
    from scipy.ndimage import maximum_filter

    space, res = result.space, result.resolution
    if not 0.0 < step_voxels <= 4.0:
        raise InputError(f"step_voxels must be in (0, 4], got {step_voxels}")
    step = step_voxels * result.voxel
    grid = jnp.asarray(
        np.concatenate(
            [result.log_density().reshape(-1, 1), result.color_logits().reshape(-1, 3)], axis=1
        )
    )
    occupied = maximum_filter((1.0 - np.exp(-result.density * step)) > 1e-3, size=3)
    rng = np.random.default_rng(0)

    @jax.jit
    def render(pts: Any, ray: Any, start: Any, slots: Any) -> Any:
        v = trilinear(grid, pts, res)
        sigma_delta = jax.nn.softplus(v[:, 0]) * step_voxels  # the grid holds σ per voxel
        return composite(sigma_delta, jax.nn.sigmoid(v[:, 1:]), ray, start, slots.shape[0])

    views = []
    for cam in cameras:
        blank = np.ones((cam.height, cam.width, 3), np.float32)
        rays = RaySet.build(space, [cam], [blank])
        out = np.ones((len(rays), 3), np.float32)
        for a in range(0, len(rays), batch):
            idx = np.arange(a, min(a + batch, len(rays)))
            b = pack_samples(rays, idx, occupied, space, step, rng, step_voxels, with_index=True)
            kept = b["index"]
            # a fixed number of ray slots per call (one spare for padding): one compile
            rgb = np.asarray(render(b["pts"], b["ray"], b["start"], jnp.zeros(batch + 1)))
            out[idx[kept]] = np.clip(rgb[: len(kept)], 0.0, 1.0)
        views.append(out.reshape(cam.height, cam.width, 3))
        if progress is not None:
            progress(len(views), len(cameras), {})
    return views
