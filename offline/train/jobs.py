"""The jobs after the texels on a cluster: the baseline and every SMF job at once.

Given ``jobs`` (a Dask cluster or local worker processes, ``offline/runtime/distributed.py``),
``train_scene`` runs the baseline's training (``baseline_job``) and every ``(width, bits)``
job of selected MLP fine-tuning (``smf_job``, paper §3.1.2) in parallel; each has its own
checkpoint in the work folder and draws its random choices from ``(seed, step)``, so the
model and baseline equal the sequential loops'. Progress events from the workers are
turned back into the run's ``StageProgress`` sink.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from nerfhub.offline.runtime.distributed import Jobs, report
from nerfhub.offline.runtime.progress import StageProgress
from nerfhub.offline.scene.mlp import MLPWeights, weights_from_dict
from nerfhub.offline.train.checkpoint import Checkpointer
from nerfhub.offline.train.presets import TrainConfig
from nerfhub.offline.train.smf import smf_job, smf_jobs
from nerfhub.offline.train.texel_schedule import TexelTrainConfig
from nerfhub.offline.train.texels import TexelTrainResult, train_texels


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


def parallel_jobs(
    jobs: Jobs,
    work: Path,
    config: TrainConfig,
    base_cfg: TexelTrainConfig,
    smf_inputs: dict[str, Any],
    base_inputs: tuple[Any, ...],
    progress: StageProgress,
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
