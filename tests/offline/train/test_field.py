"""Stage 1: the grid field's training loop (phases, resume, divergence) and its settings."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from nerfhub.errors import InputError
from nerfhub.offline.data.camera import look_at
from nerfhub.offline.data.dataset import SceneDataset
from nerfhub.offline.train.checkpoint import Checkpointer, TrainingDiverged
from nerfhub.offline.train.field import FieldConfig, train_field
from nerfhub.offline.train.space import SceneSpace
from tests.offline.train.field_fixtures import inputs, load_small_scene
from tests.offline.training_fixtures import small_config


@pytest.fixture(scope="module")
def scene(tmp_path_factory: pytest.TempPathFactory) -> SceneDataset:
    return load_small_scene(tmp_path_factory)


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


def test_a_negative_opacity_entropy_weight_is_rejected() -> None:
    with pytest.raises(InputError, match="opacity_entropy_weight"):
        FieldConfig(opacity_entropy_weight=-1.0).validate()


def test_a_negative_mask_weight_is_rejected() -> None:
    with pytest.raises(InputError, match="mask_weight"):
        FieldConfig(mask_weight=-0.1).validate()
