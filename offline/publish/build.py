"""The whole offline chain for one scene: train → bake → fine-tune → profile → store.

``build_scene`` is what ``nerfhub build`` and ``nerfhub demo`` run; ``profile_stored``
alone is ``nerfhub profile`` (docs/architecture.md). Everything lives in the scene's work
folder, ``work/NAME/`` inside the store: ``train/`` (the training run: model, baseline,
checkpoints; resumable) and ``profile/`` (the evaluation memo, G-buffers, plots, the last
report). Each stage resumes after a crash or Ctrl-C: training from its checkpoints,
profiling from its memo; the catalog is published last, atomically. The independent jobs
(per width: SMF, the baseline, NSGA-II) run on a Dask cluster or local worker processes
(``offline/runtime/distributed.py``); only this process writes the store.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from nerfhub.atomic import atomic_write_text
from nerfhub.cache.schema import check_scene_name
from nerfhub.errors import InputError
from nerfhub.offline.profile.profiler import ProfileConfig, profile_scene
from nerfhub.offline.profile.results import SceneProfile
from nerfhub.offline.runtime.distributed import Jobs
from nerfhub.offline.runtime.progress import SearchProgress, StageProgress
from nerfhub.offline.scene.representation import Representation
from nerfhub.offline.train.pipeline import format_report, train_scene
from nerfhub.offline.train.presets import TrainConfig

#: the stages ``build_scene`` announces to its ``on_stage`` hook, in order
STAGES = ("train", "profile")


def scene_work(store: Path | str, name: str) -> Path:
    """The work folder of scene ``name`` in ``store`` (``InputError`` for a bad name)."""
    return Path(store) / "work" / check_scene_name(name)


def profile_report(profile: SceneProfile, catalog: dict[str, Any] | None = None) -> dict[str, Any]:
    """The ``--report`` document (issue 4's fields, and more)."""
    b = profile.baseline
    widths: dict[str, Any] = {}
    for w, wp in sorted(profile.widths.items()):
        exact_hv = wp.exact["hypervolume"] if wp.exact else None
        best = [p for p in wp.variants if p.score.psnr_db >= b.score.psnr_db]
        small = min(best, key=lambda p: p.size_bytes) if best else None
        widths[str(w)] = {
            "hypervolume": wp.hypervolume,
            "exact_hypervolume": exact_hv,
            "hypervolume_ratio": (wp.hypervolume / exact_hv) if exact_hv else None,
            "variants": len(wp.front),
            "evaluations": len(wp.evaluated),
            "generations": wp.history[-1].generation if wp.history else 0,
            "seconds": wp.seconds,
            "exact_seconds": wp.exact["seconds"] if wp.exact else None,
            "exact_front_size": len(wp.exact["front"]) if wp.exact else None,
            "exact_front": wp.exact["front"] if wp.exact else None,
            "smallest_at_baseline_quality": None
            if small is None
            else {
                "variant": small.knobs.id,
                "size_bytes": small.size_bytes,
                "psnr_db": small.score.psnr_db,
                "reduction": 1.0 - small.size_bytes / b.size_bytes,
            },
            "quality_range_db": [
                min(p.score.psnr_db for p in wp.variants),
                max(p.score.psnr_db for p in wp.variants),
            ],
            "size_range_bytes": [
                min(p.size_bytes for p in wp.variants),
                max(p.size_bytes for p in wp.variants),
            ],
        }
    smallest = profile.smallest_at(b.score.psnr_db)
    report: dict[str, Any] = {
        "views": profile.views,
        "seconds": profile.seconds,
        "widths": widths,
        "baseline": {
            "psnr_db": b.score.psnr_db,
            "psnr_gt_db": b.score.psnr_gt_db,
            "ssim": b.score.ssim,
            "size_bytes": b.size_bytes,
            "knobs": b.knobs.as_dict(),
        },
        "smallest_at_baseline_quality": None
        if smallest is None
        else {
            "variant": smallest.knobs.id,
            "width": smallest.knobs.width,
            "size_bytes": smallest.size_bytes,
            "psnr_db": smallest.score.psnr_db,
            "reduction": 1.0 - smallest.size_bytes / b.size_bytes,
        },
    }
    if catalog is not None:
        report["catalog"] = catalog
    return report


def profile_stored(
    store: Path | str,
    name: str,
    config: ProfileConfig,
    *,
    report_path: Path | str | None = None,
    progress: SearchProgress | None = None,
    log: Callable[[str], None] = print,
    provenance: Mapping[str, Any] | None = None,
    jobs: Jobs | None = None,
) -> dict[str, Any]:
    """(Re)profile a trained scene of the store, encode its variants, publish the catalog.

    The per-width jobs run on ``jobs`` when given (``profile_scene``); the catalog is
    published here, by this process alone, once every job's result is in.
    """
    from nerfhub.offline.profile.plots import plot_fronts, plot_indicators
    from nerfhub.offline.publish.publisher import publish_scene

    work = scene_work(store, name)
    model_dir, baseline_dir = work / "train" / "model", work / "train" / "baseline"
    if not (model_dir / "representation.json").exists():
        raise InputError(
            f"{store}: scene {name!r} has no trained model under {model_dir} (run nerfhub "
            f"build DATA_DIR --store {store} --name {name} first)"
        )
    has_baseline = (baseline_dir / "representation.json").exists()
    prof_dir = work / "profile"
    profile = profile_scene(
        model_dir,
        baseline_dir if has_baseline else None,
        prof_dir,
        config,
        progress=progress,
        log=log,
        jobs=jobs,
    )
    model = Representation.load(model_dir)
    baseline = Representation.load(baseline_dir) if has_baseline else None
    train_report = work / "train" / "train_report.json"
    prov: dict[str, Any] = dict(provenance or {})
    if train_report.exists():
        tr = json.loads(train_report.read_text())
        prov.setdefault("preset", tr.get("preset"))
        prov.setdefault("training_seconds", tr.get("timings", {}).get("train_total_s"))
    prov["profile_seconds"] = profile.seconds
    prov["seed"] = model.metadata.get("seed")
    entry = publish_scene(store, name, model, baseline, profile, prov)
    fronts = plot_fronts(profile, prof_dir / "fronts.png", title=name)
    inds = plot_indicators(profile, prof_dir / "indicators.png", title=name)
    report = profile_report(
        profile, {"name": name, "sha256": entry.sha256, "generation": entry.generation}
    )
    report["plots"] = {"fronts": str(fronts), "indicators": str(inds)}
    text = json.dumps(report, indent=1)
    atomic_write_text(prof_dir / "report.json", text)
    atomic_write_text(
        prof_dir / "profile.json",
        json.dumps(
            {
                "baseline": profile.baseline.to_json(),
                "widths": {str(w): wp.to_json() for w, wp in profile.widths.items()},
            }
        ),
    )
    if report_path is not None:
        atomic_write_text(report_path, text)
    return report


def build_scene(
    data_dir: Path | str,
    store: Path | str,
    name: str,
    training: TrainConfig,
    profiling: ProfileConfig,
    *,
    restart: bool = False,
    jobs: Jobs | None = None,
    report_path: Path | str | None = None,
    provenance: Mapping[str, Any] | None = None,
    train_progress: StageProgress | None = None,
    profile_progress: SearchProgress | None = None,
    log: Callable[[str], None] = print,
    on_stage: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Train ``data_dir`` into the store's work folder for ``name``, profile every width and
    publish the catalog (``profile_stored``); returns the profiling report with the
    training report under ``training`` (also written to ``report_path`` when given).

    Rerun after a crash or Ctrl-C, it resumes: training from its checkpoints (unless
    ``restart``), profiling from its memo. ``provenance`` goes into the catalog (default:
    the preset and ``data_dir``); ``on_stage`` hears each of ``STAGES`` as it starts.
    """
    work = scene_work(store, name)
    if on_stage is not None:
        on_stage("train")
    trained = train_scene(
        data_dir,
        work / "train",
        training,
        restart=restart,
        progress=train_progress,
        log=log,
        jobs=jobs,
    )
    log(format_report(trained))
    if on_stage is not None:
        on_stage("profile")
    profiled = profile_stored(
        store,
        name,
        profiling,
        report_path=report_path,
        progress=profile_progress,
        log=log,
        provenance={"preset": training.preset, "dataset": str(data_dir)}
        if provenance is None
        else provenance,
        jobs=jobs,
    )
    report = dict(profiled, training=trained)
    if report_path is not None:
        atomic_write_text(report_path, json.dumps(report, indent=1))
    return report


def format_summary(report: Mapping[str, Any]) -> str:
    """The lines ``nerfhub build``, ``profile`` and ``demo`` print at the end: the baseline,
    each width's search and its smallest variant at baseline quality, the catalog, the plots."""
    b = report["baseline"]
    lines = [f"baseline: {b['size_bytes'] / 1e6:.3f} MB, {b['psnr_db']:.2f} dB vs reference"]
    for w, r in report["widths"].items():
        ex = r["exact_hypervolume"]
        ratio = f", {r['hypervolume_ratio']:.4f} of exact" if ex else ""
        small = r["smallest_at_baseline_quality"]
        at = (
            f"; smallest at baseline quality {small['size_bytes'] / 1e6:.3f} MB "
            f"({-100 * small['reduction'] + 0.0:+.1f} %)"
            if small
            else "; none at baseline quality"
        )
        lines.append(
            f"width {w:>2}: {r['variants']} variants, {r['evaluations']} evaluated in "
            f"{r['generations']} generations, {r['seconds']:.0f} s{ratio}{at}"
        )
    s = report["smallest_at_baseline_quality"]
    if s:
        change = (
            f"{100 * s['reduction']:.1f} % smaller than"
            if s["reduction"] >= 0
            else f"{-100 * s['reduction']:.1f} % larger than"
        )
        lines.append(
            f"smallest at baseline quality: {s['variant']} {s['size_bytes'] / 1e6:.3f} "
            f"MB ({change} the baseline)"
        )
    lines.append(
        f"catalog {report['catalog']['name']} generation "
        f"{report['catalog']['generation']} ({report['catalog']['sha256'][:12]})"
    )
    lines.append(f"plots: {report['plots']['fronts']}, {report['plots']['indicators']}")
    return "\n".join(lines)
