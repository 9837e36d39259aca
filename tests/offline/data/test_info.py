"""offline/data/info.py: the dataset summary and its text table."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from nerfhub.offline.data.blender import load_blender
from nerfhub.offline.data.camera import Camera
from nerfhub.offline.data.dataset import Frame, SceneDataset, Split
from nerfhub.offline.data.info import describe, format_info
from nerfhub.offline.data.load import load_dataset


def test_describe_blender(make_blender) -> None:
    fx = make_blender(frames=3)
    ds = load_blender(fx.root, load_images=False)
    info = describe(ds)
    json.dumps(info)  # serialisable as is
    assert info["path"] == str(fx.root)
    assert info["format"] == "blender"
    assert info["scene_type"] == "synthetic"
    assert info["splits"] == {"train": 3, "val": 3, "test": 3}
    assert info["frames"] == 9
    assert info["resolution"] == [8, 6]
    assert info["focal_px"] == pytest.approx(0.5 * 8 / math.tan(0.5 * fx.angle))
    assert (info["near"], info["far"], info["downscale"]) == (2.0, 6.0, 1)
    assert info["source_size"] == [8, 6]
    centres = np.stack([p[:3, 3] for poses in fx.poses.values() for p in poses])
    np.testing.assert_allclose(info["camera_center_bbox"]["min"], centres.min(axis=0))
    np.testing.assert_allclose(info["camera_center_bbox"]["max"], centres.max(axis=0))
    assert info["mean_camera_distance"] == pytest.approx(np.linalg.norm(centres, axis=1).mean())


def test_describe_llff_extras(make_llff) -> None:
    fx = make_llff()
    info = describe(load_dataset(fx.root, load_images=False))
    json.dumps(info)
    assert info["splits"] == {"train": 8, "test": 2}
    assert info["image_folders"] == {"images_2": [8, 6], "images_4": [4, 3]}
    assert info["factor"] == 2
    assert info["scene_type"] == "forward"


def test_describe_extras_do_not_override(tmp_path: Path) -> None:
    cam = Camera(4, 3, 5.0, 5.0, 2.0, 1.5, np.eye(4))
    ds = SceneDataset(
        root=tmp_path,
        format="blender",
        scene_type="synthetic",
        splits={"train": Split("train", (Frame("train", 0, "a.png", cam),))},
        near=1.0,
        far=2.0,
        extras={"near": 99, "note": np.float32(0.5), "sizes": (np.int64(3), 4)},
    )
    info = describe(ds)
    assert info["near"] == 1.0
    assert info["extra_near"] == 99
    assert info["note"] == 0.5
    assert info["sizes"] == [3, 4]
    assert info["mean_camera_distance"] == 0.0
    json.dumps(info)


def test_describe_empty_dataset(tmp_path: Path) -> None:
    ds = SceneDataset(tmp_path, "llff", "forward", {"test": Split("test", ())}, 1.0, 2.0)
    info = describe(ds)
    assert info["frames"] == 0
    assert "resolution" not in info
    assert "test" in format_info(info)


def test_format_info_aligned(make_blender) -> None:
    fx = make_blender()
    text = format_info(describe(load_blender(fx.root, load_images=False)))
    lines = text.splitlines()
    assert lines[0].startswith("path ")
    assert lines[0].endswith(str(fx.root))
    assert "resolution" in text
    assert "8 x 6" in text
    assert "  train" in text  # nested split rows are indented
    # every value starts in the same column
    matches = [re.match(r"^\s*\S+\s+(\S)", line) for line in lines]
    starts = {m.start(1) for m in matches if m}
    assert len(starts) == 1
    assert all(line == line.rstrip() for line in lines)


def test_format_info_values() -> None:
    text = format_info({"a": 1.23456789, "flag": True, "none": None, "v": [0.5, 2.0], "d": {}})
    assert text.splitlines() == [
        "a     1.23457",
        "flag  true",
        "none  -",
        "v     [0.5, 2]",
        "d     {}",
    ]
    assert format_info({}) == ""
