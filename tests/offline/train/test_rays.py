"""The field's training rays and their samples packed to occupied cells."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from nerfhub.offline.data.dataset import SceneDataset
from nerfhub.offline.train.hull import visual_hull
from nerfhub.offline.train.rays import RaySet, pack_samples
from nerfhub.offline.train.space import SceneSpace
from tests.offline.train.field_fixtures import inputs, load_small_scene


@pytest.fixture(scope="module")
def scene(tmp_path_factory: pytest.TempPathFactory) -> SceneDataset:
    return load_small_scene(tmp_path_factory)


def test_packed_samples_are_sorted_by_ray_and_only_in_occupied_cells(scene: SceneDataset) -> None:
    cams, images, alphas = inputs(scene)
    space = SceneSpace.box()
    rays = RaySet.build(space, cams, images)
    occ = visual_hull(space, 24, cams, alphas, dilate=1)
    rng = np.random.default_rng(0)
    idx = rng.integers(0, len(rays), 512)
    b = pack_samples(rays, idx, occ, space, 0.05, rng)
    m = int((b["delta"] > 0).sum())
    assert m > 0
    ray = b["ray"][:m]
    assert np.all(np.diff(ray) >= 0)
    starts = np.flatnonzero(b["start"][:m])
    np.testing.assert_array_equal(starts, np.r_[0, np.flatnonzero(np.diff(ray)) + 1])
    cells = np.rint(b["pts"][:m] * 23).astype(int)
    assert occ[cells[:, 0], cells[:, 1], cells[:, 2]].all()
    kept = int(b["ray_mask"].sum())
    assert kept == len(np.unique(ray))  # rays without an occupied sample are dropped


def test_packed_batches_carry_the_kept_rays_mask_alpha(scene: SceneDataset) -> None:
    cams, images, alphas = inputs(scene)
    space = SceneSpace.box()
    rays = RaySet.build(space, cams, images, alphas)
    assert rays.alpha is not None
    assert rays.alpha.shape == (len(rays),)
    occ = visual_hull(space, 24, cams, alphas, dilate=1)
    rng = np.random.default_rng(3)
    idx = rng.integers(0, len(rays), 512)
    b = pack_samples(rays, idx, occ, space, 0.05, rng)
    kept = int(b["ray_mask"].sum())
    assert kept > 0
    assert "alpha" in b
    # the alpha rows are the target rows' rays: carry each ray's index as its target
    coded = replace(rays, target=np.repeat(np.arange(len(rays), dtype=np.float32)[:, None], 3, 1))
    c = pack_samples(coded, idx, occ, space, 0.05, np.random.default_rng(3))
    kept = int(c["ray_mask"].sum())
    rows = c["target"][:kept, 0].astype(np.int64)
    np.testing.assert_array_equal(c["alpha"][:kept], rays.alpha[rows])
    assert c["alpha"][kept:].sum() == 0.0  # padding slots
    assert "alpha" not in pack_samples(
        RaySet.build(space, cams, images), idx, occ, space, 0.05, rng
    )
