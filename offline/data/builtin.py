"""Writing the built-in scene as a dataset, so that nothing needs a download to run.

The scene (``offline/data/builtin_scene.py``), rendered by ``offline/data/builtin_render.py``,
is written in the Blender / NeRF-synthetic layout (``transforms_{train,val,test}.json``
plus RGBA PNGs, ``docs/formats.md``) and used by the unit tests, the tiny training preset
and the demo. The files are a pure function of ``BuiltinSceneConfig``: the same config
writes the same bytes. The write is all or nothing (``nerfhub.atomic``).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

from nerfhub.atomic import atomic_directory, atomic_write_bytes
from nerfhub.offline.data.builtin_render import render_view
from nerfhub.offline.data.builtin_scene import (
    CAMERA_ANGLE_X,
    ELEVATION_RANGE_DEG,
    LIGHT_DIRECTION,
    SCENE_OBJECTS,
    SPLITS,
    BuiltinSceneConfig,
    builtin_cameras,
)
from nerfhub.offline.data.camera import Camera
from nerfhub.offline.data.images import encode_png

ProgressCallback = Callable[[int, int], None]


def _json_bytes(obj: Any) -> bytes:
    return (json.dumps(obj, indent=4) + "\n").encode("utf-8")


def _transforms(cameras: list[Camera], split: str) -> dict[str, Any]:
    frames = [
        {"file_path": f"./{split}/r_{i}", "rotation": 0.0, "transform_matrix": cam.c2w.tolist()}
        for i, cam in enumerate(cameras)
    ]
    return {"camera_angle_x": CAMERA_ANGLE_X, "frames": frames}


def scene_description(config: BuiltinSceneConfig) -> dict[str, Any]:
    """The ``builtin.json`` record: generator, config and the objects in words."""
    return {
        "generator": "nerfhub builtin",
        "config": asdict(config),
        "camera_angle_x": CAMERA_ANGLE_X,
        "elevation_range_deg": list(ELEVATION_RANGE_DEG),
        "light_direction": LIGHT_DIRECTION.tolist(),
        "objects": [{"name": o.name, "description": o.description} for o in SCENE_OBJECTS],
    }


def write_builtin_scene(
    out_dir: Path | str,
    config: BuiltinSceneConfig | None = None,
    progress: ProgressCallback | None = None,
) -> Path:
    """Render the scene into ``out_dir`` in the Blender layout, all or nothing.

    Writes ``transforms_{train,val,test}.json``, ``{split}/r_{i}.png`` (RGBA8) and
    ``builtin.json``. ``config`` defaults to ``BuiltinSceneConfig()``. ``progress``, if
    given, is called as ``progress(done, total)`` with done = 0 first and after each view.
    An existing non-empty ``out_dir`` is an ``InputError``; on any failure or interrupt
    nothing is left behind. Returns ``out_dir``.
    """
    config = BuiltinSceneConfig() if config is None else config
    out_dir = Path(out_dir)
    cameras = builtin_cameras(config)
    total = sum(len(c) for c in cameras.values())
    done = 0
    with atomic_directory(out_dir) as tmp:
        if progress is not None:
            progress(done, total)
        for split in SPLITS:
            for i, cam in enumerate(cameras[split]):
                atomic_write_bytes(tmp / split / f"r_{i}.png", encode_png(render_view(cam, config)))
                done += 1
                if progress is not None:
                    progress(done, total)
            atomic_write_bytes(
                tmp / f"transforms_{split}.json", _json_bytes(_transforms(cameras[split], split))
            )
        atomic_write_bytes(tmp / "builtin.json", _json_bytes(scene_description(config)))
    return out_dir
