"""Choosing the marching-cubes level on training views without masks (photographs).

The mask-IoU rule is exercised end to end by tests/offline/test_train.py."""

from __future__ import annotations

import numpy as np

from nerfhub.offline.camera import Camera, look_at
from nerfhub.offline.field import FieldResult
from nerfhub.offline.space import SceneSpace
from nerfhub.offline.train import SURFACE_ALPHAS, choose_surface_alpha


def slab(peak_per_voxel: float, res: int = 24) -> FieldResult:
    """A horizontal slab through the whole box, density ``peak`` per voxel at its core."""
    space = SceneSpace.box(1.0)
    z = np.linspace(-1, 1, res)
    profile = peak_per_voxel * np.exp(-((z / 0.2) ** 2))
    density = np.broadcast_to(profile[None, None, :], (res, res, res)).astype(np.float32)
    voxel = 2.0 / (res - 1)
    return FieldResult(density / voxel, np.zeros((res, res, res, 3), np.float32), space)


def top_camera() -> Camera:
    # narrow field of view: the slab fills the whole image
    return Camera(
        16, 16, 40, 40, 8, 8, look_at(np.array([0, 0, 3.0]), np.zeros(3), np.array([0, 1.0, 0]))
    )


def test_without_masks_the_most_opaque_hole_free_level_wins() -> None:
    dense = choose_surface_alpha(slab(5.0), [top_camera()], None)
    assert dense == SURFACE_ALPHAS[0]
    soft = choose_surface_alpha(slab(0.3), [top_camera()], None)
    assert soft < dense  # only a lower level exists in a soft field
