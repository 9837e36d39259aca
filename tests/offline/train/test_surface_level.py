"""Choosing the marching-cubes level on training views without masks (photographs).

The mask-IoU rule is exercised end to end by tests/offline/train/test_pipeline.py."""

from __future__ import annotations

import numpy as np
import pytest

from nerfhub.errors import InputError
from nerfhub.offline.data.camera import Camera, look_at
from nerfhub.offline.train.field import FieldResult
from nerfhub.offline.train.space import SceneSpace
from nerfhub.offline.train.surface_level import SURFACE_ALPHAS, choose_surface_alpha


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


def test_a_set_surface_opacity_overrides_the_choice_and_a_binarized_field_keeps_its_own() -> None:
    from dataclasses import replace

    from nerfhub.offline.train.presets import parse_override, preset
    from nerfhub.offline.train.surface_level import surface_opacity

    cfg = preset("tiny")
    assert cfg.surface_alpha is None
    field, cams = slab(0.3), [top_camera()]
    assert surface_opacity(cfg, field, cams, None) == choose_surface_alpha(field, cams, None)
    fixed = parse_override(cfg, "surface_alpha=0.3").validate()
    assert surface_opacity(fixed, field, [], None) == 0.3  # no view is rendered to choose
    binarized = replace(fixed, field=replace(fixed.field, binary_steps=10, binary_alpha=0.6))
    assert surface_opacity(binarized, field, [], None) == 0.6
    with pytest.raises(InputError, match="surface_alpha"):
        parse_override(cfg, "surface_alpha=1.5").validate()


def softplus(x: np.ndarray) -> np.ndarray:
    return np.logaddexp(0.0, x)


def field_of(s: np.ndarray, space: SceneSpace) -> FieldResult:
    """The FieldResult a training whose pre-activation density grid is ``s`` exports."""
    res = s.shape[0]
    voxel = 2.0 * 1.0 / (res - 1)
    density = (softplus(s.astype(np.float64)) / voxel).astype(np.float32)
    return FieldResult(density, np.full((*s.shape, 3), 0.25, np.float32), space)


def test_log_density_recovers_the_grid_training_interpolates() -> None:
    rng = np.random.default_rng(0)
    s = rng.uniform(-20.0, 30.0, (6, 6, 6))
    f = field_of(s, SceneSpace.box(1.0))
    np.testing.assert_allclose(f.log_density(), s, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(f.color_logits(), np.log(0.25 / 0.75), atol=1e-5)
    assert f.surface_level(0.5) == 0.0  # softplus(0) = ln 2: one voxel half opaque


def test_the_surface_sits_where_the_trained_field_crosses_the_level() -> None:
    """Between nodes of s = -10 and s = 5 the field (softplus after trilinear) is half
    opaque per voxel at s = 0, 2/3 of the way; σ itself, linear between the nodes, crosses
    that density at 1/7: marching cubes must run on ``log_density``."""
    from nerfhub.offline.train.surface import extract_surface

    res = 8
    s = np.full((res, res, res), -10.0)
    s[4:] = 5.0  # the step lies between nodes 3 and 4 along x
    space = SceneSpace.box(1.0)
    f = field_of(s, space)

    def step_face(verts: np.ndarray) -> np.ndarray:
        """The vertices off the box's walls (where the block is closed), in node units."""
        node = (verts[:, 0] + 1.0) / 2.0 * (res - 1)  # world x back to node units
        inside = (np.abs(verts[:, 1:]) < 1.0 - 1e-6).all(axis=1) & (node < res - 1 - 1e-6)
        assert inside.sum() > 10
        return node[inside]

    verts, _ = extract_surface(f.log_density(), space, f.surface_level(0.5))
    np.testing.assert_allclose(step_face(verts), 3.0 + 2.0 / 3.0, atol=1e-3)
    naive, _ = extract_surface(f.density, space, -np.log(0.5) / f.voxel)
    assert abs(float(np.median(step_face(naive))) - (3.0 + 1.0 / 7.0)) < 0.02
