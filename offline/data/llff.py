"""The LLFF forward-facing layout: ``poses_bounds.npy`` + ``images[_N]/`` photo folders.

``poses_bounds.npy`` is an ``(N, 17)`` float array, one row per image in file-name order:
the first 15 values are a 3×5 matrix flattened row-major, ``[R | t | hwf]``, whose first
four columns are camera-to-world with LLFF's camera axes ``[down, right, back]`` and whose
last column is ``(height, width, focal)`` of the **full-resolution** photos; the last two
values are the scene depth bounds ``(near, far)`` seen by that camera. The photos live in
``images/`` (full resolution) and/or ``images_N/`` (downscaled N× by LLFF's tools).

What the loader does, exactly as the NeRF code (``load_llff_data``) does with
``bd_factor = 0.75``, ``recenter = True``, ``spherify = False``:

1. Axes: LLFF ``[down, right, back]`` columns become OpenGL ``[right, up, back]``:
   ``R' = [R[:, 1], -R[:, 0], R[:, 2]]`` (translation unchanged).
2. Scale: ``s = 1 / (0.75 · min(bounds))``; every translation and both bounds are
   multiplied by ``s``, so the nearest scene point is at depth ``1 / 0.75 ≈ 1.33``.
3. Recenter: the average pose is built from the mean camera centre, the normalized sum
   of the cameras' z (back) axes and the sum of their y (up) axes, made orthonormal
   (``x = normalize(up × z)``, ``y = normalize(z × x)``); every pose is then
   left-multiplied by its inverse, so the average camera becomes the identity.
4. Bounds: ``near = 0.9 · min(scaled bounds)``, ``far = 1.0 · max(scaled bounds)`` (the
   NeRF code's values for non-NDC rendering of forward-facing scenes).

Intrinsics: the hwf focal is scaled to the folder actually read by
``actual_height / full_height`` (``fx = fy``, square pixels), principal point at the
image centre. Splits follow the LLFF / NeRF holdout: ``test`` is every 8th image
(indices 0, 8, 16, ...), ``train`` the rest; there is no ``val``. Photos get alpha 1.
``Frame.index`` counts within its split; ``Frame.image_name`` names the file
(``images_4/image008.png``).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from nerfhub.errors import InputError
from nerfhub.offline.data.camera import Camera
from nerfhub.offline.data.dataset import DatasetError, Frame, SceneDataset, Split
from nerfhub.offline.data.downscale import check_factor, downscale_camera, downscaled_size
from nerfhub.offline.data.images import check_image_sizes, read_composited_stack, read_image_size

FloatArray = NDArray[np.float64]

POSES_FILE = "poses_bounds.npy"
#: Image file suffixes LLFF folders hold (compared case-insensitively).
IMAGE_SUFFIXES = frozenset({".png", ".jpg", ".jpeg"})
#: The LLFF / NeRF convention: every HOLDOUT-th image (from index 0) is a test image.
HOLDOUT = 8
BD_FACTOR = 0.75
NEAR_FACTOR = 0.9
FAR_FACTOR = 1.0
LLFF_SPLITS: tuple[str, ...] = ("train", "test")

_FOLDER_RE = re.compile(r"^images(?:_(\d+))?$")


# -- poses_bounds.npy -----------------------------------------------------------------------
def read_poses_bounds(path: Path) -> tuple[FloatArray, FloatArray]:
    """``(poses (N, 3, 5), bounds (N, 2))`` from ``poses_bounds.npy``, validated."""
    try:
        raw = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise DatasetError(path, "file not found") from None
    except (OSError, ValueError, EOFError) as exc:
        raise DatasetError(path, f"not a readable .npy array: {exc}") from exc
    if not isinstance(raw, np.ndarray):
        raise DatasetError(path, "expected a single .npy array, found an .npz archive")
    if raw.dtype.kind not in "iuf":
        raise DatasetError(path, f"expected a float array, got dtype {raw.dtype}")
    if raw.ndim != 2 or raw.shape[1] != 17 or raw.shape[0] < 1:
        raise DatasetError(
            path, f"expected shape (N, 17) (3x5 pose-hwf + near/far per image), got {raw.shape}"
        )
    arr = raw.astype(np.float64)
    bad = np.flatnonzero(~np.all(np.isfinite(arr), axis=1))
    if bad.size:
        raise DatasetError(path, f"NaN or infinite values in rows {_list(bad)}")
    poses = arr[:, :15].reshape(-1, 3, 5)
    bounds = arr[:, 15:17].copy()
    hwf = poses[:, :, 4]
    if np.any(hwf <= 0):
        rows = np.flatnonzero(np.any(hwf <= 0, axis=1))
        raise DatasetError(path, f"non-positive height/width/focal in rows {_list(rows)}")
    if np.any(hwf[:, :2] != hwf[0, :2]):
        raise DatasetError(path, "the full-resolution height/width differ between rows")
    if np.any(bounds <= 0) or np.any(bounds[:, 0] > bounds[:, 1]):
        rows = np.flatnonzero(np.any(bounds <= 0, axis=1) | (bounds[:, 0] > bounds[:, 1]))
        raise DatasetError(path, f"bounds must satisfy 0 < near <= far, not in rows {_list(rows)}")
    return poses, bounds


def _list(indices: NDArray[np.intp], limit: int = 8) -> str:
    shown = ", ".join(str(int(i)) for i in indices[:limit])
    return shown + (", ..." if len(indices) > limit else "")


# -- pose normalization ---------------------------------------------------------------------
def llff_to_opengl(poses: FloatArray) -> FloatArray:
    """LLFF ``[down, right, back, t]`` 3×4 (or 3×5) poses to OpenGL ``[right, up, back, t]``."""
    poses = np.asarray(poses, dtype=np.float64)
    return np.concatenate([poses[:, :, 1:2], -poses[:, :, 0:1], poses[:, :, 2:]], axis=-1)


def _normalize(v: FloatArray, what: str) -> FloatArray:
    norm = float(np.linalg.norm(v))
    if not np.isfinite(norm) or norm < 1e-12:
        raise InputError(f"cannot average the poses: {what} is degenerate")
    return v / norm


def average_pose(c2w: FloatArray) -> FloatArray:
    """The NeRF ``poses_avg``: 4×4 pose at the mean centre, mean back and up axes."""
    c2w = np.asarray(c2w, dtype=np.float64)
    center = c2w[:, :3, 3].mean(axis=0)
    z = _normalize(c2w[:, :3, 2].sum(axis=0), "the mean viewing axis")
    up = c2w[:, :3, 1].sum(axis=0)
    x = _normalize(np.cross(up, z), "the mean up axis (parallel to the viewing axis)")
    y = _normalize(np.cross(z, x), "the mean up axis")
    avg = np.eye(4)
    avg[:3, 0], avg[:3, 1], avg[:3, 2], avg[:3, 3] = x, y, z, center
    return avg


def normalize_llff(
    poses: FloatArray, bounds: FloatArray, bd_factor: float = BD_FACTOR
) -> tuple[FloatArray, FloatArray, float]:
    """Scale by ``1 / (bd_factor · min(bounds))`` then recenter on the average pose.

    Args:
        poses: ``(N, 3, 4)`` (or 3×5) OpenGL-axis camera-to-world poses.
        bounds: ``(N, 2)`` near/far bounds.
    Returns:
        ``(c2w (N, 4, 4), scaled bounds (N, 2), scale)``.
    """
    poses = np.asarray(poses, dtype=np.float64)
    n = poses.shape[0]
    scale = 1.0 / (float(np.min(bounds)) * bd_factor)
    c2w = np.tile(np.eye(4), (n, 1, 1))
    c2w[:, :3, :4] = poses[:, :3, :4]
    c2w[:, :3, 3] *= scale
    avg = average_pose(c2w)
    c2w = np.linalg.inv(avg)[None] @ c2w
    c2w[:, 3] = [0.0, 0.0, 0.0, 1.0]  # exact, not 1 - 1e-17
    return c2w, np.asarray(bounds, dtype=np.float64) * scale, scale


def holdout_indices(n: int, every: int = HOLDOUT) -> tuple[list[int], list[int]]:
    """``(train, test)`` image indices: test is ``0, every, 2·every, ...``."""
    test = list(range(0, n, every))
    train = [i for i in range(n) if i % every]
    return train, test


# -- image folders --------------------------------------------------------------------------
def image_files(folder: Path) -> list[Path]:
    """The image files of a folder (png/jpg/jpeg, not hidden), sorted by name."""
    return sorted(
        (
            p
            for p in folder.iterdir()
            if p.suffix.lower() in IMAGE_SUFFIXES and not p.name.startswith(".") and p.is_file()
        ),
        key=lambda p: p.name,
    )


def image_folders(root: Path) -> dict[int, Path]:
    """``{N: folder}`` for every ``images_N/`` (and ``images/`` as N = 1) holding images."""
    found: dict[int, Path] = {}
    for entry in sorted(root.iterdir(), key=lambda p: p.name):
        match = _FOLDER_RE.match(entry.name)
        if not match or not entry.is_dir():
            continue
        n = int(match.group(1)) if match.group(1) else 1
        if n < 1 or not image_files(entry):
            continue
        if n not in found or entry.name == "images":
            found[n] = entry
    return dict(sorted(found.items()))


def _select_folder(root: Path, folders: dict[int, Path], factor: int | None) -> tuple[int, Path]:
    if not folders:
        raise DatasetError(root, "no image folder: expected images/ or images_N/ with photos")
    if factor is None:
        n = min(folders)
        return n, folders[n]
    try:
        factor = check_factor(factor)
    except InputError as exc:
        raise DatasetError(root, f"LLFF image factor: {exc.message}") from exc
    if factor not in folders:
        wanted = "images" if factor == 1 else f"images_{factor}"
        present = ", ".join(p.name for p in folders.values())
        raise DatasetError(
            root, f"no {wanted}/ folder for factor {factor} (image folders present: {present})"
        )
    return factor, folders[factor]


def _select_splits(root: Path, splits: tuple[str, ...] | None) -> tuple[str, ...]:
    if splits is None:
        return LLFF_SPLITS
    if isinstance(splits, str):
        splits = (splits,)
    if not splits:
        raise DatasetError(root, "no splits requested (pass None for train and test)")
    for name in splits:
        if name not in LLFF_SPLITS:
            raise DatasetError(
                root,
                f"LLFF datasets have no {name!r} split (splits: train, test; "
                f"test is every {HOLDOUT}th image)",
            )
    return tuple(s for s in LLFF_SPLITS if s in splits)


def _check_aspect(folder: Path, size: tuple[int, int], full: tuple[float, float]) -> float:
    """The focal scale ``h / h_full``, after checking the folder's aspect matches hwf."""
    w, h = size
    w_full, h_full = full
    scale = h / h_full
    if abs(w - w_full * scale) > max(1.5, 0.005 * w):
        raise DatasetError(
            folder,
            f"images are {w}x{h}, which is not the {w_full:g}x{h_full:g} of "
            f"{POSES_FILE} scaled (wrong folder or rotated photos?)",
        )
    return scale


