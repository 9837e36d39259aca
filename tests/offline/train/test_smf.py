"""Selected MLP fine-tuning on truncated atlases (paper §3.1.2)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from nerfhub.errors import InputError
from nerfhub.offline.render.pixels import PixelSet
from nerfhub.offline.scene.atlas import FeatureAtlas, truncate_bits
from nerfhub.offline.scene.mlp import MLPWeights, SlimmableMLP, weights_as_dict
from nerfhub.offline.train.checkpoint import Checkpointer, TrainingDiverged
from nerfhub.offline.train.smf import SMFConfig, finetune_smf, smf_gains, truncated_features
from tests.offline.render.test_pixels import ToyScene, toy_scene

WIDTHS = (8, 16)  # the toy scene's true MLP has width 16: it is the master here
CONFIG = SMFConfig(max_bits=2, steps=60, lr=3e-3, batch=256, log_every=20)


@pytest.fixture(scope="module")
def scene() -> ToyScene:
    return toy_scene()


@pytest.fixture(scope="module")
def pixels(scene: ToyScene) -> PixelSet:
    return scene.pixels()


def _features(scene: ToyScene) -> np.ndarray:
    return scene.atlas.as_float().reshape(-1, 8)


def test_truncated_features_are_the_viewers_truncated_atlas(scene: ToyScene) -> None:
    rng = np.random.default_rng(0)
    f = rng.random((64, 8))
    f[:10, 0] = 0.01  # small feature 0: plain truncation would make these transparent
    alpha = scene.alpha_flat
    for bits in range(1, 9):
        ours = truncated_features(f, alpha, bits)
        atlas = FeatureAtlas.from_float(f.reshape(8, 8, 8), alpha.reshape(8, 8))
        expected = truncate_bits(atlas, bits).as_float().reshape(-1, 8)
        np.testing.assert_array_equal(ours, expected)
        assert np.all(ours[alpha, 0] > 0)
        assert np.all(ours[~alpha, 0] == 0)
    # values already on the byte grid are kept exactly
    np.testing.assert_array_equal(truncated_features(_features(scene), alpha, 8), _features(scene))


def test_smf_beats_the_plain_mlp_on_truncated_features(scene: ToyScene, pixels: PixelSet) -> None:
    feats = _features(scene)
    tuned = finetune_smf(pixels, feats, scene.mlp, WIDTHS, scene.alpha_flat, CONFIG)
    assert set(tuned) == {(w, d) for w in WIDTHS for d in (1, 2)}
    assert all(m.width == w for (w, _), m in tuned.items())
    gains = smf_gains(pixels, feats, scene.mlp, tuned, WIDTHS)
    for (w, d), (plain, fine) in gains.items():
        assert fine > plain, (w, d, plain, fine)
    assert gains[(16, 1)][1] > gains[(16, 1)][0] + 1.0
    # the result plugs into the slimmable model
    model = SlimmableMLP(scene.mlp, WIDTHS, tuned)
    assert model.for_variant(8, 1) is tuned[(8, 1)]


def test_zero_steps_returns_the_master_slices(scene: ToyScene, pixels: PixelSet) -> None:
    config = dataclasses.replace(CONFIG, steps=0)
    tuned = finetune_smf(pixels, _features(scene), scene.mlp, WIDTHS, scene.alpha_flat, config)
    for (w, _), mlp in tuned.items():
        for k, v in weights_as_dict(scene.mlp.sliced(w)).items():
            np.testing.assert_array_equal(getattr(mlp, k), v)


class _CrashError(Exception):
    pass


@pytest.mark.parametrize("crash_at", [40, 80])
def test_resume_gives_identical_mlps(
    scene: ToyScene, pixels: PixelSet, tmp_path: Path, crash_at: int
) -> None:
    # 4 jobs of 60 steps, checkpoints every 30 and at each job's end: crashing at 40
    # resumes mid-job 0 (from 30); at 80, mid-job 1 (from its end-of-job-0 save at 60)
    config = dataclasses.replace(CONFIG, checkpoint_every=30)
    feats, alpha = _features(scene), scene.alpha_flat
    straight = finetune_smf(pixels, feats, scene.mlp, WIDTHS, alpha, config)

    def crash(done: int, total: int, info: dict[str, Any]) -> None:
        if done == crash_at:
            raise _CrashError

    ckpt = Checkpointer(tmp_path, "smf")
    with pytest.raises(_CrashError):
        finetune_smf(pixels, feats, scene.mlp, WIDTHS, alpha, config, crash, ckpt)
    saved = ckpt.load()
    assert saved is not None
    assert saved[0] == {40: 30, 80: 60}[crash_at]
    resumed = finetune_smf(pixels, feats, scene.mlp, WIDTHS, alpha, config, checkpointer=ckpt)
    assert set(resumed) == set(straight)
    for key, mlp in straight.items():
        for k, v in weights_as_dict(mlp).items():
            np.testing.assert_array_equal(getattr(resumed[key], k), v)


def test_checkpoint_for_another_model_is_refused(
    scene: ToyScene, pixels: PixelSet, tmp_path: Path
) -> None:
    config = dataclasses.replace(CONFIG, steps=5, max_bits=1)
    ckpt = Checkpointer(tmp_path, "smf")
    feats, alpha = _features(scene), scene.alpha_flat
    finetune_smf(pixels, feats, scene.mlp, WIDTHS, alpha, config, checkpointer=ckpt)
    other = MLPWeights.random(16, seed=42)
    with pytest.raises(InputError, match="another configuration"):
        finetune_smf(pixels, feats, other, WIDTHS, alpha, config, checkpointer=ckpt)


def test_divergence_is_a_typed_error(scene: ToyScene, pixels: PixelSet) -> None:
    config = dataclasses.replace(CONFIG, lr=1e30, max_bits=1)
    with pytest.raises(TrainingDiverged, match="diverged at step"):
        finetune_smf(pixels, _features(scene), scene.mlp, WIDTHS, scene.alpha_flat, config)


def test_bad_inputs_raise_typed_errors(scene: ToyScene, pixels: PixelSet) -> None:
    feats, alpha = _features(scene), scene.alpha_flat
    with pytest.raises(InputError, match="max_bits"):
        SMFConfig(max_bits=9)
    with pytest.raises(InputError, match="widths"):
        finetune_smf(pixels, feats, scene.mlp, (16, 32), alpha, CONFIG)
    with pytest.raises(InputError, match="alpha"):
        finetune_smf(pixels, feats, scene.mlp, WIDTHS, alpha[:5], CONFIG)
    with pytest.raises(InputError, match="features"):
        finetune_smf(pixels, feats[:, :4], scene.mlp, WIDTHS, alpha, CONFIG)
