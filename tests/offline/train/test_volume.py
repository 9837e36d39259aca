"""The field's differentiable part: compositing and the Adam step's regularisers."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from nerfhub.offline.data.dataset import SceneDataset
from nerfhub.offline.train.hull import visual_hull
from nerfhub.offline.train.rays import RaySet, pack_samples
from nerfhub.offline.train.space import SceneSpace
from nerfhub.offline.train.volume import composite, make_step, trilinear
from tests.offline.train.field_fixtures import inputs, load_small_scene


@pytest.fixture(scope="module")
def scene(tmp_path_factory: pytest.TempPathFactory) -> SceneDataset:
    return load_small_scene(tmp_path_factory)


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


def _one_step(
    scene: SceneDataset, seed: int, masks: bool = False, **step: Any
) -> tuple[np.ndarray, float]:
    """One ``make_step(12, -2.0, **step)`` from a random 12-node grid on a batch of the
    scene's rays (carrying the masks' alpha with ``masks``): the updated grid and the
    reported loss."""
    import jax.numpy as jnp
    import optax

    cams, images, alphas = inputs(scene)
    space, res = SceneSpace.box(), 12
    rays = RaySet.build(space, cams, images, alphas if masks else None)
    occ = visual_hull(space, res, cams, alphas, dilate=1)
    rng = np.random.default_rng(seed)
    batch = pack_samples(rays, rng.integers(0, len(rays), 256), occ, space, 3.0 / (res - 1), rng)
    vals = jnp.asarray(rng.normal(size=(res**3, 4)).astype(np.float32))
    state = optax.scale_by_adam().init(vals)
    new, _, mse = make_step(res, -2.0, **step)(vals, state, batch, {}, np.float32(0.1))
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
        step = make_step(res, shift, 0.0, mask_weight=w)
        for _ in range(40):
            vals, state, _ = step(vals, state, batch, {}, np.float32(0.1))
        raw = trilinear(vals, batch["pts"], res)
        sd = jax.nn.softplus(raw[:, 0] + shift) * batch["delta"]
        n = batch["target"].shape[0]
        _, acc = composite(sd, raw[:, 1:], batch["ray"], batch["start"], n, with_opacity=True)
        err[w] = float(np.abs(np.asarray(acc) - batch["alpha"])[kept].mean())
    # a modest gain: a 12³ grid cannot draw the masks' edges, whatever the weight
    assert err[1.0] < 0.9 * err[0.0], err
