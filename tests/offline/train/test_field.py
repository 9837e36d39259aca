"""Stage 1: the grid field and its packed sampler."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from nerfhub.errors import InputError
from nerfhub.offline.data.camera import Camera, look_at
from nerfhub.offline.data.dataset import SceneDataset
from nerfhub.offline.data.load import load_dataset
from nerfhub.offline.train.checkpoint import Checkpointer, TrainingDiverged
from nerfhub.offline.train.field import (
    ActiveSet,
    RaySet,
    composite,
    hull_box,
    pack_samples,
    train_field,
    visual_hull,
)
from nerfhub.offline.train.space import SceneSpace
from tests.offline.training_fixtures import small_config, small_scene


@pytest.fixture(scope="module")
def scene(tmp_path_factory: pytest.TempPathFactory) -> SceneDataset:
    return load_dataset(small_scene(tmp_path_factory.mktemp("scene")), splits=("train",))


def inputs(ds: SceneDataset) -> tuple[list, list, list]:  # type: ignore[type-arg]
    split = ds.split("train")
    assert split.images is not None
    assert split.alpha is not None
    return [f.camera for f in split.frames], list(split.images), list(split.alpha)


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


def test_training_lowers_the_loss(scene: SceneDataset) -> None:
    cams, images, alphas = inputs(scene)
    losses: list[float] = []
    cfg = small_config().field
    train_field(
        SceneSpace.box(),
        cams,
        images,
        cfg,
        alphas=alphas,
        progress=lambda i, n, info: losses.append(info["loss"]),
    )
    assert len(losses) == cfg.coarse_steps + cfg.fine_steps
    assert np.mean(losses[-10:]) < 0.5 * np.mean(losses[:10])


def test_resume_equals_a_straight_run(scene: SceneDataset, tmp_path: Path) -> None:
    cams, images, alphas = inputs(scene)
    cfg = replace(small_config().field, coarse_steps=30, fine_steps=50, checkpoint_every=20)
    straight = train_field(SceneSpace.box(), cams, images, cfg, alphas=alphas)

    def crash(i: int, n: int, info: dict) -> None:  # type: ignore[type-arg]
        if i == 55:
            raise KeyboardInterrupt

    ck = Checkpointer(tmp_path, "field")
    with pytest.raises(KeyboardInterrupt):
        train_field(
            SceneSpace.box(), cams, images, cfg, alphas=alphas, progress=crash, checkpointer=ck
        )
    assert ck.load()[0] == 40  # type: ignore[index]
    resumed = train_field(SceneSpace.box(), cams, images, cfg, alphas=alphas, checkpointer=ck)
    np.testing.assert_array_equal(resumed.density, straight.density)
    np.testing.assert_array_equal(resumed.color, straight.color)


def test_nan_loss_stops_with_the_step_and_keeps_the_checkpoint(
    scene: SceneDataset, tmp_path: Path
) -> None:
    cams, images, alphas = inputs(scene)
    cfg = replace(small_config().field, coarse_steps=30, fine_steps=0, checkpoint_every=10)
    ck = Checkpointer(tmp_path, "field")
    train_field(
        SceneSpace.box(),
        cams,
        images,
        replace(cfg, coarse_steps=10),
        alphas=alphas,
        checkpointer=ck,
    )
    poisoned = [np.full_like(img, np.nan) for img in images]
    with pytest.raises(TrainingDiverged, match="step 11") as err:
        train_field(SceneSpace.box(), cams, poisoned, cfg, alphas=alphas, checkpointer=ck)
    assert err.value.step == 11
    assert ck.load()[0] == 10  # type: ignore[index]


def test_cameras_that_see_nothing_of_the_bounds_are_rejected(scene: SceneDataset) -> None:
    _, images, _ = inputs(scene)
    away = scene.split("train").frames[0].camera
    far = replace(away, c2w=look_at(np.array([0.0, 0.0, 50.0]), np.array([0.0, 0.0, 100.0])))
    with pytest.raises(InputError, match="no training ray"):
        train_field(SceneSpace.box(), [far], images[:1], small_config().field)


def test_binarized_compositing_shows_the_first_opaque_sample() -> None:
    import jax
    import jax.numpy as jnp

    # ray 0: samples of opacity 0.1, 0.6, 0.9; ray 1: 0.2, 0.25 (never opaque)
    alpha = np.array([0.1, 0.6, 0.9, 0.2, 0.25], np.float32)
    sd = jnp.asarray(-np.log1p(-alpha))
    rgb = jnp.asarray(np.eye(3, dtype=np.float32)[[0, 1, 2, 0, 1]])
    ray = jnp.asarray([0, 0, 0, 1, 1])
    start = jnp.asarray([1.0, 0, 0, 1, 0])
    out = np.asarray(composite(sd, rgb, ray, start, 2, hard=0.5))
    np.testing.assert_allclose(out[0], [0.0, 1.0, 0.0], atol=1e-6)  # the 0.6 sample alone
    np.testing.assert_allclose(out[1], [1.0, 1.0, 1.0], atol=1e-6)  # white background
    soft = np.asarray(composite(sd, rgb, ray, start, 2))
    assert 0.0 < soft[0, 0] < 1.0  # continuous: a blend
    # straight-through: the binarized forward still passes gradients to the opacities
    g = jax.grad(lambda s: composite(s, rgb, ray, start, 2, hard=0.5)[0, 1])(sd)
    assert np.all(np.isfinite(np.asarray(g)))
    assert np.abs(np.asarray(g)[:2]).sum() > 0


def test_binarized_phase_trains_after_the_continuous_ones(scene: SceneDataset) -> None:
    cams, images, alphas = inputs(scene)
    cfg = replace(small_config().field, binary_steps=60)
    losses: list[float] = []
    train_field(
        SceneSpace.box(),
        cams,
        images,
        cfg,
        alphas=alphas,
        progress=lambda i, n, info: losses.append(info["loss"]),
    )
    assert len(losses) == cfg.coarse_steps + cfg.fine_steps + 60
    assert all(np.isfinite(x) for x in losses)
    # switching to hard opacity costs at first (the soft field's colours at its first
    # opaque samples are not the surface's yet), then the binarized loss falls
    binary = np.asarray(losses[cfg.coarse_steps + cfg.fine_steps :])
    assert binary[-5:].mean() < 0.5 * binary[:5].mean()


def test_binary_alpha_must_be_an_opacity() -> None:
    with pytest.raises(InputError, match="binary_alpha"):
        replace(small_config().field, binary_alpha=1.0).validate()


@pytest.fixture
def sparse_small_grids(monkeypatch: pytest.MonkeyPatch) -> None:
    """The tests' small grids in the sparse form (the build trains them densely)."""
    from nerfhub.offline.train import field

    monkeypatch.setattr(field, "DENSE_BELOW_NODES", 0)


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

    from nerfhub.offline.train.field import _trilinear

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
        return jnp.sum(_trilinear(g, pts, res) ** 2) + tv_w * tv

    def sparse(v: jax.Array) -> jax.Array:
        act = active.act
        d = jnp.concatenate([v[:, 0], act["fixed"]])
        tv = jnp.sum((d[act["tv_a"]] - d[act["tv_b"]]) ** 2) / ((res - 1) * res * res)
        return jnp.sum(_trilinear(v, pts, res, act["lookup"]) ** 2) + tv_w * tv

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
    from nerfhub.offline.train import field

    cams, images, _ = inputs(scene)
    space, res = SceneSpace.box(), 12
    rays = RaySet.build(space, cams, images)
    occ = np.ones((res, res, res), bool)  # a forward-facing scene's box: all of it
    rng = np.random.default_rng(4)
    grid = rng.normal(size=(res**3, 4)).astype(np.float32)
    b = pack_samples(rays, rng.integers(0, len(rays), 256), occ, space, 0.1, rng)
    step = field._make_step(res, -2.0, 0.5)

    def one_step() -> tuple[np.ndarray, bool]:
        active = ActiveSet(grid.copy(), np.zeros_like(grid), np.zeros_like(grid), 0, occ)
        vals, opt = active.device_state()
        vals, opt, _ = step(vals, opt, b, active.act, np.float32(0.1))
        active.sync(vals, opt)
        return active.grid, not active.act

    dense, was_dense = one_step()
    assert was_dense
    monkeypatch.setattr(field, "DENSE_FROM", 1.1)  # force the sparse form
    monkeypatch.setattr(field, "DENSE_BELOW_NODES", 0)
    sparse, was_dense = one_step()
    assert not was_dense
    np.testing.assert_allclose(dense, sparse, rtol=1e-5, atol=1e-6)
    assert not np.allclose(dense, grid)  # the step moved the grid


