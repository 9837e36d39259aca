"""The training pipeline: dataset → grid field → surface → texels + slimmable MLP → SMF.

One call trains the NeRFHub model (constrained progressive training, paper §3.1.1, and
selected MLP fine-tuning, §3.1.2) and the MobileNeRF-procedure baseline (width 16 only),
on the same geometry, and writes both as representation folders::

    OUT/model/         the slimmable model (widths m·N, SMF MLPs for bits 1..D)
    OUT/baseline/      the baseline
    OUT/train_report.json
    OUT/work           checkpoints and stage caches (resume after a crash or Ctrl-C)

Every stage is resumable: the field, texel, baseline and SMF loops checkpoint (their
random choices derive from (seed, step), so a resumed run equals a straight one), and the
surface is cached. Given ``jobs`` (a Dask cluster or local worker processes,
``offline/runtime/distributed.py``), the independent jobs after the texels — the baseline's
training and every ``(width, bits)`` SMF job — run there in parallel, each with its own
checkpoint, and give the same model and baseline as the sequential loops.
``work/config.json`` pins the settings; rerunning with other settings is refused rather
than silently mixing two runs.
"""

from __future__ import annotations

import json
import math
import resource
import time
from collections.abc import Callable
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from nerfhub.atomic import atomic_write_bytes, atomic_write_text
from nerfhub.errors import InputError
from nerfhub.offline.data.camera import Camera
from nerfhub.offline.data.dataset import SceneDataset
from nerfhub.offline.data.load import load_dataset
from nerfhub.offline.render.metrics import psnr, ssim
from nerfhub.offline.render.pixels import build_pixel_set
from nerfhub.offline.render.reference import SceneRenderer
from nerfhub.offline.runtime.distributed import Jobs, report
from nerfhub.offline.scene.atlas import FeatureAtlas
from nerfhub.offline.scene.mesh import Mesh
from nerfhub.offline.scene.mlp import MLPWeights, SlimmableMLP, weights_from_dict
from nerfhub.offline.scene.representation import Representation
from nerfhub.offline.train.checkpoint import Checkpointer
from nerfhub.offline.train.field import (
    FieldConfig,
    FieldResult,
    hull_box,
    render_views,
    train_field,
)
from nerfhub.offline.train.presets import TrainConfig
from nerfhub.offline.train.pseudo import midway_cameras
from nerfhub.offline.train.smf import finetune_smf, smf_job, smf_jobs
from nerfhub.offline.train.space import SceneSpace, space_for
from nerfhub.offline.train.surface import TexelMesh, build_surface, face_centroids, texel_neighbours
from nerfhub.offline.train.texels import TexelTrainConfig, TexelTrainResult, train_texels

#: A progress sink: ``(stage, done, total, info)``; the CLI draws bars from it.
Progress = Callable[[str, int, int, dict[str, Any]], None]
EVAL_EVERY = 8  # issue #3 scores every 8th test view of synthetic scenes; LLFF's test
# split is itself every 8th image, so all of it is scored


def downscale_for(ds: SceneDataset, config: TrainConfig) -> int:
    """The integer area-averaging factor that brings the images to the preset's width."""
    target = config.synthetic_width if ds.scene_type == "synthetic" else config.forward_width
    if target is None or target >= ds.width:
        return 1
    if ds.width % target:
        raise InputError(
            f"{ds.root}: images are {ds.width} px wide, not a multiple of the preset's "
            f"{target} px (use --set {ds.scene_type}_width=... with a divisor)"
        )
    return ds.width // target


STAGES = ("field", "surface", "texels", "smf", "baseline")
_ARTIFACTS = {
    "field": ("field.ckpt.npz", "field.npz"),
    "surface": ("pseudo.npz", "surface.npz"),
    "texels": ("texels.ckpt.npz",),
    "smf": ("smf.ckpt.npz",),
    "baseline": ("baseline.ckpt.npz",),
}


