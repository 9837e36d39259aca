"""The small built-in scene as the grid field's tests load it (training split, images)."""

from __future__ import annotations

import pytest

from nerfhub.offline.data.dataset import SceneDataset
from nerfhub.offline.data.load import load_dataset
from tests.offline.training_fixtures import small_scene


def load_small_scene(tmp_path_factory: pytest.TempPathFactory) -> SceneDataset:
    """The small built-in scene's training split, written into a fresh temporary folder."""
    return load_dataset(small_scene(tmp_path_factory.mktemp("scene")), splits=("train",))


def inputs(ds: SceneDataset) -> tuple[list, list, list]:  # type: ignore[type-arg]
    """The training split's cameras, images and masks."""
    split = ds.split("train")
    assert split.images is not None
    assert split.alpha is not None
    return [f.camera for f in split.frames], list(split.images), list(split.alpha)
