"""Lazy Adam's active set: the rows a batch reaches, trained as the dense grid would be."""

from __future__ import annotations

import numpy as np
import pytest

from nerfhub.offline.data.dataset import SceneDataset
from nerfhub.offline.train import active_set
from nerfhub.offline.train.active_set import ActiveSet
from nerfhub.offline.train.hull import visual_hull
from nerfhub.offline.train.rays import RaySet, pack_samples
from nerfhub.offline.train.space import SceneSpace
from nerfhub.offline.train.volume import make_step, trilinear
from tests.offline.train.field_fixtures import inputs, load_small_scene


@pytest.fixture(scope="module")
def scene(tmp_path_factory: pytest.TempPathFactory) -> SceneDataset:
    return load_small_scene(tmp_path_factory)


@pytest.fixture
def sparse_small_grids(monkeypatch: pytest.MonkeyPatch) -> None:
    """The tests' small grids in the sparse form (the build trains them densely)."""
    monkeypatch.setattr(active_set, "DENSE_BELOW_NODES", 0)


@pytest.mark.usefixtures("sparse_small_grids")
def test_the_active_set_holds_every_node_a_batch_interpolates(scene: SceneDataset) -> None:
    cams, images, alphas = inputs(scene)
    space, res = SceneSpace.box(), 24
    rays = RaySet.build(space, cams, images)
    occ = visual_hull(space, res, cams, alphas, dilate=1)
    grid = np.zeros((res**3, 4), np.float32)
    active = ActiveSet(grid, np.zeros_like(grid), np.zeros_like(grid), 0, occ)
    assert 0 < len(active.slots) < res**3
    rng = np.random.default_rng(1)
    b = pack_samples(rays, rng.integers(0, len(rays), 512), occ, space, 0.05, rng)
    m = int((b["delta"] > 0).sum())
    x = np.clip(b["pts"][:m], 0.0, 1.0) * (res - 1)
    i0 = np.clip(np.floor(x).astype(int), 0, res - 2)
    lookup = np.asarray(active.act["lookup"])
    for corner in np.ndindex(2, 2, 2):
        c = i0 + np.array(corner)
        node = (c[:, 0] * res + c[:, 1]) * res + c[:, 2]
        assert (lookup[node] < len(active.slots)).all()  # a trained row, never the spare


@pytest.mark.usefixtures("sparse_small_grids")
def test_sparse_steps_equal_dense_ones_on_the_active_rows(scene: SceneDataset) -> None:
    """The sparse step's loss and gradient are the dense grid's, TV term included (its
    pairs with no active end are constants), on the rows it trains."""
    import jax
    import jax.numpy as jnp

    cams, _, alphas = inputs(scene)
    space, res = SceneSpace.box(), 16
    occ = visual_hull(space, res, cams, alphas, dilate=0)
    rng = np.random.default_rng(2)
    grid = rng.normal(size=(res**3, 4)).astype(np.float32)
    active = ActiveSet(grid, np.zeros_like(grid), np.zeros_like(grid), 0, occ)
    vals, _ = active.device_state()
    pts = jnp.asarray(rng.random((300, 3)).astype(np.float32))
    cells = np.clip(np.rint(np.asarray(pts) * (res - 1)).astype(int), 0, res - 1)
    pts = pts[occ[cells[:, 0], cells[:, 1], cells[:, 2]]]  # samples in occupied cells only
    tv_w = 0.3

    def dense(g: jax.Array) -> jax.Array:
        d = g[:, 0].reshape(res, res, res)
        tv = sum(jnp.sum(jnp.diff(d, axis=a) ** 2) for a in range(3)) / ((res - 1) * res * res)
        return jnp.sum(trilinear(g, pts, res) ** 2) + tv_w * tv

    def sparse(v: jax.Array) -> jax.Array:
        act = active.act
        d = jnp.concatenate([v[:, 0], act["fixed"]])
        tv = jnp.sum((d[act["tv_a"]] - d[act["tv_b"]]) ** 2) / ((res - 1) * res * res)
        return jnp.sum(trilinear(v, pts, res, act["lookup"]) ** 2) + tv_w * tv

    g_dense = np.asarray(jax.grad(dense)(jnp.asarray(grid)))
    g_sparse = np.asarray(jax.grad(sparse)(vals))
    k = len(active.slots)
    np.testing.assert_allclose(g_sparse[:k], g_dense[active.slots], rtol=1e-4, atol=1e-6)
    assert not np.any(g_sparse[k:])
    outside = np.setdiff1d(np.arange(res**3), active.slots)
    assert not np.any(g_dense[outside][:, 1:])  # colour: only the samples reach it


def test_a_mostly_active_grid_trains_densely_and_as_the_sparse_form_would(
    scene: SceneDataset, monkeypatch: pytest.MonkeyPatch
) -> None:
    cams, images, _ = inputs(scene)
    space, res = SceneSpace.box(), 12
    rays = RaySet.build(space, cams, images)
    occ = np.ones((res, res, res), bool)  # a forward-facing scene's box: all of it
    rng = np.random.default_rng(4)
    grid = rng.normal(size=(res**3, 4)).astype(np.float32)
    b = pack_samples(rays, rng.integers(0, len(rays), 256), occ, space, 0.1, rng)
    step = make_step(res, -2.0, 0.5)

    def one_step() -> tuple[np.ndarray, bool]:
        active = ActiveSet(grid.copy(), np.zeros_like(grid), np.zeros_like(grid), 0, occ)
        vals, opt = active.device_state()
        vals, opt, _ = step(vals, opt, b, active.act, np.float32(0.1))
        active.sync(vals, opt)
        return active.grid, not active.act

    dense, was_dense = one_step()
    assert was_dense
    monkeypatch.setattr(active_set, "DENSE_FROM", 1.1)  # force the sparse form
    monkeypatch.setattr(active_set, "DENSE_BELOW_NODES", 0)
    sparse, was_dense = one_step()
    assert not was_dense
    np.testing.assert_allclose(dense, sparse, rtol=1e-5, atol=1e-6)
    assert not np.allclose(dense, grid)  # the step moved the grid
