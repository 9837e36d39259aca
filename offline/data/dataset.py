"""The one typed scene object every dataset layout loads into.

Images are float32 in [0, 1], composited over a white background, with the alpha kept
beside them (all ones for photographs). Cameras follow ``offline/data/camera.py``'s convention
(OpenGL axes, camera-to-world, pixel centres at +0.5). ``load_dataset`` detects the layout
(Blender / NeRF-synthetic or LLFF) and dispatches to the layout's own module.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from nerfhub.errors import InputError
from nerfhub.offline.data.camera import Camera

SceneType = Literal["synthetic", "forward"]
DatasetFormat = Literal["blender", "llff"]
SPLITS: tuple[str, ...] = ("train", "val", "test")


class DatasetError(InputError):
    """A dataset folder is missing something or holds something malformed.

    The message always names the file (or folder) and the problem.
    """

    def __init__(self, path: Path | str, problem: str) -> None:
        super().__init__(f"{path}: {problem}")
        self.path = Path(path)
        self.problem = problem


@dataclass(frozen=True)
class Frame:
    """One view: where its image lives (relative to the dataset root) and its camera."""

    split: str
    index: int
    image_name: str  # posix path relative to the dataset root, e.g. "test/r_0.png"
    camera: Camera

    def to_json(self) -> dict[str, Any]:
        return {
            "split": self.split,
            "index": self.index,
            "image": self.image_name,
            "camera": self.camera.to_json(),
        }

    @classmethod
    def from_json(cls, obj: Mapping[str, Any]) -> Frame:
        try:
            return cls(
                split=str(obj["split"]),
                index=int(obj["index"]),
                image_name=str(obj["image"]),
                camera=Camera.from_json(obj["camera"]),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"malformed frame record: {exc}") from exc


@dataclass(frozen=True)
class Split:
    """The frames of one split and, when loaded, their pixels.

    ``images``: float32 (N, H, W, 3) composited on white; ``alpha``: float32 (N, H, W).
    Both are ``None`` when the dataset was opened without decoding images.
    """

    name: str
    frames: tuple[Frame, ...]
    images: NDArray[np.float32] | None = field(default=None, repr=False)
    alpha: NDArray[np.float32] | None = field(default=None, repr=False)

    def __len__(self) -> int:
        return len(self.frames)


@dataclass(frozen=True)
class SceneDataset:
    """A multi-view scene: splits of posed images plus what the layout says about bounds."""

    root: Path
    format: DatasetFormat
    scene_type: SceneType
    splits: Mapping[str, Split]
    near: float
    far: float
    #: Extra integer downscale applied by the loader (area averaging), 1 = none.
    downscale: int = 1
    #: Layout-specific facts for ``nerfhub data info`` (image folders, source size, ...).
    extras: Mapping[str, Any] = field(default_factory=dict)

    @property
    def width(self) -> int:
        return self._first_camera().width

    @property
    def height(self) -> int:
        return self._first_camera().height

    @property
    def focal(self) -> float:
        return self._first_camera().fx

    def frames(self, split: str | None = None) -> tuple[Frame, ...]:
        """All frames of one split, or of every split in SPLITS order."""
        if split is not None:
            return self.split(split).frames
        return tuple(f for name in SPLITS if name in self.splits for f in self.splits[name].frames)

    def split(self, name: str) -> Split:
        if name not in self.splits:
            known = ", ".join(self.splits) or "none"
            raise InputError(f"{self.root}: no split named {name!r} (this dataset has: {known})")
        return self.splits[name]

    def _first_camera(self) -> Camera:
        for name in SPLITS:
            if name in self.splits and self.splits[name].frames:
                return self.splits[name].frames[0].camera
        raise DatasetError(self.root, "dataset holds no frames")


def detect_format(root: Path) -> DatasetFormat:
    """Which layout a folder holds, or a ``DatasetError`` saying what is missing."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(root, "not a folder (expected a Blender or LLFF dataset folder)")
    if any((root / f"transforms_{s}.json").exists() for s in SPLITS):
        return "blender"
    if (root / "poses_bounds.npy").exists():
        return "llff"
    raise DatasetError(
        root,
        "no poses file: expected transforms_{train,val,test}.json (Blender layout) "
        "or poses_bounds.npy (LLFF layout)",
    )