def _ball_views(centre: np.ndarray, radius: float, n: int = 12) -> tuple[list, list]:  # type: ignore[type-arg]
    """Cameras around the origin and the exact masks of a ball seen from each."""
    cams, masks = [], []
    for k in range(n):
        a, e = 2 * np.pi * k / n, 0.3 + 0.5 * (k % 3) / 2
        eye = 4.0 * np.array([np.cos(a) * np.cos(e), np.sin(a) * np.cos(e), np.sin(e)])
        cam = Camera(64, 64, 60.0, 60.0, 32.0, 32.0, look_at(eye, np.zeros(3)))
        d = cam.pixel_directions().reshape(-1, 3)
        d = d / np.linalg.norm(d, axis=1, keepdims=True)
        oc = cam.origin - centre  # ray–sphere test: the ray's closest approach to the centre
        t = -(d @ oc)
        closest = np.linalg.norm(oc[None, :] + t[:, None] * d, axis=1)
        masks.append((closest < radius).reshape(64, 64).astype(np.float32))
        cams.append(cam)
    return cams, masks


def test_the_hull_box_is_the_smallest_cube_holding_the_visual_hull() -> None:
    centre, radius = np.array([0.3, -0.2, 0.1]), 0.5
    cams, masks = _ball_views(centre, radius)
    space = SceneSpace.box()
    box = hull_box(space, cams, masks, res=48)
    lo, hi = np.asarray(box.lo), np.asarray(box.hi)
    side = hi - lo
    np.testing.assert_allclose(side, side[0])  # a cube: the grid's voxels stay cubic
    # holds the ball, with at most the hull's looseness, its dilation and a node of margin
    assert np.all(lo <= centre - radius)
    assert np.all(hi >= centre + radius)
    assert side[0] < 2 * radius + 0.8
    np.testing.assert_allclose((lo + hi) / 2, centre, atol=0.15)