def stage_fingerprints(data_dir: Path, config: TrainConfig) -> dict[str, Any]:
    """What each stage's result depends on: its own settings and every earlier stage's."""
    field = {
        "data": str(Path(data_dir).resolve()),
        "synthetic_width": config.synthetic_width,
        "forward_width": config.forward_width,
        "forward_step_voxels": config.forward_step_voxels,
        "forward_fine_steps": config.forward_fine_steps,
        "forward_tv_weight": config.forward_tv_weight,
        "forward_mask_weight": config.forward_mask_weight,
        "synthetic_box": config.synthetic_box,
        "field": asdict(config.field),
    }
    surface = {
        **field,
        "surface_alpha": config.surface_alpha,
        "supersample": config.supersample,
        "texels_per_triangle": config.texels_per_triangle,
        "forward_pseudo_views": config.forward_pseudo_views,
        "surface_method": 5,  # bump when the extraction itself changes (cached surfaces)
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
    ``forward_fine_steps``, ``forward_tv_weight``, ``forward_mask_weight``)."""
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
    return field


def _stage_field(
    work: Path, space: SceneSpace, ds: SceneDataset, config: TrainConfig, progress: Progress
) -> FieldResult:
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


def _stage_pseudo(
    work: Path,
    field: FieldResult,
    ds: SceneDataset,
    config: TrainConfig,
    progress: Progress | None = None,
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
    images = render_views(
        field, cams, field_config(config, ds.scene_type).step_voxels, progress=bar
    )
    _save_npz(cache, images=np.stack(images))
    return cams, images


def _stage_surface(
    work: Path,
    field: FieldResult,
    ds: SceneDataset,
    config: TrainConfig,
    pseudo: list[Camera] | None = None,
) -> TexelMesh:
    cache = work / "surface.npz"
    if cache.exists():
        with np.load(cache) as z:
            mesh = Mesh(z["vertices"], z["uvs"], z["faces"])
            return TexelMesh(mesh, int(z["atlas_width"]), int(z["atlas_height"]), int(z["cell"]))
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
        cell=config.texels_per_triangle,
    )
    m = surface.mesh
    _save_npz(
        cache,
        vertices=m.vertices,
        uvs=m.uvs,
        faces=m.faces,
        atlas_width=surface.atlas_width,
        atlas_height=surface.atlas_height,
        cell=surface.cell,
    )
    return surface


SURFACE_ALPHAS = (0.5, 0.35, 0.2, 0.12, 0.07, 0.04)


def surface_opacity(
    config: TrainConfig,
    field: FieldResult,
    cameras: list[Any],
    masks: list[NDArray[np.float32]] | None,
) -> float:
    """The per-voxel opacity the mesh is extracted at: a binarized field's threshold (it
    was trained with hard surfaces there), else ``config.surface_alpha`` when set, else the
    one the training views choose (``choose_surface_alpha``)."""
    if config.field.binary_steps > 0:
        return config.field.binary_alpha
    if config.surface_alpha is not None:
        return config.surface_alpha
    return choose_surface_alpha(field, cameras, masks)


FULL_COVERAGE = 0.98


def choose_surface_alpha(
    field: FieldResult,
    cameras: list[Any],
    alphas: list[NDArray[np.float32]] | None,
    n_views: int = 8,
) -> float:
    """The iso level (as a per-voxel opacity) of the mesh, chosen on training views.

    A soft, under-trained density has no single right level, so the training images decide
    among a few: with masks (synthetic scenes), the level whose mesh silhouettes best match
    them (IoU); without (photographs, where the scene fills every pixel), the highest level
    whose mesh still covers ``FULL_COVERAGE`` of the pixels (the most opaque surface that
    leaves no holes), else the one covering the most.
    """
    from nerfhub.offline.render.raster import rasterize
    from nerfhub.offline.train.surface import extract_surface

    picks = np.linspace(0, len(cameras) - 1, min(n_views, len(cameras))).round().astype(int)
    best, best_iou = SURFACE_ALPHAS[0], -1.0
    grid = field.log_density()
    for a in SURFACE_ALPHAS:
        try:
            verts, faces = extract_surface(grid, field.space, field.surface_level(a))
        except InputError:
            continue
        mesh = Mesh(verts, np.full((len(verts), 2), 0.5, np.float32), faces)
        inter = union = 0
        for k in picks:
            hit = rasterize(mesh, cameras[k], np.ones((1, 1), bool)).texel >= 0
            mask = alphas[k] > 0.5 if alphas is not None else np.ones_like(hit)
            inter += int((hit & mask).sum())
            union += int((hit | mask).sum())
        iou = inter / max(union, 1)
        if alphas is None and iou >= FULL_COVERAGE:
            return a  # SURFACE_ALPHAS run from the most opaque level down
        if iou > best_iou:
            best, best_iou = a, iou
    return best


def initial_logits(surface: TexelMesh, field: FieldResult) -> NDArray[np.float32]:
    """Texel logits seeded from the field's colour at each triangle (features 0-2), 0.5
    elsewhere; unused texels stay at 0.5. The colour is interpolated as the field trained
    it: its logits, then the sigmoid (``FieldResult.color_logits``)."""
    from scipy.ndimage import map_coordinates

    centroids = face_centroids(surface.mesh)
    unit = field.space.to_unit(field.space.to_space(centroids)).clip(0.0, 1.0)
    coords = (unit * (field.resolution - 1)).T
    logits = np.zeros((surface.n_texels, 8), np.float64)  # sigmoid(0) = 0.5
    texels = surface.texels_of_faces()
    colour = field.color_logits()
    for c in range(3):
        at = map_coordinates(colour[..., c], coords, order=1, mode="nearest")
        logits[texels.reshape(-1), c] = np.repeat(at, texels.shape[1])
    bound = math.log(0.98 / 0.02)  # features kept in [0.02, 0.98], off the sigmoid's flats
    return logits.clip(-bound, bound).astype(np.float32)


def evaluate(
    rep: Representation, ds_test: SceneDataset, widths: tuple[int, ...], every: int = EVAL_EVERY
) -> dict[str, Any]:
    """PSNR/SSIM of every ``every``-th test view against ground truth, per width (8 bits)."""
    split = ds_test.split("test")
    assert split.images is not None
    picked = list(range(0, len(split.frames), every))
    out: dict[str, Any] = {"views": len(picked)}
    for w in widths:
        renderer = SceneRenderer.for_variant(rep, width=w, bits=8)
        p, s = [], []
        for k in picked:
            img = renderer.render(split.frames[k].camera).rgb
            p.append(psnr(img, split.images[k]))
            s.append(ssim(img, split.images[k]))
        out[str(w)] = {"psnr_db": float(np.mean(p)), "ssim": float(np.mean(s))}
    return out


def train_scene(
    data_dir: Path | str,
    out_dir: Path | str,
    config: TrainConfig,
    *,
    restart: bool = False,
    progress: Progress | None = None,
    log: Callable[[str], None] = print,
    jobs: Jobs | None = None,
) -> dict[str, Any]:
    """Train the model (and the baseline) of one dataset; returns the report.

    With ``jobs``, the baseline and the SMF jobs run on that cluster (module docstring).
    """
    import shutil

    config = config.with_seed().validate()
    out = Path(out_dir)
    work = out / "work"
    report_path = out / "train_report.json"
    fingerprints = stage_fingerprints(Path(data_dir), config)
    if restart and out.exists():
        shutil.rmtree(work, ignore_errors=True)
        report_path.unlink(missing_ok=True)
    elif report_path.exists():
        report: dict[str, Any] = json.loads(report_path.read_text())
        if report.get("fingerprints") == fingerprints and report.get("baseline") == config.baseline:
            log(f"{out}: already trained (pass --restart to train again)")
            return report
    progress = progress or (lambda *a: None)
    t0 = time.perf_counter()
    timings: dict[str, float] = {}

    header = load_dataset(data_dir, load_images=False)
    factor = downscale_for(header, config)
    work.mkdir(parents=True, exist_ok=True)
    sync_work(work, fingerprints, log)
    ds = load_dataset(data_dir, splits=("train",), downscale=factor)
    all_frames = load_dataset(data_dir, downscale=factor, load_images=False).frames()
    train = ds.split("train")
    if len(train) < 3:
        raise InputError(f"{data_dir}: {len(train)} training views; training needs at least 3")
    assert train.images is not None
    if all(float(img.min()) >= 0.999 for img in train.images):
        raise InputError(f"{data_dir}: every training image is blank (all white)")
    cam0 = train.frames[0].camera
    space = space_for(ds.scene_type, cam0.fx, cam0.fy, cam0.width, cam0.height)
    log(
        f"training {ds.root} ({ds.scene_type}, {len(train)} views at {cam0.width}x{cam0.height}, "
        f"preset {config.preset})"
    )

    t = time.perf_counter()
    field = _stage_field(work, space, ds, config, progress)
    timings["field_s"] = time.perf_counter() - t
    t = time.perf_counter()
    pseudo_cams, pseudo_images = _stage_pseudo(work, field, ds, config, progress)
    timings["pseudo_s"] = time.perf_counter() - t
    t = time.perf_counter()
    surface = _stage_surface(work, field, ds, config, pseudo_cams)
    timings["surface_s"] = time.perf_counter() - t
    log(
        f"surface: {surface.mesh.n_faces} triangles, atlas {surface.atlas_width}x"
        f"{surface.atlas_height}"
    )

    t = time.perf_counter()
    used = surface.used
    pixels = build_pixel_set(
        surface.mesh,
        used,
        [f.camera for f in train.frames] + pseudo_cams,
        list(train.images) + pseudo_images,
        supersample=config.supersample,
    )
    init = initial_logits(surface, field)
    neighbours = texel_neighbours(surface)
    timings["pixels_s"] = time.perf_counter() - t

    def bar(stage: str) -> Callable[[int, int, dict[str, Any]], None]:
        return lambda i, n, info: progress(stage, i, n, info)

    t = time.perf_counter()
    texels = train_texels(
        pixels,
        surface.n_texels,
        init,
        config.texels,
        progress=bar("texels"),
        neighbours=neighbours,
        checkpointer=Checkpointer(work, "texels"),
    )
    timings["texels_s"] = time.perf_counter() - t
    atlas = FeatureAtlas.from_float(
        texels.features.reshape(surface.atlas_height, surface.atlas_width, 8), used
    )
    t = time.perf_counter()
    base_cfg = replace(config.texels, progressive=False)
    base: TexelTrainResult | None = None
    if jobs is None:
        tuned = finetune_smf(
            pixels,
            atlas.as_float().reshape(-1, 8),
            texels.master,
            texels.widths,
            used.reshape(-1),
            config.smf,
            progress=bar("smf"),
            checkpointer=Checkpointer(work, "smf"),
        )
        timings["smf_s"] = time.perf_counter() - t
    else:
        smf_inputs = {
            "pixels": pixels,
            "features": atlas.as_float().reshape(-1, 8),
            "master": texels.master,
            "widths": texels.widths,
            "alpha": used.reshape(-1),
        }
        base_inputs = (pixels, surface.n_texels, init, neighbours)
        tuned, base = _parallel_jobs(
            jobs, work, config, base_cfg, smf_inputs, base_inputs, progress, timings
        )
    meta = {
        "preset": config.preset,
        "seed": config.seed,
        "dataset": str(ds.root),
        "downscale": factor,
        "space": field.space.to_json(),
    }
    model = Representation(
        scene_type=ds.scene_type,
        mesh=surface.mesh,
        atlas=atlas,
        mlp=SlimmableMLP(texels.master, texels.widths, tuned),
        frames=all_frames,
        metadata={**meta, "procedure": "nerfhub (constrained progressive + SMF)"},
    )
    model.save(out / "model", overwrite=True)

    baseline = None
    if config.baseline:
        if base is None:
            t = time.perf_counter()
            base = train_texels(
                pixels,
                surface.n_texels,
                init,
                base_cfg,
                progress=bar("baseline"),
                neighbours=neighbours,
                checkpointer=Checkpointer(work, "baseline"),
            )
            timings["baseline_s"] = time.perf_counter() - t
        base_atlas = FeatureAtlas.from_float(
            base.features.reshape(surface.atlas_height, surface.atlas_width, 8), used
        )
        baseline = Representation(
            scene_type=ds.scene_type,
            mesh=surface.mesh,
            atlas=base_atlas,
            mlp=SlimmableMLP(base.master, base.widths),
            frames=all_frames,
            metadata={**meta, "procedure": "MobileNeRF baseline (single width 16)"},
        )
        baseline.save(out / "baseline", overwrite=True)
    timings["train_total_s"] = time.perf_counter() - t0

    t = time.perf_counter()
    report = {
        "dataset": str(ds.root),
        "scene_type": ds.scene_type,
        "preset": config.preset,
        "fingerprints": fingerprints,
        "baseline": config.baseline,
        "resolution": [cam0.width, cam0.height],
        "downscale": factor,
        "triangles": surface.mesh.n_faces,
        "atlas": [surface.atlas_width, surface.atlas_height],
        "pixels": pixels.n_pixels,
        "background_error": pixels.background_error,
        "widths": list(texels.widths),
        "timings": timings,
        "peak_memory_gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20,
        "field_history": field.history[-1:] if field.history else [],
        "texels_history": texels.history[-1:] if texels.history else [],
    }
    if "test" in {f.split for f in all_frames}:
        test = load_dataset(data_dir, splits=("test",), downscale=factor)
        every = EVAL_EVERY if ds.scene_type == "synthetic" else 1
        report["eval"] = {"model": evaluate(model, test, texels.widths, every)}
        if baseline is not None:
            report["eval"]["baseline"] = evaluate(baseline, test, baseline.widths, every)
    timings["eval_s"] = time.perf_counter() - t
    atomic_write_text(report_path, json.dumps(report, indent=1))
    return report


def baseline_job(
    inputs: tuple[Any, ...], config: TexelTrainConfig, work_dir: str, topic: str | None = None
) -> TexelTrainResult:
    """The baseline's training as a Dask task (its own checkpoint in ``work_dir``)."""
    pixels, n_texels, init, neighbours = inputs
    return train_texels(
        pixels,
        n_texels,
        init,
        config,
        progress=lambda i, n, info: report(topic, ("baseline", i, n, info)),
        neighbours=neighbours,
        checkpointer=Checkpointer(work_dir, "baseline"),
    )


