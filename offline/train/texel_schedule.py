"""The schedule of constrained progressive training and each step's random choices.

Paper §3.1.1, §4. ``TexelTrainConfig.phases`` is the schedule, for widths ``16 < 32 < 48 < 64``:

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

Both learning rates decay exponentially to ``lr_final_ratio`` of their start over the whole
run (``decayed_lr``). Every random choice of step ``i`` (the width, the batch) comes from
``numpy.random.default_rng([seed, i])`` (``sample_step``), so a resumed run replays the
remaining steps exactly. Pure numpy; the training loop is ``offline/train/texels.py``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from nerfhub.errors import InputError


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