def test_the_hull_box_stays_inside_the_space() -> None:
    cams, masks = _ball_views(np.array([1.2, 0.0, 0.0]), 0.5)  # pokes out of the bounds
    box = hull_box(SceneSpace.box(), cams, masks, res=48)
    assert np.all(np.asarray(box.lo) >= -1.5 - 1e-9)
    assert np.all(np.asarray(box.hi) <= 1.5 + 1e-9)
    assert box.hi[0] == pytest.approx(1.5)


def test_the_hull_box_keeps_the_space_when_the_masks_see_nothing() -> None:
    cams, masks = _ball_views(np.zeros(3), 0.5)
    empty = [np.zeros_like(m) for m in masks]
    assert hull_box(SceneSpace.box(), cams, empty, res=24) == SceneSpace.box()
    with pytest.raises(InputError, match="box space"):
        hull_box(SceneSpace.ndc(100.0, 100.0, 64.0, 64.0), cams, masks)


def _one_step(
    scene: SceneDataset, seed: int, masks: bool = False, **step: Any
) -> tuple[np.ndarray, float]:
    """One ``_make_step(12, -2.0, **step)`` from a random 12-node grid on a batch of the
    scene's rays (carrying the masks' alpha with ``masks``): the updated grid and the
    reported loss."""
    import jax.numpy as jnp
    import optax

    from nerfhub.offline.train.field import _make_step

    cams, images, alphas = inputs(scene)
    space, res = SceneSpace.box(), 12
    rays = RaySet.build(space, cams, images, alphas if masks else None)
    occ = visual_hull(space, res, cams, alphas, dilate=1)
    rng = np.random.default_rng(seed)
    batch = pack_samples(rays, rng.integers(0, len(rays), 256), occ, space, 3.0 / (res - 1), rng)
    vals = jnp.asarray(rng.normal(size=(res**3, 4)).astype(np.float32))
    state = optax.scale_by_adam().init(vals)
    new, _, mse = _make_step(res, -2.0, **step)(vals, state, batch, {}, np.float32(0.1))
    return np.asarray(new), float(mse)