def _parallel_jobs(
    jobs: Jobs,
    work: Path,
    config: TrainConfig,
    base_cfg: TexelTrainConfig,
    smf_inputs: dict[str, Any],
    base_inputs: tuple[Any, ...],
    progress: Progress,
    timings: dict[str, float],
) -> tuple[dict[tuple[int, int], MLPWeights], TexelTrainResult | None]:
    """The baseline and every SMF ``(width, bits)`` job at once on ``jobs`` (paper §3.1.2:
    each job fine-tunes its own copy of the master, so none waits for another)."""

    t = time.perf_counter()
    futures: dict[Any, tuple[Any, ...]] = {}
    if config.baseline:  # the longest job first
        shared_base = jobs.share(base_inputs)
        futures[jobs.submit(baseline_job, shared_base, base_cfg, str(work), key="baseline")] = (
            "baseline",
        )
    shared = jobs.share(smf_inputs)
    smf = smf_jobs(smf_inputs["widths"], config.smf)
    for w, d in smf:
        fut = jobs.submit(smf_job, shared, w, d, config.smf, str(work), key=f"smf-w{w}-d{d}")
        futures[fut] = ("smf", w, d)
    smf_done: dict[tuple[int, int], int] = {}
    smf_total = config.smf.steps * len(smf)

    def on_event(ev: tuple[Any, ...]) -> None:
        if ev[0] == "smf":
            smf_done[(ev[1], ev[2])] = ev[3]
            progress("smf", sum(smf_done.values()), smf_total, ev[5])
        else:
            progress("baseline", ev[1], ev[2], ev[3])

    tuned: dict[tuple[int, int], MLPWeights] = {}
    base: TexelTrainResult | None = None
    for tag, value in jobs.gather(futures, on_event):
        if tag[0] == "baseline":
            base = value
            timings["baseline_s"] = time.perf_counter() - t
        else:
            tuned[(tag[1], tag[2])] = weights_from_dict(value)
    timings["smf_s"] = time.perf_counter() - t  # wall clock of the parallel block
    return {k: tuned[k] for k in smf}, base


def _save_npz(path: Path, **arrays: Any) -> None:
    import io

    buf = io.BytesIO()
    np.savez(buf, allow_pickle=False, **{k: np.asarray(v) for k, v in arrays.items()})
    atomic_write_bytes(path, buf.getvalue())


def format_report(report: dict[str, Any]) -> str:
    lines = [
        f"scene {report['dataset']} ({report['scene_type']}, preset {report['preset']})",
        f"  triangles {report['triangles']}, atlas {report['atlas'][0]}x{report['atlas'][1]}",
    ]
    for name, value in report["timings"].items():
        lines.append(f"  {name:<14} {value:8.1f}")
    lines.append(f"  peak memory    {report['peak_memory_gb']:8.2f} GB")
    for model, scores in report.get("eval", {}).items():
        for w, s in scores.items():
            if w != "views" and not math.isnan(s["psnr_db"]):
                lines.append(
                    f"  {model:<9} width {w:>2}: PSNR {s['psnr_db']:6.2f} dB  "
                    f"SSIM {s['ssim']:.4f}  ({scores['views']} test views)"
                )
    return "\n".join(lines)
