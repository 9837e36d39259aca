"""The built-in scene's cameras and configuration."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from nerfhub.errors import InputError
from nerfhub.offline.data.builtin_scene import CAMERA_ANGLE_X, BuiltinSceneConfig, builtin_cameras

# -- cameras ----------------------------------------------------------------------------


def test_cameras_on_upper_sphere_looking_at_origin() -> None:
    cfg = BuiltinSceneConfig()
    cams = builtin_cameras(cfg)
    assert {k: len(v) for k, v in cams.items()} == {"train": 40, "val": 8, "test": 8}
    eyes = {split: np.array([c.origin for c in cs]) for split, cs in cams.items()}
    for split, cs in cams.items():
        e = eyes[split]
        np.testing.assert_allclose(np.linalg.norm(e, axis=1), 4.0)
        elev = np.degrees(np.arcsin(e[:, 2] / 4.0))
        assert elev.min() >= 10.0 - 1e-9
        assert elev.max() <= 60.0 + 1e-9
        for c in cs:
            forward = -c.c2w[:3, 2]
            np.testing.assert_allclose(forward, -c.origin / 4.0, atol=1e-12)
            assert c.width == c.height == 100
            assert c.fx == pytest.approx(50.0 / math.tan(0.5 * CAMERA_ANGLE_X))
            assert (c.cx, c.cy) == (50.0, 50.0)
    all_eyes = np.concatenate(list(eyes.values()))
    gaps = np.linalg.norm(all_eyes[:, None] - all_eyes[None], axis=-1)
    assert gaps[~np.eye(len(all_eyes), dtype=bool)].min() > 0.1  # distinct, across splits too
    again = builtin_cameras(cfg)
    for split in cams:
        for a, b in zip(cams[split], again[split], strict=True):
            np.testing.assert_array_equal(a.c2w, b.c2w)


# -- configuration ----------------------------------------------------------------------


def test_default_config() -> None:
    cfg = BuiltinSceneConfig()
    assert (cfg.size, cfg.n_train, cfg.n_val, cfg.n_test, cfg.supersample, cfg.radius) == (
        100,
        40,
        8,
        8,
        3,
        4.0,
    )


@pytest.mark.parametrize(
    "kwargs",
    [
        {"size": 7},
        {"size": 2049},
        {"size": 16.0},
        {"size": True},
        {"n_train": 0},
        {"n_val": 1001},
        {"n_test": -1},
        {"supersample": 0},
        {"supersample": 9},
        {"radius": float("nan")},
        {"radius": 1.0},
        {"radius": "4"},
    ],
)
def test_config_validation(kwargs: dict[str, Any]) -> None:
    with pytest.raises(InputError):
        BuiltinSceneConfig(**kwargs)
