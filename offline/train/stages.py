"""The training run's resumable stages before the texels, and the work folder they fill.

``train_scene`` (``offline/train/pipeline.py``) runs the grid field, the pseudo views and
the surface through this module: each stage reads its cache from ``OUT/work`` when there
is one and writes it atomically when it computes one (docs/training.md § Resume and
determinism). ``stage_fingerprints`` says what each stage's result depends on and
``sync_work`` discards the caches and checkpoints of every stage whose inputs changed, so
a rerun with other settings recomputes from the first changed stage and reuses the rest.
``initial_logits`` seeds the texels from the field's colour grid (paper §4: the geometry
and the features' start come from the continuous stage, our way).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from nerfhub.atomic import atomic_write_bytes, atomic_write_text
from nerfhub.offline.data.camera import Camera
from nerfhub.offline.data.dataset import SceneDataset
from nerfhub.offline.runtime.progress import StageProgress
from nerfhub.offline.scene.mesh import Mesh
from nerfhub.offline.train.checkpoint import Checkpointer
from nerfhub.offline.train.field import FieldConfig, FieldResult, train_field
from nerfhub.offline.train.field_views import render_field_views
from nerfhub.offline.train.hull import hull_box
from nerfhub.offline.train.presets import TrainConfig
from nerfhub.offline.train.pseudo import midway_cameras
from nerfhub.offline.train.space import SceneSpace
from nerfhub.offline.train.surface import TexelMesh, build_surface
from nerfhub.offline.train.surface_level import surface_opacity

STAGES = ("field", "surface", "texels", "smf", "baseline")
_ARTIFACTS = {
    "field": ("field.ckpt.npz", "field.npz"),
    "surface": ("pseudo.npz", "surface.npz"),
    "texels": ("texels.ckpt.npz",),
    "smf": ("smf.ckpt.npz",),
    "baseline": ("baseline.ckpt.npz",),
}


def stage_fingerprints(data_dir: Path, config: TrainConfig, scene_type: str) -> dict[str, Any]:
    """What each stage's result depends on: its own settings and every earlier stage's, as
    they apply to a scene of ``scene_type`` (a forward-only setting does not retrain a
    synthetic scene, nor the other way round)."""
    forward = scene_type == "forward"
    field = {
        "data": str(Path(data_dir).resolve()),
        "scene_type": scene_type,
        "width": config.forward_width if forward else config.synthetic_width,
        "synthetic_box": None if forward else config.synthetic_box,
        "field": asdict(field_config(config, scene_type)),
    }
    surface = {
        **field,
        "surface_alpha": config.surface_alpha,
        "supersample": config.supersample,
        "texel_density": config.texel_density,
        "patch": config.patch,
        "forward_pseudo_views": config.forward_pseudo_views if forward else 0,
        "surface_method": 7,  # bump when the extraction itself changes (cached surfaces)
    }
    texels = {**surface, "texels": asdict(config.texels)}
    out = {
        "field": field,
        "surface": surface,
        "texels": texels,
        "smf": {**texels, "smf": asdict(config.smf)},
        "baseline": texels,
    }
    return json.loads(json.dumps(out))  # canonical (tuples become lists)


def sync_work(work: Path, fingerprints: dict[str, Any], log: Callable[[str], None]) -> list[str]:
    """Discard the checkpoints and caches of every stage whose inputs changed since they
    were written (and so of every later stage); returns the stages that must run."""
    path = work / "stages.json"
    saved = json.loads(path.read_text()) if path.exists() else {}
    stale = [stage for stage in STAGES if saved.get(stage) != fingerprints[stage]]
    changed = [st for st in stale if st in saved]
    if changed:
        log(f"settings changed: recomputing {', '.join(changed)} (earlier stages are reused)")
    for stage in stale:
        for name in _ARTIFACTS[stage]:
            (work / name).unlink(missing_ok=True)
    atomic_write_text(path, json.dumps(fingerprints, indent=1))
    return stale


def field_config(config: TrainConfig, scene_type: str) -> FieldConfig:
    """The field stage's settings for a scene type (``TrainConfig.forward_step_voxels``,
    ``forward_fine_steps``, ``forward_tv_weight``, ``forward_mask_weight``,
    ``forward_resolution``)."""
    field = config.field
    if scene_type != "forward":
        return field
    if config.forward_step_voxels is not None:
        field = replace(field, step_voxels=config.forward_step_voxels)
    if config.forward_fine_steps is not None:
        field = replace(field, fine_steps=config.forward_fine_steps)
    if config.forward_tv_weight is not None:
        field = replace(field, tv_weight=config.forward_tv_weight)
    if config.forward_mask_weight is not None:
        field = replace(field, mask_weight=config.forward_mask_weight)
    if config.forward_resolution is not None:
        field = replace(field, resolution=config.forward_resolution)
    return field


def stage_field(
    work: Path, space: SceneSpace, ds: SceneDataset, config: TrainConfig, progress: StageProgress
) -> FieldResult:
    """The grid field of the training views (``work/field.npz``, else trained there with
    its checkpoint): masks seed the visual hull, and ``synthetic_box`` may fit the box."""
    cache = work / "field.npz"
    train = ds.split("train")
    assert train.images is not None  # loaded with images
    assert train.alpha is not None
    if cache.exists():
        with np.load(cache) as z:
            if "lo" in z:  # the box the field was fitted in (``synthetic_box``)
                space = space.with_bounds(z["lo"], z["hi"])
            return FieldResult(z["density"], z["color"], space, [], float(z["seconds"]))
    alphas = list(train.alpha) if ds.scene_type == "synthetic" else None
    if alphas is not None and all(float(a.min()) >= 1.0 for a in alphas):
        alphas = None  # no masks in this dataset (opaque images): no visual hull
    cameras = [f.camera for f in train.frames]
    if alphas is not None and config.synthetic_box == "hull":
        space = hull_box(space, cameras, alphas)
    # the opacity every ray should reach (field.mask_weight): a synthetic scene's masks; a
    # photograph is opaque everywhere; a synthetic scene without masks says nothing
    opacity = alphas
    if ds.scene_type == "forward":
        opacity = [np.ones(img.shape[:2], np.float32) for img in train.images]
    result = train_field(
        space,
        cameras,
        list(train.images),
        field_config(config, ds.scene_type),
        alphas=alphas,
        opacity=opacity,
        progress=lambda i, n, info: progress("field", i, n, info),
        checkpointer=Checkpointer(work, "field"),
    )
    _save_npz(
        cache,
        density=result.density,
        color=result.color,
        seconds=result.seconds,
        lo=np.asarray(space.lo),
        hi=np.asarray(space.hi),
    )
    return result


def stage_pseudo(
    work: Path,
    field: FieldResult,
    ds: SceneDataset,
    config: TrainConfig,
    progress: StageProgress | None = None,
) -> tuple[list[Camera], list[NDArray[np.float32]]]:
    """The pseudo views of a forward-facing scene and the field's render of each (cached)."""
    count = config.forward_pseudo_views if ds.scene_type == "forward" else 0
    cams = midway_cameras([f.camera for f in ds.split("train").frames], count)
    if not cams:
        return [], []
    cache = work / "pseudo.npz"
    if cache.exists():
        with np.load(cache) as z:
            if z["images"].shape[0] == len(cams):
                return cams, list(z["images"])
    # sampled as the field trained (forward scenes: a voxel apart, half the samples of 0.5)
    bar = None if progress is None else (lambda i, n, info: progress("pseudo views", i, n, info))
    images = render_field_views(
        field, cams, field_config(config, ds.scene_type).step_voxels, progress=bar
    )
    _save_npz(cache, images=np.stack(images))
    return cams, images


