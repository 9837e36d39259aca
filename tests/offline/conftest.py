"""Tiny on-disk dataset fixtures (Blender and LLFF layouts) built in ``tmp_path``."""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from numpy.typing import NDArray
from PIL import Image

from nerfhub.offline.data.camera import look_at


def save_png(path: Path, pixels: NDArray[np.uint8]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(pixels).save(path, format="PNG")


@dataclass
class BlenderFixture:
    root: Path
    angle: float
    size: tuple[int, int]
    #: per split: the uint8 RGBA pixels of each frame, in frame order
    images: dict[str, list[NDArray[np.uint8]]] = field(default_factory=dict)
    #: per split: the 4×4 transform_matrix of each frame
    poses: dict[str, list[NDArray[np.float64]]] = field(default_factory=dict)

    def json_path(self, split: str) -> Path:
        return self.root / f"transforms_{split}.json"

    def read_json(self, split: str) -> dict:
        return json.loads(self.json_path(split).read_text())

    def write_json(self, split: str, meta: object) -> None:
        self.json_path(split).write_text(json.dumps(meta))


MakeBlender = Callable[..., BlenderFixture]


@pytest.fixture
def make_blender(tmp_path: Path) -> MakeBlender:
    """Factory: a Blender dataset of small random RGBA frames (default 8×6, 3 splits)."""
    counter = iter(range(1000))

    def make(
        *,
        splits: Sequence[str] = ("train", "val", "test"),
        frames: int = 2,
        size: tuple[int, int] = (8, 6),
        angle: float = 0.6911112070083618,
        with_extension: bool = False,
        seed: int = 0,
    ) -> BlenderFixture:
        root = tmp_path / f"blender{next(counter)}"
        root.mkdir()
        rng = np.random.default_rng(seed)
        fx = BlenderFixture(root=root, angle=angle, size=size)
        width, height = size
        for s_i, split in enumerate(splits):
            records = []
            fx.images[split], fx.poses[split] = [], []
            for i in range(frames):
                pixels = rng.integers(0, 256, size=(height, width, 4), dtype=np.uint8)
                save_png(root / split / f"r_{i}.png", pixels)
                theta = 2 * np.pi * (i + 0.37 * s_i) / frames
                eye = 4.0 * np.array([np.cos(theta), np.sin(theta), 0.5])
                c2w = look_at(eye, np.zeros(3))
                file_path = f"./{split}/r_{i}" + (".png" if with_extension else "")
                records.append({"file_path": file_path, "transform_matrix": c2w.tolist()})
                fx.images[split].append(pixels)
                fx.poses[split].append(c2w)
            fx.write_json(split, {"camera_angle_x": angle, "frames": records})
        return fx

    return make


@dataclass
class LLFFFixture:
    root: Path
    #: the (N, 17) array written to poses_bounds.npy
    poses_bounds: NDArray[np.float64]
    #: the OpenGL-axis camera-to-world poses the LLFF ones were made from, (N, 4, 4)
    c2w_gl: NDArray[np.float64]
    #: per folder name: the uint8 RGB pixels of each image, in file order
    images: dict[str, list[NDArray[np.uint8]]]
    full_size: tuple[int, int]
    focal: float

    def folder_images(self, folder: str) -> list[Path]:
        return sorted((self.root / folder).glob("*.png"))


MakeLLFF = Callable[..., LLFFFixture]


def gl_to_llff(c2w: NDArray[np.float64]) -> NDArray[np.float64]:
    """OpenGL ``[right, up, back, t]`` columns to LLFF ``[down, right, back, t]`` (3×4)."""
    return np.stack([-c2w[:3, 1], c2w[:3, 0], c2w[:3, 2], c2w[:3, 3]], axis=1)


@pytest.fixture
def make_llff(tmp_path: Path) -> MakeLLFF:
    """Factory: an LLFF dataset of 10 photos (full 16×12) in images_2/ and images_4/."""
    counter = iter(range(1000))

    def make(
        *,
        n: int = 10,
        full_size: tuple[int, int] = (16, 12),
        focal: float = 20.0,
        factors: Sequence[int] = (2, 4),
        seed: int = 1,
    ) -> LLFFFixture:
        root = tmp_path / f"llff{next(counter)}"
        root.mkdir()
        rng = np.random.default_rng(seed)
        w_full, h_full = full_size
        rows, gl = [], []
        for i in range(n):
            eye = np.array([0.3 * np.cos(i), 0.2 * np.sin(i), 5.0 + 0.1 * i])
            target = np.array([0.05 * i, 0.0, -10.0])
            c2w = look_at(eye, target, up=np.array([0.0, 1.0, 0.0]))
            gl.append(c2w)
            pose = np.concatenate([gl_to_llff(c2w), [[h_full], [w_full], [focal]]], axis=1)
            bounds = [2.0 + 0.1 * i, 20.0 + i]
            rows.append(np.concatenate([pose.reshape(-1), bounds]))
        poses_bounds = np.asarray(rows, dtype=np.float64)
        np.save(root / "poses_bounds.npy", poses_bounds)
        images: dict[str, list[NDArray[np.uint8]]] = {}
        for f in factors:
            name = "images" if f == 1 else f"images_{f}"
            images[name] = []
            for i in range(n):
                pixels = rng.integers(0, 256, size=(h_full // f, w_full // f, 3), dtype=np.uint8)
                save_png(root / name / f"image{i:03d}.png", pixels)
                images[name].append(pixels)
        return LLFFFixture(root, poses_bounds, np.asarray(gl), images, full_size, focal)

    return make


@pytest.fixture(name="save_png")
def save_png_fixture() -> Callable[[Path, NDArray[np.uint8]], None]:
    """``save_png(path, uint8 pixels)``: write a PNG with Pillow, making parent folders."""
    return save_png
