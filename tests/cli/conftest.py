"""Helpers of the CLI tests: ``nerfhub(...)`` runs the console script in a subprocess, as a
user does; the small built-in scene and a representation of it are shared by the session."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from nerfhub.offline.data.load import load_dataset
from nerfhub.offline.scene.mlp import MLPWeights, SlimmableMLP
from nerfhub.offline.scene.representation import Representation
from tests.offline.scenes import quad, quadrant_atlas


def nerfhub(*args: str | Path, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    """``python -m nerfhub ARGS``, its output captured."""
    return subprocess.run(
        [sys.executable, "-m", "nerfhub", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=cwd,
        check=False,
    )


@pytest.fixture(scope="session")
def builtin_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The built-in scene at 24 px, 3 / 1 / 2 views, written by ``nerfhub data builtin``."""
    out = tmp_path_factory.mktemp("data") / "builtin"
    res = nerfhub(
        "data", "builtin", "--out", out, "--size", "24", "--train", "3", "--val", "1", "--test", "2"
    )
    assert res.returncode == 0, res.stderr
    return out


@pytest.fixture(scope="session")
def rep_dir(tmp_path_factory: pytest.TempPathFactory, builtin_dir: Path) -> Path:
    """A quad with a random two-width MLP, carrying ``builtin_dir``'s cameras."""
    ds = load_dataset(builtin_dir, load_images=False)
    rep = Representation(
        scene_type="synthetic",
        mesh=quad(half=0.6),
        atlas=quadrant_atlas(),
        mlp=SlimmableMLP(MLPWeights.random(32, seed=1), (16, 32)),
        frames=ds.frames(),
    )
    return rep.save(tmp_path_factory.mktemp("rep") / "rep")
