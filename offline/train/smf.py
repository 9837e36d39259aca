"""Selected MLP fine-tuning (SMF, paper §3.1.2): one MLP per (width, bit depth ≤ D).

Truncating the atlas bytes to their top ``d`` bits (``atlas.truncate_bits``) cuts the
download but perturbs the features; the paper mitigates the loss by fine-tuning the MLP on
the truncated features, for the small bit depths ``1..D`` only (D = 4, paper §4: the gain
is below 0.1 dB past it). For every ``d`` and every served width ``w`` we fine-tune a copy of
``master.sliced(w)`` — the features and the geometry stay fixed — through the same pass 2
as training (``offline/render/shading.py``), on the truncated atlas exactly as the viewer decodes
it (``FeatureAtlas.from_float`` → ``truncate_bits`` → ``as_float``).

Jobs run in the order ``d = 1..D``, then widths ascending; job ``(w, d)``'s step ``i`` draws
its batch from ``numpy.random.default_rng([seed, w, d, i])``, so a run resumed from a
checkpoint gives the same MLPs as an uninterrupted one. Each job starts from
``master.sliced(w)`` with a fresh Adam state, so the jobs are independent: ``only`` runs a
subset of them, and ``smf_job`` runs one as a Dask task with its own checkpoint
(``offline/runtime/distributed.py``) — the same MLP as in the sequential loop.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from nerfhub.errors import InputError
from nerfhub.offline.render.pixels import PixelSet, check_texel_range, pixel_psnr, render_pixels
from nerfhub.offline.runtime.distributed import report
from nerfhub.offline.runtime.progress import StepProgress
from nerfhub.offline.scene.atlas import FeatureAtlas, truncate_bits
from nerfhub.offline.scene.mlp import N_FEATURES, MLPWeights, weights_as_dict, weights_from_dict
from nerfhub.offline.train.checkpoint import (
    Checkpointer,
    TrainingDiverged,
    leaves,
    restore_like,
    resume,
)
from nerfhub.offline.train.texel_schedule import decayed_lr
from nerfhub.offline.train.texel_step import ADAM_B1, ADAM_B2, ADAM_EPS
from nerfhub.offline.train.texels import LossWindow


@dataclass(frozen=True)
class SMFConfig:
    """Settings of ``finetune_smf`` (paper §3.1.2, §4)."""

    #: D: fine-tune for bit depths 1..D (the paper's D = 4).
    max_bits: int = 4
    #: Adam steps per (width, bit depth).
    steps: int = 500
    #: Adam learning rate at each job's first step (fresh Adam state per job).
    lr: float = 1e-3
    #: the learning rate decays exponentially to this fraction over each job.
    lr_final_ratio: float = 0.1
    #: pixels per step, drawn uniformly with replacement.
    batch: int = 8192
    #: seed of every step's sampling.
    seed: int = 0
    #: steps (counted over all jobs) between checkpoints; each job's end is always saved.
    checkpoint_every: int = 500
    #: steps between divergence checks and progress reports (and each job's end).
    log_every: int = 100

    def __post_init__(self) -> None:
        if not 1 <= int(self.max_bits) <= 8:
            raise InputError(f"max_bits must be 1..8, got {self.max_bits}")
        for name in ("steps", "seed"):
            if int(getattr(self, name)) < 0:
                raise InputError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("batch", "checkpoint_every", "log_every"):
            if int(getattr(self, name)) < 1:
                raise InputError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("lr", "lr_final_ratio"):
            value = float(getattr(self, name))
            if not (np.isfinite(value) and value > 0):
                raise InputError(f"{name} must be positive and finite, got {value}")


def truncated_features(
    features: NDArray[np.floating], alpha: NDArray[np.bool_] | None, bits: int
) -> NDArray[np.float32]:
    """(T, 8) features as the viewer reads them from the atlas truncated to ``bits`` bits.

    ``features`` in [0, 1] are quantized like ``FeatureAtlas.from_float`` (already
    quantized values are kept exactly), then truncated by ``atlas.truncate_bits`` (the
    opaque texels' feature 0 never becomes 0). ``alpha`` (T,) defaults to all opaque, which
    gives the same values on every texel a pixel set can reference (the rasterizer discards
    transparent ones).
    """
    f = np.asarray(features)
    if f.ndim != 2 or f.shape[1] != N_FEATURES:
        raise InputError(f"features must be (T, {N_FEATURES}), got shape {f.shape}")
    if not np.all(np.isfinite(f)):
        raise InputError("features contain NaN or infinite values")
    a = np.ones(f.shape[0], bool) if alpha is None else np.asarray(alpha, dtype=bool)
    if a.shape != (f.shape[0],):
        raise InputError(f"alpha must be ({f.shape[0]},), got shape {a.shape}")
    atlas = FeatureAtlas.from_float(f[None], a[None])
    return truncate_bits(atlas, bits).as_float().reshape(-1, N_FEATURES)


# -- the compiled step ---------------------------------------------------------------------


def _step_impl(
    params: dict[str, Any], opt: Any, table: Any, blocks: Any, dirs: Any, target: Any, lr: Any
) -> tuple[dict[str, Any], Any, Any]:
    """One Adam step of a width's MLP on a fixed (truncated) feature table."""
    import jax
    import jax.numpy as jnp
    import optax

    from nerfhub.offline.render.shading import gather_block_features, shade_pixels

    def loss_fn(p: dict[str, Any]) -> Any:
        feats, cov = gather_block_features(jnp, table, blocks)
        rgb = shade_pixels(jnp, feats, dirs, cov.astype(jnp.float32), p)
        return jnp.mean((rgb - target) ** 2)

    loss, grads = jax.value_and_grad(loss_fn)(params)
    updates, opt = optax.scale_by_adam(b1=ADAM_B1, b2=ADAM_B2, eps=ADAM_EPS).update(grads, opt)
    return jax.tree.map(lambda p, u: p - lr * u, params, updates), opt, loss


_STEP: Any = None


def _smf_step() -> Any:
    global _STEP
    if _STEP is None:
        import jax

        _STEP = jax.jit(_step_impl, donate_argnums=(0, 1))
    return _STEP


def _adam_init(params: dict[str, Any]) -> Any:
    import optax

    return optax.scale_by_adam(b1=ADAM_B1, b2=ADAM_B2, eps=ADAM_EPS).init(params)


# -- the jobs ------------------------------------------------------------------------------


def _key(width: int, bits: int) -> str:
    return f"w{width}_d{bits}"


def _digest(*arrays: NDArray) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def finetune_smf(
    pixels: PixelSet,
    features: NDArray[np.floating],
    master: MLPWeights,
    widths: Sequence[int],
    alpha: NDArray[np.bool_],
    config: SMFConfig,
    progress: StepProgress | None = None,
    checkpointer: Checkpointer | None = None,
    only: Sequence[tuple[int, int]] | None = None,
) -> dict[tuple[int, int], MLPWeights]:
    """Fine-tune ``master.sliced(w)`` on the ``d``-bit atlas for every width and d ≤ D.

    Args:
        pixels: the training pixels.
        features: (T, 8) the trained features in [0, 1] (quantized to bytes here).
        master: the slimmable master MLP (hidden channels in importance order).
        widths: the served widths, each at most ``master.width``.
        alpha: (T,) binary opacity of the flat atlas.
        config: steps, learning rate, batch, seed, D.
        progress: ``progress(done, total, {"width", "bits", "loss", "psnr"})``.
        checkpointer: resume from it when it holds a state; save regularly.
        only: run just these ``(width, bits)`` jobs (each gives what the full run gives).

    Returns:
        ``{(width, bits): MLPWeights}`` for bits 1..D — ``SlimmableMLP.finetuned`` (for
        ``only``'s jobs when given).
    """
    import jax
    import jax.numpy as jnp

    ws = tuple(sorted({int(w) for w in widths}))
    if not ws or ws[0] < 1 or ws[-1] > master.width:
        raise InputError(f"widths {tuple(widths)} must lie in 1..{master.width}")
    jobs = [(w, d) for d in range(1, config.max_bits + 1) for w in ws]
    if only is not None:
        unknown = set(only) - set(jobs)
        if unknown:
            raise InputError(f"SMF jobs {sorted(unknown)} are not among {jobs}")
        jobs = [j for j in jobs if j in set(only)]
    bits = sorted({d for _, d in jobs} | {config.max_bits})
    tables = {d: truncated_features(features, alpha, d) for d in bits}
    check_texel_range(pixels, tables[config.max_bits].shape[0])
    per, total = config.steps, config.steps * len(jobs)
    fingerprint = json.loads(
        json.dumps(
            {
                "config": {k: v for k, v in asdict(config).items() if k != "checkpoint_every"},
                "widths": list(ws),
                **({} if only is None else {"jobs": [list(j) for j in jobs]}),
                "n_pixels": pixels.n_pixels,
                "data": _digest(tables[config.max_bits], *weights_as_dict(master).values()),
            }
        )
    )

    done_mlps: dict[str, dict[str, Any]] = {}
    start, current = 0, None
    saved = resume(
        checkpointer, fingerprint, "SMF checkpoint was written for another configuration or model"
    )
    if saved is not None:
        start, state, _ = saved
        done_mlps = dict(state.get("done", {}))
        current = state.get("current")

    step_fn = _smf_step()
    for j, (w, d) in enumerate(jobs):
        if per == 0:
            done_mlps[_key(w, d)] = weights_as_dict(master.sliced(w))
            continue
        if (j + 1) * per <= start:
            continue  # finished before the checkpoint: its MLP is in done_mlps
        params = jax.tree.map(jnp.asarray, weights_as_dict(master.sliced(w)))
        opt = _adam_init(params)
        first = max(start - j * per, 0)
        if first > 0 and current is not None:
            params = jax.tree.map(jnp.asarray, current["mlp"])
            opt = restore_like(opt, current["opt"])
        table = jnp.asarray(tables[d])
        window = LossWindow()
        for i in range(first, per):
            rng = np.random.default_rng([config.seed, w, d, i])
            idx = rng.integers(0, pixels.n_pixels, size=config.batch)
            params, opt, loss = step_fn(
                params,
                opt,
                table,
                pixels.texel_blocks[idx],
                pixels.directions[idx],
                pixels.target[idx],
                decayed_lr(config.lr, config.lr_final_ratio, i, per),
            )
            window.add(j * per + i, f"smf-{w}:{d}", w, loss)
            done = j * per + i + 1
            end = i + 1 == per
            is_save = checkpointer is not None and (done % config.checkpoint_every == 0 or end)
            if (i + 1) % config.log_every == 0 or end or is_save:
                (entry,) = window.flush(done, f"SMF (width {w}, {d} bits)")
                if progress is not None:
                    info = {"width": w, "bits": d, "loss": entry["loss"], "psnr": entry["psnr"]}
                    progress(done, total, info)
            if not (end or is_save):
                continue
            host = jax.tree.map(np.array, params)  # copies: the buffers are donated
            if end:
                done_mlps[_key(w, d)] = host
            if is_save and checkpointer is not None:
                cur = None if end else {"mlp": host, "opt": leaves(opt)}
                checkpointer.save(
                    done,
                    {"done": dict(done_mlps), "current": cur},
                    {"fingerprint": fingerprint},
                )

    out: dict[tuple[int, int], MLPWeights] = {}
    for w, d in jobs:
        try:
            out[(w, d)] = weights_from_dict(done_mlps[_key(w, d)])
        except InputError as exc:
            raise TrainingDiverged(f"SMF ({w}, {d} bits) ended non-finite: {exc}", total) from exc
    return out


def smf_jobs(widths: Sequence[int], config: SMFConfig) -> list[tuple[int, int]]:
    """The independent ``(width, bits)`` jobs of ``finetune_smf``, in its order."""
    ws = sorted({int(w) for w in widths})
    return [(w, d) for d in range(1, config.max_bits + 1) for w in ws]


def smf_job(
    inputs: dict[str, Any],
    width: int,
    bits: int,
    config: SMFConfig,
    work_dir: str,
    topic: str | None = None,
) -> dict[str, NDArray]:
    """One ``(width, bits)`` job as a Dask task: resumes from (and saves to) its own
    checkpoint ``work_dir/smf-wW-dD.ckpt.npz``, reports ``("smf", w, d, done, total,
    info)`` events, returns the MLP's arrays (``weights_as_dict``).

    ``inputs``: ``pixels``, ``features``, ``master``, ``widths``, ``alpha`` of
    ``finetune_smf``.
    """

    def progress(done: int, total: int, info: dict[str, Any]) -> None:
        report(topic, ("smf", width, bits, done, total, info))

    out = finetune_smf(
        inputs["pixels"],
        inputs["features"],
        inputs["master"],
        inputs["widths"],
        inputs["alpha"],
        config,
        progress=progress,
        checkpointer=Checkpointer(work_dir, f"smf-{_key(width, bits)}"),
        only=[(width, bits)],
    )
    return weights_as_dict(out[(width, bits)])


def smf_gains(
    pixels: PixelSet,
    features: NDArray[np.floating],
    master: MLPWeights,
    tuned: dict[tuple[int, int], MLPWeights],
    widths: Sequence[int],
    alpha: NDArray[np.bool_] | None = None,
) -> dict[tuple[int, int], tuple[float, float]]:
    """``{(w, d): (psnr_plain, psnr_tuned)}`` on ``pixels`` for every tuned (w, d).

    PSNR over all pixels of the set together (``pixels.pixel_psnr``); "plain" renders the
    ``d``-bit atlas with ``master.sliced(w)``, "tuned" with the SMF MLP.
    """
    out: dict[tuple[int, int], tuple[float, float]] = {}
    tables: dict[int, NDArray[np.float32]] = {}
    for w, d in sorted(tuned):
        if w not in {int(x) for x in widths}:
            continue
        if d not in tables:
            tables[d] = truncated_features(features, alpha, d)
        plain = pixel_psnr(render_pixels(pixels, tables[d], master.sliced(w)), pixels.target)
        fine = pixel_psnr(render_pixels(pixels, tables[d], tuned[(w, d)]), pixels.target)
        out[(w, d)] = (plain, fine)
    return out
