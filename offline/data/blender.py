"""The Blender / NeRF-synthetic layout: ``transforms_{train,val,test}.json`` + PNG frames.

Each ``transforms_<split>.json`` holds ``camera_angle_x`` (the horizontal field of view,
radians) and ``frames``, each ``{"file_path": "./train/r_0", "transform_matrix": 4×4}``.
``transform_matrix`` is already camera-to-world with OpenGL camera axes, our convention
(``offline/data/camera.py``), so it is used as is. ``file_path`` is relative to the dataset
folder and may omit the ``.png`` extension.

Intrinsics: ``fx = fy = 0.5 · W / tan(0.5 · camera_angle_x)``, principal point at the
image centre ``(W / 2, H / 2)``. Bounds: ``near = 2``, ``far = 6`` — the values the NeRF
paper and code use for these scenes (objects inside a radius-~1.5 sphere seen from
cameras ~4 units away). Images are composited on white, with alpha kept.
``Frame.index`` is the frame's position in its JSON's ``frames`` list and
``Frame.image_name`` the file's posix path under the root, with extension.

Only the files the frames point at are read (lego's test folder also holds depth and
normal maps, which are left alone).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np
from numpy.typing import NDArray

from nerfhub.errors import InputError
from nerfhub.offline.data.camera import Camera
from nerfhub.offline.data.dataset import SPLITS, DatasetError, Frame, SceneDataset, Split
from nerfhub.offline.data.downscale import check_factor, downscale_camera, downscaled_size
from nerfhub.offline.data.images import check_image_sizes, read_composited_stack, read_image_size

#: NeRF's near/far planes for the synthetic scenes.
BLENDER_NEAR = 2.0
BLENDER_FAR = 6.0


@dataclass(frozen=True)
class _FrameSpec:
    index: int
    image_path: Path
    image_name: str
    c2w: NDArray[np.float64]


@dataclass(frozen=True)
class _SplitSpec:
    name: str
    json_path: Path
    camera_angle_x: float
    frames: tuple[_FrameSpec, ...]


def transforms_path(root: Path, split: str) -> Path:
    return root / f"transforms_{split}.json"


def present_splits(root: Path | str) -> tuple[str, ...]:
    """The splits whose ``transforms_<split>.json`` exists, in SPLITS order."""
    return tuple(s for s in SPLITS if transforms_path(Path(root), s).is_file())


def _select_splits(root: Path, splits: tuple[str, ...] | None) -> tuple[str, ...]:
    present = present_splits(root)
    if not present:
        raise DatasetError(root, "no transforms_{train,val,test}.json found")
    if splits is None:
        return present
    if isinstance(splits, str):
        splits = (splits,)
    if not splits:
        raise DatasetError(root, "no splits requested (pass None for every split present)")
    for name in splits:
        if name not in SPLITS:
            raise DatasetError(
                root, f"unknown split {name!r} (Blender splits are: {', '.join(SPLITS)})"
            )
        if name not in present:
            raise DatasetError(
                transforms_path(root, name),
                f"split {name!r} was asked for but its file is missing "
                f"(present: {', '.join(present)})",
            )
    return tuple(s for s in SPLITS if s in splits)


def _read_json(path: Path) -> Any:
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise DatasetError(path, f"not UTF-8 text: {exc}") from exc
    except OSError as exc:
        raise DatasetError(path, f"cannot read file: {exc.strerror or exc}") from exc
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise DatasetError(path, f"malformed JSON: {exc}") from exc


def _camera_angle(path: Path, meta: dict[str, Any]) -> float:
    if "camera_angle_x" not in meta:
        raise DatasetError(path, "missing key 'camera_angle_x'")
    value = meta["camera_angle_x"]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise DatasetError(path, f"'camera_angle_x' must be a number, got {value!r}")
    angle = float(value)
    if not (math.isfinite(angle) and 0.0 < angle < math.pi):
        raise DatasetError(
            path, f"'camera_angle_x' must be a field of view in (0, pi) radians, got {value!r}"
        )
    return angle


def parse_pose(path: Path, where: str, value: Any) -> NDArray[np.float64]:
    """A frame's ``transform_matrix`` as a finite 4×4 rigid-looking matrix."""
    try:
        pose = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise DatasetError(path, f"{where}: 'transform_matrix' is not a numeric matrix") from exc
    if pose.shape != (4, 4):
        raise DatasetError(path, f"{where}: 'transform_matrix' must be 4x4, got shape {pose.shape}")
    if not np.all(np.isfinite(pose)):
        raise DatasetError(path, f"{where}: 'transform_matrix' contains NaN or infinite values")
    if not np.allclose(pose[3], [0.0, 0.0, 0.0, 1.0], atol=1e-6):
        raise DatasetError(
            path, f"{where}: 'transform_matrix' last row must be [0, 0, 0, 1], got {pose[3]}"
        )
    return pose


