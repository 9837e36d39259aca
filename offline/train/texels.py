"""Training the atlas features and the slimmable colour MLP through the fixed rasterization.

Constrained progressive training (paper §3.1.1, §4): the texel features (``sigmoid`` of free
logits, as MobileNeRF) and one master MLP ``11 → W → W → 3`` at the widest width are trained
on precomputed pixels (``offline/render/pixels.py``) with the reference renderer's exact pass 2
(``offline/render/shading.py``), so what we optimize is what the browser shows.

Schedule (``TexelTrainConfig.phases``), for widths ``16 < 32 < 48 < 64``:

1. ``widest``: the widest MLP alone for ``steps_widest`` steps;
2. the hidden channels are put in importance order (``mlp.reorder_hidden``: L1 norm of the
   outgoing weights, the NeRFHub prototype's rule), so a prefix of width ``w`` is the ``w``
   most important channels (paper §3.1.1: "keeps the most important r×L channels");
3. ``join-48``, ``join-32``, ``join-16``: the narrower widths join one at a time, from wide
   to narrow, ``steps_per_width`` steps each; every step samples ONE width uniformly from
   the active set and trains the prefix ``w0[:, :w], b0[:w], w1[:w, :w], b1[:w], w2[:w]``
   of the shared master weights;
4. ``quantized``: ``steps_final`` more steps sampling all widths, with the features
   straight-through quantized to 8 bits exactly as the atlas stores them (paper §4:
   "continuing the last phase of progressive training that randomly samples model width in
   binarized training").

``progressive=False`` is the MobileNeRF-procedure baseline: one width (``widths[0]``),
``steps_widest`` continuous then ``steps_final`` quantized steps.

Optimizer: Adam (β = 0.9, 0.999, ε = 1e-8) on the logits and on the MLP, with separate
learning rates decayed exponentially to ``lr_final_ratio`` of their start over the whole run.
At the reorder, the MLP's Adam moments are permuted with the very permutation applied to
its weights: Adam is elementwise, so the permuted run is the unpermuted one relabelled —
nothing is reset and no statistics are lost.

Determinism and resume: every random choice of step ``i`` (the width, the batch) comes from
``numpy.random.default_rng([seed, i])`` (``sample_step``); the state after ``i`` steps is
checkpointed every ``checkpoint_every`` steps and at the end, so a resumed run replays the
remaining steps exactly and ends with bit-identical parameters.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from nerfhub.errors import InputError
from nerfhub.offline.render.pixels import PixelSet, check_texel_range, psnr_from_mse
from nerfhub.offline.scene.mlp import N_FEATURES, MLPWeights, weights_as_dict, weights_from_dict
from nerfhub.offline.train.checkpoint import Checkpointer, TrainingDiverged, leaves, restore_like

#: Adam's constants (fixed so the compiled steps never depend on the configuration).
ADAM_B1, ADAM_B2, ADAM_EPS = 0.9, 0.999, 1e-8

Progress = Callable[[int, int, dict[str, Any]], None]


@dataclass(frozen=True)
class Phase:
    """A run of steps sharing the active widths (widest first) and the quantization."""

    name: str
    start: int
    stop: int
    widths: tuple[int, ...]
    quantized: bool


@dataclass(frozen=True)
class TexelTrainConfig:
    """Settings of ``train_texels`` (paper §3.1.1, §4)."""

    #: MLP widths the model serves (M = 4, N = 16 in paper §4); the largest is the master.
    widths: tuple[int, ...] = (16, 32, 48, 64)
    #: constrained progressive training; False = the MobileNeRF baseline at ``widths[0]``.
    progressive: bool = True
    #: steps training the widest MLP alone (the baseline: its only width) before the reorder.
    steps_widest: int = 3000
    #: steps after each narrower width joins (progressive only).
    steps_per_width: int = 1000
    #: final steps with straight-through 8-bit features, sampling all active widths.
    steps_final: int = 1000
    #: pixels per step, drawn uniformly with replacement from the pixel set.
    batch: int = 8192
    #: Adam learning rate of the feature logits at step 0.
    lr_features: float = 0.05
    #: Adam learning rate of the MLP weights at step 0.
    lr_mlp: float = 3e-3
    #: both learning rates decay exponentially to this fraction of their start at the end.
    lr_final_ratio: float = 0.1
    #: seed of the MLP initialization, of the initial logits and of every step's sampling.
    seed: int = 0
    #: standard deviation of the random initial logits when none are given.
    init_logit_std: float = 0.5
    #: steps between checkpoints (when a checkpointer is given); the end is always saved.
    checkpoint_every: int = 500
    #: steps between history entries, progress reports and divergence checks.
    log_every: int = 100
    #: how each step picks its width among the active ones: "uniform" (the paper's random
    #: sampling) or "inverse" (probability ∝ 1/width: the narrow widths, which join last
    #: and have the least capacity, get more of the steps)
    width_sampling: str = "uniform"
    #: weight of the neighbour-smoothness prior: mean squared feature difference between
    #: texels of adjacent triangles (0 = off; needs ``neighbours`` in ``train_texels``).
    #: It fills in texels few training pixels see and removes speckle in novel views.
    smooth_weight: float = 0.0

    def __post_init__(self) -> None:
        widths = tuple(sorted({int(w) for w in self.widths}))
        if not widths or widths[0] < 1:
            raise InputError(f"widths must be positive integers, got {self.widths}")
        object.__setattr__(self, "widths", widths)
        for name in ("steps_widest", "steps_per_width", "steps_final", "seed"):
            if int(getattr(self, name)) < 0:
                raise InputError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("batch", "checkpoint_every", "log_every"):
            if int(getattr(self, name)) < 1:
                raise InputError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("lr_features", "lr_mlp", "lr_final_ratio"):
            value = float(getattr(self, name))
            if not (np.isfinite(value) and value > 0):
                raise InputError(f"{name} must be positive and finite, got {value}")
        if self.width_sampling not in ("uniform", "inverse"):
            raise InputError(
                f"width_sampling must be uniform or inverse, got {self.width_sampling!r}"
            )
        if not (np.isfinite(self.smooth_weight) and self.smooth_weight >= 0):
            raise InputError(f"smooth_weight must be >= 0, got {self.smooth_weight}")
        if not (np.isfinite(self.init_logit_std) and self.init_logit_std >= 0):
            raise InputError(f"init_logit_std must be >= 0, got {self.init_logit_std}")

    @property
    def master_width(self) -> int:
        return self.widths[-1] if self.progressive else self.widths[0]

    @property
    def trained_widths(self) -> tuple[int, ...]:
        """The widths the result serves, ascending."""
        return self.widths if self.progressive else (self.widths[0],)

    def phases(self) -> tuple[Phase, ...]:
        """The schedule; the hidden channels are reordered when the first phase ends."""
        out: list[Phase] = []
        at = 0

        def add(name: str, n: int, widths: tuple[int, ...], quantized: bool = False) -> None:
            nonlocal at
            out.append(Phase(name, at, at + n, widths, quantized))
            at += n

        if not self.progressive:
            add("single", self.steps_widest, (self.widths[0],))
            add("quantized", self.steps_final, (self.widths[0],), True)
            return tuple(out)
        desc = self.widths[::-1]
        add("widest", self.steps_widest, desc[:1])
        for k in range(1, len(desc)):
            add(f"join-{desc[k]}", self.steps_per_width, desc[: k + 1])
        add("quantized", self.steps_final, desc, True)
        return tuple(out)

    @property
    def total_steps(self) -> int:
        return self.phases()[-1].stop


@dataclass(frozen=True)
class TexelTrainResult:
    features: NDArray[np.float32]  # (T, 8) sigmoid(logits) in [0, 1], not yet quantized
    logits: NDArray[np.float32]  # (T, 8) the trained free parameters
    master: MLPWeights  # hidden channels in importance order; width w = its first w
    widths: tuple[int, ...]  # the widths trained, ascending
    history: list[dict[str, Any]] = field(default_factory=list)


def sample_step(
    seed: int,
    step: int,
    n_pixels: int,
    batch: int,
    n_active: int,
    weights: NDArray[np.floating] | None = None,
) -> tuple[int, NDArray[np.int64]]:
    """Step ``step``'s random choices: the index of its width in the active set (uniform,
    or with probabilities ``weights``), and its batch."""
    rng = np.random.default_rng([int(seed), int(step)])
    if weights is None:
        width_index = int(rng.integers(n_active))
    else:
        p = np.asarray(weights, np.float64)
        width_index = int(np.searchsorted(np.cumsum(p / p.sum()), rng.random(), side="right"))
        width_index = min(width_index, n_active - 1)
    return width_index, rng.integers(0, n_pixels, size=batch)


def width_weights(widths: tuple[int, ...], rule: str) -> NDArray[np.float64] | None:
    """Sampling probabilities of the active widths: None (uniform) or ∝ 1/width."""
    if rule == "uniform" or len(widths) == 1:
        return None
    w = 1.0 / np.asarray(widths, np.float64)
    return w / w.sum()


def decayed_lr(lr: float, ratio: float, step: int, total: int) -> np.float32:
    """Exponential decay from ``lr`` at step 0 to ``lr · ratio`` at step ``total``."""
    return np.float32(lr * ratio ** (step / max(total, 1)))


# -- the compiled step -----------------------------------------------------------------------


def _adam() -> Any:
    import optax

    return optax.scale_by_adam(b1=ADAM_B1, b2=ADAM_B2, eps=ADAM_EPS)


def slice_mlp(mlp: dict[str, Any], width: int) -> dict[str, Any]:
    """The width-``w`` prefix of a master MLP pytree (``MLPWeights.sliced`` for JAX)."""
    return {
        "w0": mlp["w0"][:, :width],
        "b0": mlp["b0"][:width],
        "w1": mlp["w1"][:width, :width],
        "b1": mlp["b1"][:width],
        "w2": mlp["w2"][:width, :],
        "b2": mlp["b2"],
    }


def quantize_ste(features: Any, quant: Any) -> Any:
    """8-bit straight-through features when ``quant`` is 1, unchanged (exactly) when 0.

    The forward value is the atlas' byte ``round(f · 255) / 255`` with feature 0 at least
    1/255 (every sampled texel is opaque, ``atlas.FeatureAtlas.from_float``); the gradient
    is the identity's.
    """
    import jax
    import jax.numpy as jnp

    q = jnp.round(features * 255.0)
    q = jnp.concatenate([jnp.maximum(q[..., :1], 1.0), q[..., 1:]], axis=-1) / 255.0
    return features + quant * jax.lax.stop_gradient(q - features)


def batch_loss(
    params: dict[str, Any], blocks: Any, dirs: Any, target: Any, quant: Any, width: int
) -> Any:
    """MSE of the reference renderer's pass 2 on a batch at MLP width ``width``.

    Equal to ``shading.gather_block_features`` on ``sigmoid(logits)`` followed by
    ``shading.shade_pixels``; the sigmoid is applied to the gathered rows only.
    """
    import jax
    import jax.numpy as jnp

    from nerfhub.offline.render.shading import shade_pixels

    covered = blocks >= 0
    safe = jnp.where(covered, blocks, 0)
    f = quantize_ste(jax.nn.sigmoid(params["logits"][safe]), quant)
    feats = (f * covered[..., None]).mean(axis=-2)
    cov = covered.mean(axis=-1, dtype=jnp.float32)
    rgb = shade_pixels(jnp, feats, dirs, cov, slice_mlp(params["mlp"], width))
    return jnp.mean((rgb - target) ** 2)


def smoothness(logits: Any, edges: Any) -> Any:
    """Mean squared difference of the features of adjacent texels, ``edges`` (E, 2).

    Its gradient is ``smoothness_grad``, which training uses instead of autodiff."""
    import jax
    import jax.numpy as jnp

    f = jax.nn.sigmoid(logits)
    return jnp.mean((f[edges[:, 0]] - f[edges[:, 1]]) ** 2)


def neighbour_table(edges: NDArray[np.integer], n_texels: int) -> NDArray[np.int32]:
    """Each texel's neighbours, (T, K) with K the largest degree (3 with one texel per
    triangle), padded with the texel itself (a zero difference): every pair of ``edges``
    appears once from each end."""
    e = np.asarray(edges, np.int64).reshape(-1, 2)
    src = np.concatenate([e[:, 0], e[:, 1]])
    dst = np.concatenate([e[:, 1], e[:, 0]])
    order = np.argsort(src, kind="stable")
    src, dst = src[order], dst[order]
    degree = np.bincount(src, minlength=n_texels)
    k = max(int(degree.max()) if degree.size else 0, 1)
    table = np.repeat(np.arange(n_texels, dtype=np.int64)[:, None], k, axis=1)
    first = np.cumsum(degree) - degree
    table[src, np.arange(len(src)) - first[src]] = dst
    return table.astype(np.int32)


def smoothness_grad(features: Any, table: Any, n_edges: Any) -> Any:
    """The gradient of ``smoothness(logits, edges)`` with respect to the logits, from the
    features ``sigmoid(logits)``, ``table = neighbour_table(edges)`` and ``n_edges``.

    d/df_i of (1 / 8E) Σ_pairs |f_a − f_b|² is (2 / 8E) Σ_{j ∈ N(i)} (f_i − f_j), a sum
    over the texel's own row of the table, then the sigmoid's chain rule: gathers only, one
    per column of the table. On XLA's CPU, autodiff's form (a scatter-add of 2E rows, the
    sigmoid fused into every gather) costs most of a step (``make bench-texels``);
    ``features`` must come computed (an argument, not an expression of the logits) for the
    gathers to stay cheap.
    """
    import jax.numpy as jnp

    k = table.shape[1]
    near = sum(jnp.take(features, table[:, j], axis=0) for j in range(k))
    g = (2.0 / (N_FEATURES * n_edges)) * (k * features - near)
    return g * features * (1.0 - features)


def _step_impl(
    params: dict[str, Any],
    opt_f: Any,
    opt_m: Any,
    blocks: Any,
    dirs: Any,
    target: Any,
    lr_f: Any,
    lr_m: Any,
    quant: Any,
    features: Any,
    table: Any,
    n_edges: Any,
    smooth: Any,
    *,
    width: int,
    prior: bool,
) -> tuple[dict[str, Any], Any, Any, Any]:
    """One Adam step on a batch at MLP width ``width`` (static: one compile per width) of
    the photometric MSE plus ``smooth`` × the smoothness prior when ``prior`` (static;
    ``features`` is ``sigmoid`` of the logits, computed by the caller).

    The returned loss is the photometric MSE alone (what PSNR is computed from)."""
    import jax

    loss, grads = jax.value_and_grad(batch_loss)(params, blocks, dirs, target, quant, width)
    if prior:
        grads = {
            "logits": grads["logits"] + smooth * smoothness_grad(features, table, n_edges),
            "mlp": grads["mlp"],
        }
    adam = _adam()
    up_f, opt_f = adam.update(grads["logits"], opt_f)
    up_m, opt_m = adam.update(grads["mlp"], opt_m)
    new = {
        "logits": params["logits"] - lr_f * up_f,
        "mlp": jax.tree.map(lambda p, u: p - lr_m * u, params["mlp"], up_m),
    }
    return new, opt_f, opt_m, loss


_STEP: Any = None


def _train_step() -> Any:
    """The jitted step, compiled once per (static) width and batch shape."""
    global _STEP
    if _STEP is None:
        import jax

        _STEP = jax.jit(_step_impl, static_argnames=("width", "prior"), donate_argnums=(0, 1, 2))
    return _STEP


_FEATURES: Any = None


def _features() -> Any:
    """The jitted ``sigmoid`` of the logits (its own computation: see ``smoothness_grad``)."""
    global _FEATURES
    if _FEATURES is None:
        import jax

        _FEATURES = jax.jit(jax.nn.sigmoid)
    return _FEATURES


# -- reorder ------------------------------------------------------------------------------


def hidden_permutations(
    mlp: MLPWeights | dict[str, Any],
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """The permutations ``mlp.reorder_hidden`` applies to hidden layers 1 and 2.

    Importance = L1 norm of a channel's outgoing weights (rows of w1, rows of w2).
    """
    tree = weights_as_dict(mlp) if isinstance(mlp, MLPWeights) else mlp
    w1, w2 = np.asarray(tree["w1"], np.float32), np.asarray(tree["w2"], np.float32)
    p1 = np.argsort(-np.abs(w1).sum(axis=1), kind="stable")
    p2 = np.argsort(-np.abs(w2).sum(axis=1), kind="stable")
    return p1, p2


def permute_hidden(tree: dict[str, Any], p1: NDArray, p2: NDArray) -> dict[str, Any]:
    """Apply hidden-layer permutations to an MLP-shaped pytree (weights or Adam moments)."""
    return {
        "w0": tree["w0"][:, p1],
        "b0": tree["b0"][p1],
        "w1": tree["w1"][p1][:, p2],
        "b1": tree["b1"][p2],
        "w2": tree["w2"][p2],
        "b2": tree["b2"],
    }


def _reorder(params: dict[str, Any], opt_m: Any) -> tuple[dict[str, Any], Any]:
    import jax.numpy as jnp

    p1, p2 = hidden_permutations(params["mlp"])
    mlp = {k: jnp.asarray(v) for k, v in permute_hidden(params["mlp"], p1, p2).items()}
    opt_m = opt_m._replace(mu=permute_hidden(opt_m.mu, p1, p2), nu=permute_hidden(opt_m.nu, p1, p2))
    return {"logits": params["logits"], "mlp": mlp}, opt_m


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
    progress: Progress | None = None,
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
    adam = _adam()

    state = _initial_state(n_texels, init_logits, config)
    start, history = 0, []
    saved = checkpointer.load() if checkpointer is not None else None
    if saved is not None:
        start, ckpt, meta = saved
        if meta.get("fingerprint") != fingerprint:
            raise InputError(
                f"{checkpointer.path if checkpointer else ''}: checkpoint was written for "
                "another configuration or data; clear it to restart"
            )
        state = {"logits": ckpt["logits"], "mlp": ckpt["mlp"]}
        history = list(meta.get("history", []))
    params = jax.tree.map(jnp.asarray, state)
    opt_f, opt_m = adam.init(params["logits"]), adam.init(params["mlp"])
    if saved is not None:
        opt_f = restore_like(opt_f, saved[1]["opt_f"])
        opt_m = restore_like(opt_m, saved[1]["opt_m"])

    step_fn = _train_step()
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
    features_fn = _features()
    no_features = jnp.zeros((1, N_FEATURES), jnp.float32)
    window = LossWindow()
    blocks_all, dirs_all, target_all = pixels.texel_blocks, pixels.directions, pixels.target
    for step in range(start, total):
        phase = next(p for p in phases if p.start <= step < p.stop)
        if step == reorder_at:
            params, opt_m = _reorder(params, opt_m)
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
        params, opt_m = _reorder(params, opt_m)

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
