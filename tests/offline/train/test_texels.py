"""Constrained progressive training of texels + slimmable MLP through the fixed raster."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from nerfhub.errors import InputError
from nerfhub.offline.render.pixels import PixelSet, pixel_psnr, render_pixels
from nerfhub.offline.scene.mlp import MLPWeights, reorder_hidden, weights_as_dict
from nerfhub.offline.train.checkpoint import Checkpointer, TrainingDiverged
from nerfhub.offline.train.texel_schedule import TexelTrainConfig, sample_step
from nerfhub.offline.train.texels import TexelTrainResult, train_texels
from tests.offline.render.test_pixels import ToyScene, toy_scene

BATCH = 256
CONFIG = TexelTrainConfig(
    steps_widest=200, steps_per_width=100, steps_final=100, batch=BATCH, log_every=50
)


@pytest.fixture(scope="module")
def scene() -> ToyScene:
    return toy_scene()


@pytest.fixture(scope="module")
def pixels(scene: ToyScene) -> PixelSet:
    return scene.pixels()


@pytest.fixture(scope="module")
def trained(scene: ToyScene, pixels: PixelSet) -> TexelTrainResult:
    return train_texels(pixels, scene.n_texels, None, CONFIG)


def _psnr(pixels: PixelSet, features: np.ndarray, mlp: MLPWeights) -> float:
    return pixel_psnr(render_pixels(pixels, features, mlp), pixels.target)


def test_training_lowers_the_loss_and_reaches_the_known_target(
    pixels: PixelSet, trained: TexelTrainResult
) -> None:
    widest = [h for h in trained.history if h["width"] == 64]
    assert widest[-1]["loss"] < 0.1 * widest[0]["loss"]
    assert _psnr(pixels, trained.features, trained.master) > 32.0
    assert trained.features.shape == (64, 8)
    assert trained.features.min() >= 0.0
    assert trained.features.max() <= 1.0
    assert trained.widths == (16, 32, 48, 64)


def test_every_width_renders_well_and_the_widest_beats_the_narrowest(
    pixels: PixelSet, trained: TexelTrainResult
) -> None:
    quality = {w: _psnr(pixels, trained.features, trained.master.sliced(w)) for w in CONFIG.widths}
    assert min(quality.values()) > 25.0, quality
    assert quality[64] >= quality[16], quality


def test_history_follows_the_schedule(trained: TexelTrainResult) -> None:
    for h in trained.history:
        phase = next(p for p in CONFIG.phases() if p.start < h["step"] <= p.stop)
        assert h["phase"] == phase.name
        assert h["width"] in phase.widths
        assert np.isfinite(h["loss"])
    assert {h["width"] for h in trained.history if h["phase"] == "join-16"} == {16, 32, 48, 64}
    assert {h["width"] for h in trained.history if h["step"] <= 200} == {64}


def test_baseline_trains_only_the_narrowest_width(scene: ToyScene, pixels: PixelSet) -> None:
    config = TexelTrainConfig(
        progressive=False, steps_widest=300, steps_final=100, batch=BATCH, log_every=50
    )
    result = train_texels(pixels, scene.n_texels, None, config)
    assert result.master.width == 16
    assert result.widths == (16,)
    assert {h["width"] for h in result.history} == {16}
    assert _psnr(pixels, result.features, result.master) > 30.0


def test_the_smoothness_prior_pulls_neighbours_together(scene: ToyScene, pixels: PixelSet) -> None:
    # the toy atlas is random, so its neighbours differ; the prior trades fit for smoothness
    side = int(np.sqrt(scene.n_texels))
    grid = np.arange(scene.n_texels).reshape(side, side)
    pairs = np.concatenate(
        [
            np.stack([grid[:, :-1].ravel(), grid[:, 1:].ravel()], 1),
            np.stack([grid[:-1].ravel(), grid[1:].ravel()], 1),
        ]
    )
    config = TexelTrainConfig(
        progressive=False, steps_widest=300, steps_final=0, batch=BATCH, log_every=50
    )

    def roughness(weight: float) -> float:
        cfg = dataclasses.replace(config, smooth_weight=weight)
        f = train_texels(pixels, scene.n_texels, None, cfg, neighbours=pairs).features
        return float(np.mean((f[pairs[:, 0]] - f[pairs[:, 1]]) ** 2))

    assert roughness(30.0) < 0.5 * roughness(0.0)


class _CrashError(Exception):
    pass


@pytest.mark.parametrize("crash_at", [100, 150])
def test_resume_from_a_checkpoint_gives_bit_identical_params(
    scene: ToyScene, pixels: PixelSet, tmp_path: Path, crash_at: int
) -> None:
    # checkpoints every 50 steps; the reorder happens entering step 100, so crashing at
    # 100 resumes from step 50 and crashing at 150 resumes from the boundary itself
    config = TexelTrainConfig(
        steps_widest=100,
        steps_per_width=30,
        steps_final=40,
        batch=BATCH,
        log_every=25,
        checkpoint_every=50,
        seed=5,
    )
    straight = train_texels(pixels, scene.n_texels, None, config)

    def crash(done: int, total: int, info: dict[str, Any]) -> None:
        if done == crash_at:
            raise _CrashError

    ckpt = Checkpointer(tmp_path, "texels")
    with pytest.raises(_CrashError):
        train_texels(pixels, scene.n_texels, None, config, progress=crash, checkpointer=ckpt)
    saved = ckpt.load()
    assert saved is not None
    assert saved[0] == crash_at - 50
    resumed = train_texels(pixels, scene.n_texels, None, config, checkpointer=ckpt)
    np.testing.assert_array_equal(resumed.logits, straight.logits)
    for k, v in weights_as_dict(straight.master).items():
        np.testing.assert_array_equal(getattr(resumed.master, k), v)
    assert resumed.history == straight.history
    # the final state is saved: running again returns it without training
    again = train_texels(pixels, scene.n_texels, None, config, checkpointer=ckpt)
    np.testing.assert_array_equal(again.logits, straight.logits)


def test_checkpoint_of_another_configuration_is_refused(
    scene: ToyScene, pixels: PixelSet, tmp_path: Path
) -> None:
    config = TexelTrainConfig(
        steps_widest=20, steps_per_width=0, steps_final=0, batch=BATCH, log_every=10
    )
    ckpt = Checkpointer(tmp_path, "texels")
    train_texels(pixels, scene.n_texels, None, config, checkpointer=ckpt)
    with pytest.raises(InputError, match="another configuration"):
        train_texels(
            pixels,
            scene.n_texels,
            None,
            dataclasses.replace(config, lr_mlp=1e-2),
            checkpointer=ckpt,
        )


def test_nan_loss_raises_naming_the_step_and_keeps_the_last_checkpoint(
    scene: ToyScene, pixels: PixelSet, tmp_path: Path
) -> None:
    batch, every = 8, 10
    config = TexelTrainConfig(
        steps_widest=200,
        steps_per_width=0,
        steps_final=0,
        batch=batch,
        log_every=every,
        checkpoint_every=every,
    )
    # poison one pixel whose first draw comes after a few checkpoints
    first: dict[int, int] = {}
    for step in range(200):
        for i in sample_step(config.seed, step, pixels.n_pixels, batch, 1)[1]:
            first.setdefault(int(i), step)
    victim, bad_step = next((i, s) for i, s in first.items() if 25 <= s < 150)
    target = pixels.target.copy()
    target[victim] = np.nan
    poisoned = dataclasses.replace(pixels, target=target)
    ckpt = Checkpointer(tmp_path, "texels")
    with pytest.raises(TrainingDiverged, match=f"step {bad_step}\\b") as info:
        train_texels(poisoned, scene.n_texels, None, config, checkpointer=ckpt)
    assert info.value.step == bad_step
    saved = ckpt.load()
    assert saved is not None
    step, state, _ = saved
    assert step == (bad_step // every) * every
    assert np.all(np.isfinite(state["logits"]))


def test_absurd_learning_rate_diverges_with_a_typed_error(
    scene: ToyScene, pixels: PixelSet
) -> None:
    config = TexelTrainConfig(
        steps_widest=50,
        steps_per_width=0,
        steps_final=0,
        batch=BATCH,
        log_every=10,
        lr_mlp=1e30,
        lr_features=1e30,
    )
    with pytest.raises(TrainingDiverged, match="diverged at step"):
        train_texels(pixels, scene.n_texels, None, config)


def test_zero_steps_gives_the_initial_state_in_importance_order(
    scene: ToyScene, pixels: PixelSet
) -> None:
    config = TexelTrainConfig(steps_widest=0, steps_per_width=0, steps_final=0, seed=3)
    init = np.random.default_rng(0).standard_normal((scene.n_texels, 8)).astype(np.float32)
    kept = init.copy()
    result = train_texels(pixels, scene.n_texels, init, config)
    np.testing.assert_array_equal(init, kept)
    np.testing.assert_array_equal(result.logits, init)
    np.testing.assert_allclose(result.features, 1 / (1 + np.exp(-init)), rtol=1e-6)
    expected = reorder_hidden(MLPWeights.random(64, seed=3))
    for k, v in weights_as_dict(expected).items():
        np.testing.assert_array_equal(getattr(result.master, k), v)
    assert result.history == []


def test_bad_inputs_raise_typed_errors(scene: ToyScene, pixels: PixelSet) -> None:
    with pytest.raises(InputError, match="init_logits"):
        train_texels(pixels, scene.n_texels, np.zeros((3, 8)), CONFIG)
    with pytest.raises(InputError, match="atlas has"):
        train_texels(pixels, 10, None, CONFIG)
    with pytest.raises(InputError, match="empty"):
        train_texels(pixels.subset(slice(0, 0)), scene.n_texels, None, CONFIG)