# -- the loader -----------------------------------------------------------------------------
def load_llff(
    root: Path | str,
    *,
    splits: tuple[str, ...] | None = None,
    downscale: int = 1,
    load_images: bool = True,
    factor: int | None = None,
) -> SceneDataset:
    """Load an LLFF forward-facing dataset folder (see the module docstring for the maths).

    Args:
        root: the folder holding ``poses_bounds.npy`` and ``images[_N]/``.
        splits: ``train`` and/or ``test`` (default both).
        downscale: extra integer area-averaging downscale on top of the folder's.
        load_images: decode the images; if False every image header is still validated.
        factor: which ``images_N`` folder to read (default: the smallest N present).
    """
    root = Path(root)
    try:
        extra = check_factor(downscale)
    except InputError as exc:
        raise DatasetError(root, exc.message) from exc
    if not root.is_dir():
        raise DatasetError(root, "not a folder (expected an LLFF dataset folder)")
    wanted_splits = _select_splits(root, splits)
    poses_path = root / POSES_FILE
    raw_poses, raw_bounds = read_poses_bounds(poses_path)
    n_poses = raw_poses.shape[0]

    folders = image_folders(root)
    n_factor, folder = _select_folder(root, folders, factor)
    files = image_files(folder)
    if len(files) != n_poses:
        raise DatasetError(
            folder, f"holds {len(files)} images but {POSES_FILE} has {n_poses} poses"
        )
    names = [f"{folder.name}/{p.name}" for p in files]
    size = read_image_size(files[0])
    h_full, w_full = float(raw_poses[0, 0, 4]), float(raw_poses[0, 1, 4])
    focal_scale = _check_aspect(folder, size, (w_full, h_full))
    try:
        downscaled_size(size[0], size[1], extra)
    except InputError as exc:
        raise DatasetError(files[0], exc.message) from exc

    try:
        c2w, bounds, scale = normalize_llff(llff_to_opengl(raw_poses[:, :, :4]), raw_bounds)
    except InputError as exc:
        raise DatasetError(poses_path, exc.message) from exc

    train_idx, test_idx = holdout_indices(n_poses)
    by_split = {"train": train_idx, "test": test_idx}
    if not load_images:
        check_image_sizes([files[i] for s in wanted_splits for i in by_split[s]], size, names[0])

    loaded: dict[str, Split] = {}
    for name in wanted_splits:
        indices = by_split[name]
        frames = tuple(
            Frame(
                split=name,
                index=k,
                image_name=names[i],
                camera=downscale_camera(
                    Camera(
                        width=size[0],
                        height=size[1],
                        fx=float(raw_poses[i, 2, 4]) * focal_scale,
                        fy=float(raw_poses[i, 2, 4]) * focal_scale,
                        cx=0.5 * size[0],
                        cy=0.5 * size[1],
                        c2w=c2w[i],
                    ),
                    extra,
                ),
            )
            for k, i in enumerate(indices)
        )
        images = alpha = None
        if load_images:
            images, alpha = read_composited_stack(
                [files[i] for i in indices], size, extra, reference=names[0]
            )
        loaded[name] = Split(name, frames, images, alpha)

    folder_sizes = {
        p.name: list(size if p == folder else read_image_size(image_files(p)[0]))
        for p in folders.values()
    }
    extras: dict[str, Any] = {
        "image_folders": folder_sizes,
        "factor": n_factor,
        "source_size": [round(w_full), round(h_full)],
        "pose_scale": scale,
        "holdout": HOLDOUT,
    }
    return SceneDataset(
        root=root,
        format="llff",
        scene_type="forward",
        splits=loaded,
        near=NEAR_FACTOR * float(np.min(bounds)),
        far=FAR_FACTOR * float(np.max(bounds)),
        downscale=extra,
        extras=extras,
    )
