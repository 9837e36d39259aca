"""Training the atlas features and the slimmable colour MLP through the fixed rasterization.

Constrained progressive training (paper §3.1.1, §4): the texel features (``sigmoid`` of free
logits, as MobileNeRF) and one master MLP ``11 → W → W → 3`` at the widest width are trained
on precomputed pixels (``offline/render/pixels.py``) with the reference renderer's exact pass 2
(``offline/render/shading.py``), so what we optimize is what the browser shows. The schedule
is ``offline/train/texel_schedule.py``, the compiled step and the reorder
``offline/train/texel_step.py``, the optional smoothness prior ``offline/train/smoothness.py``.

Determinism and resume: every step's random choices are seeded by its index
(``texel_schedule.sample_step``); the state after ``i`` steps is checkpointed every
``checkpoint_every`` steps and at the end, so a resumed run replays the remaining steps
exactly and ends with bit-identical parameters.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from nerfhub.errors import InputError
from nerfhub.offline.render.pixels import PixelSet, check_texel_range, psnr_from_mse
from nerfhub.offline.runtime.progress import StepProgress
from nerfhub.offline.scene.mlp import N_FEATURES, MLPWeights, weights_as_dict, weights_from_dict
from nerfhub.offline.train.checkpoint import (
    Checkpointer,
    TrainingDiverged,
    leaves,
    restore_like,
    resume,
)
from nerfhub.offline.train.smoothness import neighbour_table
from nerfhub.offline.train.texel_schedule import (
    TexelTrainConfig,
    decayed_lr,
    sample_step,
    width_weights,
)
from nerfhub.offline.train.texel_step import (
    adam_transform,
    compiled_sigmoid,
    compiled_step,
    reorder_state,
)


@dataclass(frozen=True)
class TexelTrainResult:
    features: NDArray[np.float32]  # (T, 8) sigmoid(logits) in [0, 1], not yet quantized
    logits: NDArray[np.float32]  # (T, 8) the trained free parameters
    master: MLPWeights  # hidden channels in importance order; width w = its first w
    widths: tuple[int, ...]  # the widths trained, ascending
    history: list[dict[str, Any]] = field(default_factory=list)


# -- the loop -------------------------------------------------------------------------------


def _fingerprint(config: TexelTrainConfig, n_texels: int, n_pixels: int) -> dict[str, Any]:
    cfg = {k: v for k, v in dataclasses.asdict(config).items() if k != "checkpoint_every"}
    return json.loads(json.dumps({"config": cfg, "n_texels": n_texels, "n_pixels": n_pixels}))


def _initial_state(
    n_texels: int, init_logits: NDArray[np.floating] | None, config: TexelTrainConfig
) -> dict[str, Any]:
    if init_logits is None:
        rng = np.random.default_rng([config.seed, 2**31])
        logits = (rng.standard_normal((n_texels, N_FEATURES)) * config.init_logit_std).astype(
            np.float32
        )
    else:
        logits = np.asarray(init_logits, dtype=np.float32)
        if logits.shape != (n_texels, N_FEATURES):
            raise InputError(
                f"init_logits has shape {logits.shape}, want ({n_texels}, {N_FEATURES})"
            )
        if not np.all(np.isfinite(logits)):
            raise InputError("init_logits contains NaN or infinite values")
    mlp = weights_as_dict(MLPWeights.random(config.master_width, seed=config.seed))
    return {"logits": logits, "mlp": dict(mlp)}


class LossWindow:
    """Device losses since the last flush; a flush checks them (``TrainingDiverged`` naming
    the first bad step) and summarizes them per width as history entries."""

    def __init__(self) -> None:
        self.items: list[tuple[int, str, int, Any]] = []

    def add(self, step: int, phase: str, width: int, loss: Any) -> None:
        self.items.append((step, phase, width, loss))

    def flush(self, done: int, what: str) -> list[dict[str, Any]]:
        if not self.items:
            return []
        losses = np.asarray([float(x[3]) for x in self.items], np.float64)
        bad = np.flatnonzero(~np.isfinite(losses))
        if bad.size:
            step = self.items[int(bad[0])][0]
            raise TrainingDiverged(
                f"{what} diverged at step {step}: the loss is {losses[bad[0]]} (lower the "
                "learning rate; the last checkpoint is kept)",
                step,
            )
        out = []
        for w in sorted({x[2] for x in self.items}, reverse=True):
            sel = [i for i, x in enumerate(self.items) if x[2] == w]
            mse = float(losses[sel].mean())
            phase = self.items[sel[-1]][1]
            out.append(
                {"step": done, "phase": phase, "width": w, "loss": mse, "psnr": psnr_from_mse(mse)}
            )
        self.items = []
        return out


def train_texels(
    pixels: PixelSet,
    n_texels: int,
    init_logits: NDArray[np.floating] | None,
    config: TexelTrainConfig,
    progress: StepProgress | None = None,
    neighbours: NDArray[np.integer] | None = None,
    checkpointer: Checkpointer | None = None,
) -> TexelTrainResult:
    """Constrained progressive training of the texel features and the master MLP (§3.1.1).

    Args:
        pixels: the training pixels (``pixels.build_pixel_set``).
        n_texels: T, the flat atlas size (texel indices in ``pixels`` are below it).
        init_logits: (T, 8) initial logits, or None for ``N(0, init_logit_std²)``.
        config: the schedule and optimizer settings.
        progress: called as ``progress(done, total, info)`` every ``log_every`` steps with
            ``info = {"loss", "psnr", "width", "phase"}`` of the last step's width.
        checkpointer: resume from its state when present; save every ``checkpoint_every``
            steps and at the end.

    Raises:
        TrainingDiverged: the loss became non-finite (checked every ``log_every`` steps and
            before every save, so a saved checkpoint never holds a diverged state).
        InputError: bad inputs, or a checkpoint written for another configuration.
    """
    import jax
    import jax.numpy as jnp

    check_texel_range(pixels, n_texels)
    phases = config.phases()
    total = phases[-1].stop
    reorder_at = phases[0].stop
    fingerprint = _fingerprint(config, n_texels, pixels.n_pixels)
    adam = adam_transform()

    state = _initial_state(n_texels, init_logits, config)
    start, history = 0, []
    saved = resume(
        checkpointer, fingerprint, "checkpoint was written for another configuration or data"
    )
    if saved is not None:
        start, ckpt, meta = saved
        state = {"logits": ckpt["logits"], "mlp": ckpt["mlp"]}
        history = list(meta.get("history", []))
    params = jax.tree.map(jnp.asarray, state)
    opt_f, opt_m = adam.init(params["logits"]), adam.init(params["mlp"])
    if saved is not None:
        opt_f = restore_like(opt_f, saved[1]["opt_f"])
        opt_m = restore_like(opt_m, saved[1]["opt_m"])

    step_fn = compiled_step()
    if neighbours is not None and len(neighbours) and config.smooth_weight > 0:
        pairs = np.asarray(neighbours, np.int64).reshape(-1, 2)
        if int(pairs.max()) >= n_texels or int(pairs.min()) < 0:
            raise InputError(f"neighbour pairs index texels outside 0..{n_texels - 1}")
        table = jnp.asarray(neighbour_table(pairs, n_texels))
        n_edges, smooth, prior = np.float32(len(pairs)), np.float32(config.smooth_weight), True
    else:
        table, n_edges, smooth, prior = (
            jnp.zeros((1, 1), jnp.int32),
            np.float32(1),
            np.float32(0),
            False,
        )
    features_fn = compiled_sigmoid()
    no_features = jnp.zeros((1, N_FEATURES), jnp.float32)
    window = LossWindow()
    blocks_all, dirs_all, target_all = pixels.texel_blocks, pixels.directions, pixels.target
    for step in range(start, total):
        phase = next(p for p in phases if p.start <= step < p.stop)
        if step == reorder_at:
            params, opt_m = reorder_state(params, opt_m)
        wi, idx = sample_step(
            config.seed,
            step,
            pixels.n_pixels,
            config.batch,
            len(phase.widths),
            width_weights(phase.widths, config.width_sampling),
        )
        width = phase.widths[wi]
        params, opt_f, opt_m, loss = step_fn(
            params,
            opt_f,
            opt_m,
            blocks_all[idx],
            dirs_all[idx],
            target_all[idx],
            decayed_lr(config.lr_features, config.lr_final_ratio, step, total),
            decayed_lr(config.lr_mlp, config.lr_final_ratio, step, total),
            np.float32(phase.quantized),
            features_fn(params["logits"]) if prior else no_features,
            table,
            n_edges,
            smooth,
            width=width,
            prior=prior,
        )
        window.add(step, phase.name, width, loss)
        done = step + 1
        is_save = checkpointer is not None and (
            done % config.checkpoint_every == 0 or done == total
        )
        if done % config.log_every == 0 or done == total or is_save:
            entries = window.flush(done, "texel training")
            history.extend(entries)
            if progress is not None and entries:
                last = next(e for e in entries if e["width"] == width)
                progress(done, total, {k: last[k] for k in ("loss", "psnr", "width", "phase")})
        if is_save and checkpointer is not None:
            host = jax.tree.map(np.asarray, params)
            if not all(np.all(np.isfinite(a)) for a in jax.tree.leaves(host)):
                raise TrainingDiverged(
                    f"texel training diverged by step {step}: parameters are not finite", step
                )
            checkpointer.save(
                done,
                {**host, "opt_f": leaves(opt_f), "opt_m": leaves(opt_m)},
                {"fingerprint": fingerprint, "history": history},
            )
    if total == reorder_at:  # no later phase: reorder once training is done
        params, opt_m = reorder_state(params, opt_m)

    logits = np.asarray(params["logits"], dtype=np.float32)
    if not np.all(np.isfinite(logits)):
        raise TrainingDiverged("texel training ended with non-finite features", total)
    features = (1.0 / (1.0 + np.exp(-logits.astype(np.float64)))).astype(np.float32)
    try:
        master = weights_from_dict(jax.tree.map(np.asarray, params["mlp"]))
    except InputError as exc:
        raise TrainingDiverged(f"texel training ended with a broken MLP: {exc}", total) from exc
    return TexelTrainResult(
        features=features,
        logits=logits,
        master=master,
        widths=config.trained_widths,
        history=history,
    )
