"""A very small built-in scene and training settings for the training tests."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from nerfhub.offline.builtin import BuiltinSceneConfig, write_builtin_scene
from nerfhub.offline.presets import TrainConfig, preset

SMALL_SCENE = BuiltinSceneConfig(size=40, n_train=10, n_val=1, n_test=8, supersample=2)


def small_scene(root: Path) -> Path:
    return write_builtin_scene(root / "builtin", SMALL_SCENE)


def small_config() -> TrainConfig:
    """The tiny preset cut down to seconds: enough to learn, small enough for CI."""
    base = preset("tiny")
    return replace(
        base,
        field=replace(
            base.field,
            coarse_resolution=24,
            resolution=40,
            coarse_steps=60,
            fine_steps=90,
            batch_rays=1024,
            checkpoint_every=40,
            occupancy_every=50,
        ),
        texels=replace(
            base.texels,
            steps_widest=150,
            steps_per_width=40,
            steps_final=60,
            batch=2048,
            checkpoint_every=50,
            log_every=25,
        ),
        smf=replace(base.smf, steps=40, batch=2048, checkpoint_every=80, log_every=20),
    )