def stage_surface(
    work: Path,
    field: FieldResult,
    ds: SceneDataset,
    config: TrainConfig,
    pseudo: list[Camera] | None = None,
) -> TexelMesh:
    """The mesh and its texel atlas (``work/surface.npz``, else extracted from the field at
    ``surface_opacity``'s level and kept where the training and pseudo views see it)."""
    cache = work / "surface.npz"
    if cache.exists():
        with np.load(cache) as z:
            mesh = Mesh(z["vertices"], z["uvs"], z["faces"])
            return TexelMesh(mesh, int(z["atlas_width"]), int(z["atlas_height"]), int(z["patch"]))
    train = ds.split("train")
    cams = [f.camera for f in train.frames]
    assert train.alpha is not None
    masks = list(train.alpha) if train.alpha.min() < 1.0 else None
    level = field.surface_level(surface_opacity(config, field, cams, masks))
    surface = build_surface(
        field.log_density(),
        field.space,
        level,
        cams + list(pseudo or []),
        config.supersample,
        patch=config.patch,
        texel_density=config.texel_density,
    )
    m = surface.mesh
    _save_npz(
        cache,
        vertices=m.vertices,
        uvs=m.uvs,
        faces=m.faces,
        atlas_width=surface.atlas_width,
        atlas_height=surface.atlas_height,
        patch=surface.patch,
    )
    return surface


def initial_logits(surface: TexelMesh, field: FieldResult) -> NDArray[np.float32]:
    """Texel logits seeded from the field's colour where each texel lies on its triangle
    (features 0-2; the point a texel stands for, ``PatchLayout.texel_barycentrics``), 0.5
    elsewhere; unused texels stay at 0.5. The colour is interpolated as the field trained
    it: its logits, then the sigmoid (``FieldResult.color_logits``)."""
    from scipy.ndimage import map_coordinates

    layout = surface.layout
    corners = surface.mesh.vertices.astype(np.float64)[surface.mesh.faces]  # (F, 3, 3)
    points = np.einsum("jk,fkd->fjd", layout.texel_barycentrics(), corners).reshape(-1, 3)
    unit = field.space.to_unit(field.space.to_space(points)).clip(0.0, 1.0)
    coords = (unit * (field.resolution - 1)).T
    logits = np.zeros((surface.n_texels, 8), np.float64)  # sigmoid(0) = 0.5
    texels = layout.texels_of_faces().reshape(-1)
    colour = field.color_logits()
    for c in range(3):
        logits[texels, c] = map_coordinates(colour[..., c], coords, order=1, mode="nearest")
    bound = math.log(0.98 / 0.02)  # features kept in [0.02, 0.98], off the sigmoid's flats
    return logits.clip(-bound, bound).astype(np.float32)


def _save_npz(path: Path, **arrays: Any) -> None:
    import io

    buf = io.BytesIO()
    np.savez(buf, allow_pickle=False, **{k: np.asarray(v) for k, v in arrays.items()})
    atomic_write_bytes(path, buf.getvalue())
