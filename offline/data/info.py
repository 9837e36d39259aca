"""What ``nerfhub data info`` reports about a dataset: a JSON-able summary and its table.

``describe`` needs only cameras, so the CLI calls it on a dataset opened with
``load_images=False``; ``format_info`` turns the summary into aligned ``key  value`` lines
(nested mappings become indented sub-rows). Keys are printed verbatim, as in the JSON.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from nerfhub.offline.data.dataset import SceneDataset

#: Keys ``describe`` always writes; extras with one of these names are prefixed ``extra_``.
CORE_KEYS: tuple[str, ...] = (
    "path",
    "format",
    "scene_type",
    "splits",
    "frames",
    "resolution",
    "focal_px",
    "fov_y_deg",
    "near",
    "far",
    "downscale",
    "camera_center_bbox",
    "mean_camera_distance",
)


def jsonable(value: Any) -> Any:
    """``value`` with numpy scalars/arrays, tuples and paths made plain JSON types."""
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (str, int, float, bool)) or value is None:
        return value
    return str(value)


def describe(ds: SceneDataset) -> dict[str, Any]:
    """A JSON-serialisable summary of a dataset (cameras only; images not needed)."""
    frames = ds.frames()
    info: dict[str, Any] = {
        "path": str(ds.root),
        "format": ds.format,
        "scene_type": ds.scene_type,
        "splits": {name: len(split) for name, split in ds.splits.items()},
        "frames": len(frames),
    }
    if frames:
        cam = frames[0].camera
        centers = np.stack([f.camera.origin for f in frames])
        info.update(
            resolution=[cam.width, cam.height],
            focal_px=float(cam.fx),
            fov_y_deg=float(cam.fov_y_degrees),
        )
    info.update(near=float(ds.near), far=float(ds.far), downscale=int(ds.downscale))
    if frames:
        info.update(
            camera_center_bbox={
                "min": centers.min(axis=0).tolist(),
                "max": centers.max(axis=0).tolist(),
            },
            mean_camera_distance=float(np.linalg.norm(centers, axis=1).mean()),
        )
    for key, value in ds.extras.items():
        info[f"extra_{key}" if key in CORE_KEYS else str(key)] = jsonable(value)
    return info


def _fmt_scalar(value: Any) -> str:
    if isinstance(value, bool) or value is None:
        return str(value).lower() if isinstance(value, bool) else "-"
    if isinstance(value, float):
        return f"{value:.6g}" if math.isfinite(value) else str(value)
    return str(value)


def _fmt_value(value: Any) -> str:
    if isinstance(value, (list, tuple)):
        if len(value) == 2 and all(isinstance(v, int) and not isinstance(v, bool) for v in value):
            return f"{value[0]} x {value[1]}"
        return "[" + ", ".join(_fmt_value(v) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{k}: {_fmt_value(v)}" for k, v in value.items()) + "}"
    return _fmt_scalar(value)


def _rows(info: Mapping[str, Any], depth: int) -> list[tuple[str, str]]:
    rows: list[tuple[str, str]] = []
    for key, value in info.items():
        label = "  " * depth + str(key)
        if isinstance(value, Mapping) and value:
            rows.append((label, ""))
            rows.extend(_rows(value, depth + 1))
        else:
            rows.append((label, _fmt_value(value)))
    return rows


def format_info(info: Mapping[str, Any]) -> str:
    """``describe``'s summary as aligned ``key  value`` lines (pairs of ints as ``W x H``)."""
    rows = _rows(info, 0)
    if not rows:
        return ""
    width = max(len(label) for label, _ in rows)
    return "\n".join(f"{label:<{width}}  {value}".rstrip() for label, value in rows)