def test_a_zero_tv_weight_steps_on_the_render_loss_alone(scene: SceneDataset) -> None:
    """tv_weight 0 (the default preset's synthetic fields) leaves the TV term out: the same
    render loss, and an update that differs from a TV step's only through TV."""

    out = {tv: _one_step(scene, 5, tv_weight=tv) for tv in (0.0, 0.5)}
    assert out[0.0][1] == pytest.approx(out[0.5][1])  # the reported loss is the render's
    assert np.isfinite(out[0.0][0]).all()
    # TV acts on the density only: the colour channels' updates agree, the density's do not
    np.testing.assert_allclose(out[0.0][0][:, 1:], out[0.5][0][:, 1:], rtol=1e-5, atol=1e-6)
    assert not np.allclose(out[0.0][0][:, 0], out[0.5][0][:, 0])


def test_the_opacity_entropy_sharpens_the_density_only(scene: SceneDataset) -> None:
    """``opacity_entropy_weight`` adds the samples' mean opacity entropy: the reported loss
    stays the render's, colour updates are unchanged, and a sample half opaque is pushed
    off 0.5 (its density's update differs)."""

    out = {w: _one_step(scene, 6, tv_weight=0.0, entropy_weight=w) for w in (0.0, 0.5)}
    assert out[0.0][1] == pytest.approx(out[0.5][1])
    np.testing.assert_allclose(out[0.0][0][:, 1:], out[0.5][0][:, 1:], rtol=1e-5, atol=1e-6)
    assert not np.allclose(out[0.0][0][:, 0], out[0.5][0][:, 0])


def test_a_negative_opacity_entropy_weight_is_rejected() -> None:
    from nerfhub.offline.train.field import FieldConfig

    with pytest.raises(InputError, match="opacity_entropy_weight"):
        FieldConfig(opacity_entropy_weight=-1.0).validate()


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


def test_composite_reports_each_rays_accumulated_opacity() -> None:
    sd = np.array([0.5, 1.0, 0.2, 0.0, 2.0], np.float32)
    rgb = np.full((5, 3), 0.25, np.float32)
    ray = np.array([0, 0, 0, 1, 2], np.int32)
    start = np.array([1, 0, 0, 1, 1], np.float32)
    out, acc = composite(sd, rgb, ray, start, 3, with_opacity=True)
    expected = 1.0 - np.exp(-np.array([1.7, 0.0, 2.0]))
    np.testing.assert_allclose(np.asarray(acc), expected, rtol=1e-5)
    np.testing.assert_allclose(
        np.asarray(out), (0.25 * expected + 1 - expected)[:, None].repeat(3, 1), rtol=1e-5
    )


def test_the_mask_loss_trains_the_density_only(scene: SceneDataset) -> None:
    """``mask_weight`` adds the rays' squared opacity error against the masks: the reported
    loss stays the render's, colour updates are unchanged, the density's differ; without
    masks in the batch a zero weight is the plain step."""

    out = {w: _one_step(scene, 7, masks=True, tv_weight=0.0, mask_weight=w) for w in (0.0, 0.5)}
    assert out[0.0][1] == pytest.approx(out[0.5][1])
    np.testing.assert_allclose(out[0.0][0][:, 1:], out[0.5][0][:, 1:], rtol=1e-5, atol=1e-6)
    assert not np.allclose(out[0.0][0][:, 0], out[0.5][0][:, 0])
    plain = _one_step(scene, 7, tv_weight=0.0)
    np.testing.assert_allclose(plain[0], out[0.0][0], rtol=1e-6, atol=1e-7)


