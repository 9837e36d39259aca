"""Pseudo views: cameras midway between the training cameras (offline/train/pseudo.py)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from nerfhub.errors import InputError
from nerfhub.offline.data.camera import Camera, look_at
from nerfhub.offline.train.pseudo import midway_cameras


def cam(eye: tuple[float, float, float], target: tuple[float, float, float] = (0, 0, 0)) -> Camera:
    return Camera(32, 24, 30.0, 30.0, 16.0, 12.0, look_at(np.array(eye), np.array(target)))


def test_a_midway_camera_sits_halfway_in_position_and_in_orientation() -> None:
    a, b = cam((0.0, -4.0, 1.0)), cam((2.0, -3.5, 1.0), (0.5, 0.0, 0.0))
    (m,) = midway_cameras([a, b], 5)
    np.testing.assert_allclose(m.origin, (a.origin + b.origin) / 2)
    r = m.c2w[:3, :3]
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    ra, rb, rm = (Rotation.from_matrix(c.c2w[:3, :3]) for c in (a, b, m))
    to_a, to_b = (rm.inv() * ra).magnitude(), (rm.inv() * rb).magnitude()
    assert to_a == pytest.approx(to_b)
    assert to_a > 0.05
    assert (m.width, m.height, m.fx, m.fy, m.cx, m.cy) == (32, 24, 30.0, 30.0, 16.0, 12.0)


def test_the_nearest_pairs_come_first_once_each() -> None:
    # a row of cameras 1, 1, 2 and 4 apart: the neighbours' pairs, shortest first
    xs = [0.0, 1.0, 2.0, 4.0, 8.0]
    cams = [cam((x, -5.0, 0.0), (x, 0.0, 0.0)) for x in xs]
    mids = midway_cameras(cams, 10, neighbours=1)
    assert [float(c.origin[0]) for c in mids] == [0.5, 1.5, 3.0, 6.0]
    assert [float(c.origin[0]) for c in midway_cameras(cams, 2, neighbours=1)] == [0.5, 1.5]
    again = midway_cameras(cams, 10, neighbours=1)
    assert all(np.array_equal(p.c2w, q.c2w) for p, q in zip(mids, again, strict=True))


def test_no_pseudo_views_without_a_pair_or_a_count() -> None:
    assert midway_cameras([cam((0.0, -4.0, 0.0))], 8) == []
    assert midway_cameras([cam((0.0, -4.0, 0.0)), cam((1.0, -4.0, 0.0))], 0) == []
    with pytest.raises(InputError, match="pseudo view count"):
        midway_cameras([cam((0.0, -4.0, 0.0))], -1)


def test_a_forward_scenes_pseudo_views_are_rendered_once_and_cached(
    make_llff: Any, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from dataclasses import replace

    from nerfhub.offline.data.load import load_dataset
    from nerfhub.offline.train import stages
    from nerfhub.offline.train.field import FieldResult
    from nerfhub.offline.train.presets import preset
    from nerfhub.offline.train.space import space_for

    ds = load_dataset(make_llff().root, splits=("train",), downscale=4)
    c = ds.split("train").frames[0].camera
    space = space_for(ds.scene_type, c.fx, c.fy, c.width, c.height)
    res = 12
    density = np.zeros((res, res, res), np.float32)
    density[:, :, res // 2 :] = 200.0  # a wall across the far half of the NDC box
    color = np.full((res, res, res, 3), (0.2, 0.6, 0.4), np.float32)
    field = FieldResult(density, color, space)
    config = replace(preset("tiny"), forward_pseudo_views=3)
    cams, images = stages.stage_pseudo(tmp_path, field, ds, config)
    assert len(cams) == len(images) == 3
    assert images[0].shape == (c.height, c.width, 3)
    np.testing.assert_allclose(images[0][c.height // 2, c.width // 2], (0.2, 0.6, 0.4), atol=0.02)
    assert (tmp_path / "pseudo.npz").exists()

    def no_render(*args: Any, **kwargs: Any) -> None:
        raise AssertionError("rendered again")

    monkeypatch.setattr(stages, "render_field_views", no_render)
    again, cached = stages.stage_pseudo(tmp_path, field, ds, config)
    assert len(again) == 3
    np.testing.assert_array_equal(cached[1], images[1])
    off = replace(config, forward_pseudo_views=0)
    assert stages.stage_pseudo(tmp_path, field, ds, off) == ([], [])