def resolve_image(root: Path, json_path: Path, where: str, file_path: Any) -> tuple[Path, str]:
    """The image file a frame's ``file_path`` names, and its posix name under ``root``."""
    if not isinstance(file_path, str) or not file_path.strip():
        raise DatasetError(json_path, f"{where}: 'file_path' must be a non-empty string")
    rel = os.path.normpath(file_path.replace("\\", "/"))
    if os.path.isabs(rel) or rel == ".." or rel.startswith(".." + os.sep):
        raise DatasetError(
            json_path, f"{where}: 'file_path' {file_path!r} points outside the dataset folder"
        )
    base = root / rel
    candidates = [base] if base.name.lower().endswith(".png") else [base, Path(f"{base}.png")]
    for candidate in candidates:
        if candidate.is_file():
            name = PurePosixPath(*candidate.relative_to(root).parts).as_posix()
            return candidate, name
    tried = " or ".join(str(c) for c in candidates)
    raise DatasetError(
        candidates[-1],
        f"image not found ({json_path.name} {where} has file_path {file_path!r}; tried {tried})",
    )


def _parse_split(root: Path, split: str) -> _SplitSpec:
    path = transforms_path(root, split)
    meta = _read_json(path)
    if not isinstance(meta, dict):
        raise DatasetError(path, f"expected a JSON object, got {type(meta).__name__}")
    angle = _camera_angle(path, meta)
    if "frames" not in meta:
        raise DatasetError(path, "missing key 'frames'")
    raw_frames = meta["frames"]
    if not isinstance(raw_frames, list):
        raise DatasetError(path, f"'frames' must be a list, got {type(raw_frames).__name__}")
    if not raw_frames:
        raise DatasetError(path, "'frames' is empty")
    frames = []
    for i, raw in enumerate(raw_frames):
        where = f"frame {i}"
        if not isinstance(raw, dict):
            raise DatasetError(path, f"{where}: expected an object, got {type(raw).__name__}")
        for key in ("file_path", "transform_matrix"):
            if key not in raw:
                raise DatasetError(path, f"{where}: missing key {key!r}")
        image_path, image_name = resolve_image(root, path, where, raw["file_path"])
        c2w = parse_pose(path, where, raw["transform_matrix"])
        frames.append(_FrameSpec(i, image_path, image_name, c2w))
    return _SplitSpec(split, path, angle, tuple(frames))


def blender_camera(width: int, height: int, camera_angle_x: float, c2w: Any) -> Camera:
    """The full-resolution camera NeRF derives from ``camera_angle_x``."""
    focal = 0.5 * width / math.tan(0.5 * camera_angle_x)
    return Camera(width, height, focal, focal, 0.5 * width, 0.5 * height, c2w)


def load_blender(
    root: Path | str,
    *,
    splits: tuple[str, ...] | None = None,
    downscale: int = 1,
    load_images: bool = True,
) -> SceneDataset:
    """Load a Blender / NeRF-synthetic dataset folder.

    Args:
        root: the folder holding ``transforms_<split>.json``.
        splits: the splits to load (default: every split whose JSON exists); asking for an
            absent one is a ``DatasetError``.
        downscale: integer area-averaging downscale (remainder rows/columns cropped).
        load_images: decode the images; if False every image header is still validated.
    """
    root = Path(root)
    try:
        factor = check_factor(downscale)
    except InputError as exc:
        raise DatasetError(root, exc.message) from exc
    if not root.is_dir():
        raise DatasetError(root, "not a folder (expected a Blender dataset folder)")
    specs = [_parse_split(root, s) for s in _select_splits(root, splits)]

    first = specs[0].frames[0]
    size = read_image_size(first.image_path)
    try:
        downscaled_size(size[0], size[1], factor)
    except InputError as exc:
        raise DatasetError(first.image_path, exc.message) from exc
    if not load_images:
        paths = [f.image_path for spec in specs for f in spec.frames]
        check_image_sizes(paths, size, first.image_name)

    loaded: dict[str, Split] = {}
    for spec in specs:
        frames = tuple(
            Frame(
                split=spec.name,
                index=f.index,
                image_name=f.image_name,
                camera=downscale_camera(
                    blender_camera(size[0], size[1], spec.camera_angle_x, f.c2w), factor
                ),
            )
            for f in spec.frames
        )
        images = alpha = None
        if load_images:
            paths = [f.image_path for f in spec.frames]
            images, alpha = read_composited_stack(paths, size, factor, reference=first.image_name)
        loaded[spec.name] = Split(spec.name, frames, images, alpha)

    angles = {s.name: s.camera_angle_x for s in specs}
    same_angle = len(set(angles.values())) == 1
    extras: dict[str, Any] = {
        "source_size": [size[0], size[1]],
        "camera_angle_x": specs[0].camera_angle_x if same_angle else angles,
    }
    return SceneDataset(
        root=root,
        format="blender",
        scene_type="synthetic",
        splits=loaded,
        near=BLENDER_NEAR,
        far=BLENDER_FAR,
        downscale=factor,
        extras=extras,
    )