def test_the_mask_loss_brings_the_opacity_to_the_masks(scene: SceneDataset) -> None:
    """Steps with the mask loss end nearer the masks' opacity than steps without."""
    import jax
    import jax.numpy as jnp
    import optax

    from nerfhub.offline.train.field import _make_step, _trilinear

    cams, images, alphas = inputs(scene)
    space, res, shift = SceneSpace.box(), 12, -2.0
    rays = RaySet.build(space, cams, images, alphas)
    occ = visual_hull(space, res, cams, alphas, dilate=1)
    rng = np.random.default_rng(8)
    batch = pack_samples(rays, rng.integers(0, len(rays), 512), occ, space, 3.0 / (res - 1), rng)
    kept = batch["ray_mask"] > 0
    start = jnp.asarray(rng.normal(size=(res**3, 4)).astype(np.float32))
    err = {}
    for w in (0.0, 1.0):
        vals = start
        state = optax.scale_by_adam().init(vals)
        step = _make_step(res, shift, 0.0, mask_weight=w)
        for _ in range(40):
            vals, state, _ = step(vals, state, batch, {}, np.float32(0.1))
        raw = _trilinear(vals, batch["pts"], res)
        sd = jax.nn.softplus(raw[:, 0] + shift) * batch["delta"]
        n = batch["target"].shape[0]
        _, acc = composite(sd, raw[:, 1:], batch["ray"], batch["start"], n, with_opacity=True)
        err[w] = float(np.abs(np.asarray(acc) - batch["alpha"])[kept].mean())
    # (0.147 -> 0.120: a 12³ grid cannot draw the masks' edges, whatever the weight)
    assert err[1.0] < 0.9 * err[0.0], err


def test_a_negative_mask_weight_is_rejected() -> None:
    from nerfhub.offline.train.field import FieldConfig

    with pytest.raises(InputError, match="mask_weight"):
        FieldConfig(mask_weight=-0.1).validate()


def _ball_field(space: SceneSpace, res: int, radius: float, rgb: tuple[float, float, float]) -> Any:
    from nerfhub.offline.train.field import FieldResult

    u = np.linspace(0.0, 1.0, res)
    p = space.from_unit(np.stack(np.meshgrid(u, u, u, indexing="ij"), -1))
    inside = np.linalg.norm(p, axis=-1) < radius
    density = np.where(inside, 500.0, 0.0).astype(np.float32)
    color = np.broadcast_to(np.asarray(rgb, np.float32), (res, res, res, 3)).copy()
    return FieldResult(density, color, space)


def test_the_field_renders_its_views_as_trained() -> None:
    from nerfhub.offline.train.field import render_views

    space = SceneSpace.box(1.0)
    ball = _ball_field(space, 24, 0.5, (0.9, 0.1, 0.1))
    eye = np.array([0.0, -3.0, 0.0])
    c = Camera(40, 30, 40.0, 40.0, 20.0, 15.0, look_at(eye, np.zeros(3)))
    seen: list[tuple[int, int]] = []
    (img,) = render_views(  # several batches, the last one short
        ball, [c], batch=256, progress=lambda i, n, info: seen.append((i, n))
    )
    assert seen == [(1, 1)]
    assert img.shape == (30, 40, 3)
    np.testing.assert_allclose(img[15, 20], (0.9, 0.1, 0.1), atol=0.02)  # the ball, opaque
    np.testing.assert_array_equal(img[0, 0], (1.0, 1.0, 1.0))  # no occupied cell: white
    np.testing.assert_array_equal(img[29, 39], (1.0, 1.0, 1.0))
    # the ball's silhouette: radius 0.5 at distance 3 subtends ~6.8 px of 40 px focal
    red = (img[..., 1] < 0.5).sum()
    assert np.pi * 6.0**2 < red < np.pi * 7.6**2
    (coarse,) = render_views(ball, [c], step_voxels=1.0)
    np.testing.assert_allclose(coarse[15, 20], img[15, 20], atol=0.02)
    empty = _ball_field(space, 8, 0.0, (0.0, 0.0, 0.0))
    (white,) = render_views(empty, [c])
    np.testing.assert_array_equal(white, 1.0)
    with pytest.raises(InputError, match="step_voxels"):
        render_views(ball, [c], step_voxels=0.0)
