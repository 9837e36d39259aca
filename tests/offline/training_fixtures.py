"""A very small built-in scene and training settings for the training tests."""

from __future__ import annotations

from dataclasses import fields, replace
from pathlib import Path

import pytest

from nerfhub.offline.data.builtin import write_builtin_scene
from nerfhub.offline.data.builtin_scene import BuiltinSceneConfig
from nerfhub.offline.train.presets import TrainConfig, preset

SMALL_SCENE = BuiltinSceneConfig(size=40, n_train=10, n_val=1, n_test=8, supersample=2)


def small_scene(root: Path) -> Path:
    return write_builtin_scene(root / "builtin", SMALL_SCENE)


def small_config() -> TrainConfig:
    """The tiny preset cut down to seconds: enough to learn, small enough for CI, with 2×2
    texel patches (the tiny scene's own pixels would ask for one texel per triangle), so
    every test of a trained scene covers patches."""
    base = preset("tiny")
    return replace(
        base,
        patch=2,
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


def small_overrides() -> list[str]:
    """The CLI arguments (``--set SECTION.FIELD=VALUE`` …) that turn the tiny preset into
    ``small_config()``."""
    base, small = preset("tiny"), small_config()
    out: list[str] = []
    for f in fields(small):
        if f.name not in ("field", "texels", "smf") and getattr(small, f.name) != getattr(
            base, f.name
        ):
            out += ["--set", f"{f.name}={getattr(small, f.name)}"]
    for section in ("field", "texels", "smf"):
        old, new = getattr(base, section), getattr(small, section)
        for f in fields(new):
            if getattr(new, f.name) != getattr(old, f.name):
                out += ["--set", f"{section}.{f.name}={getattr(new, f.name)}"]
    return out


def shared_small_training(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """``(data, train_dir)``: the small scene trained with ``small_config()`` once per test
    session, shared by the pytest-xdist workers (the first to ask trains it under a file
    lock, the others wait and reuse it). Four modules use exactly this, the reference
    build of tests/cli/commands/test_build.py among them (a training is ~15-80 s, the most
    under contention); copy ``train_dir`` before writing into it."""
    import fcntl
    import os

    from nerfhub.offline.train.pipeline import train_scene

    base = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        base = base.parent  # shared by the workers of this session
    root = base / "shared-small-training"
    data, out = root / "data" / "builtin", root / "train"
    with open(base / "shared-small-training.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not (root / "done").exists():
            small_scene(root / "data")
            train_scene(data, out, small_config(), log=lambda _: None)
            (root / "done").write_text("ok\n")
    return data, out


def copy_of_small_training(tmp_path_factory: pytest.TempPathFactory, dest: Path) -> Path:
    """``shared_small_training``'s train folder copied to ``dest``; returns the data dir."""
    import shutil

    data, out = shared_small_training(tmp_path_factory)
    shutil.copytree(out, dest)
    return data
