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
``work/stages.json`` fingerprints each stage's inputs: a rerun with other settings
recomputes the first stage whose settings changed and every later one, never mixing two
runs' results.

The stages before the texels and the work folder's bookkeeping are in
``offline/train/stages.py``, the parallel jobs in ``offline/train/jobs.py``; this
module runs them in order, then writes the representations and the report.
"""

from __future__ import annotations

import json
import math
import resource
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from nerfhub.atomic import atomic_write_text
from nerfhub.errors import InputError
from nerfhub.offline.data.dataset import SceneDataset
from nerfhub.offline.data.load import load_dataset
from nerfhub.offline.render.metrics import psnr, ssim
from nerfhub.offline.render.pixels import build_pixel_set
from nerfhub.offline.render.reference import SceneRenderer
from nerfhub.offline.runtime.distributed import Jobs
from nerfhub.offline.runtime.progress import StageProgress
from nerfhub.offline.scene.atlas import FeatureAtlas
from nerfhub.offline.scene.mlp import SlimmableMLP
from nerfhub.offline.scene.representation import Representation
from nerfhub.offline.train.checkpoint import Checkpointer
from nerfhub.offline.train.jobs import parallel_jobs
from nerfhub.offline.train.presets import TrainConfig
from nerfhub.offline.train.smf import finetune_smf
from nerfhub.offline.train.space import space_for
from nerfhub.offline.train.stage_scores import stage_scores
from nerfhub.offline.train.stages import (
    initial_logits,
    stage_field,
    stage_fingerprints,
    stage_pseudo,
    stage_surface,
    sync_work,
)
from nerfhub.offline.train.surface import texel_neighbours
from nerfhub.offline.train.texels import TexelTrainResult, train_texels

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
    progress: StageProgress | None = None,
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
    header = load_dataset(data_dir, load_images=False)
    fingerprints = stage_fingerprints(Path(data_dir), config, header.scene_type)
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

    factor = downscale_for(header, config)
    target = config.synthetic_width if header.scene_type == "synthetic" else config.forward_width
    if target is not None and target > header.width:
        log(
            f"{data_dir}: images are {header.width}×{header.height}, smaller than the "
            f"preset's {target} px width: training at their own resolution"
        )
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
    field = stage_field(work, space, ds, config, progress)
    timings["field_s"] = time.perf_counter() - t
    t = time.perf_counter()
    pseudo_cams, pseudo_images = stage_pseudo(work, field, ds, config, progress)
    timings["pseudo_s"] = time.perf_counter() - t
    t = time.perf_counter()
    surface = stage_surface(work, field, ds, config, pseudo_cams)
    timings["surface_s"] = time.perf_counter() - t
    log(
        f"surface: {surface.mesh.n_faces} triangles, atlas {surface.atlas_width}x"
        f"{surface.atlas_height}, {surface.patch}×{surface.patch}-texel patches "
        f"({surface.layout.texels_per_face} texels per triangle)"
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
        tuned, base = parallel_jobs(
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
        patch=surface.patch,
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
            patch=surface.patch,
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
        "patch": surface.patch,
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
        split = test.split("test")
        assert split.images is not None
        picked = range(0, len(split.frames), every)
        report["eval"]["stages"] = stage_scores(
            field,
            surface,
            init,
            [split.frames[k].camera for k in picked],
            [split.images[k] for k in picked],
            config.supersample,
        )
        if baseline is not None:
            report["eval"]["baseline"] = evaluate(baseline, test, baseline.widths, every)
    timings["eval_s"] = time.perf_counter() - t
    atomic_write_text(report_path, json.dumps(report, indent=1))
    return report


def format_report(report: dict[str, Any]) -> str:
    lines = [
        f"scene {report['dataset']} ({report['scene_type']}, preset {report['preset']})",
        f"  triangles {report['triangles']}, atlas {report['atlas'][0]}x{report['atlas'][1]}, "
        f"{report.get('patch', 1)}-texel patches",
    ]
    for name, value in report["timings"].items():
        lines.append(f"  {name:<14} {value:8.1f}")
    lines.append(f"  peak memory    {report['peak_memory_gb']:8.2f} GB")
    stages = report.get("eval", {}).get("stages")
    if stages:
        lines.append(
            f"  field volume render PSNR {stages['field_psnr_db']:6.2f} dB, mesh with the "
            f"field's colours {stages['bake_psnr_db']:6.2f} dB ({stages['views']} test views)"
        )
    for model, scores in report.get("eval", {}).items():
        if model == "stages":
            continue
        for w, s in scores.items():
            if w != "views" and not math.isnan(s["psnr_db"]):
                lines.append(
                    f"  {model:<9} width {w:>2}: PSNR {s['psnr_db']:6.2f} dB  "
                    f"SSIM {s['ssim']:.4f}  ({scores['views']} test views)"
                )
    return "\n".join(lines)
