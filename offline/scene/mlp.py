"""The colour MLP ``11 → W → W → 3`` and its slimmable form (paper §3.1.1).

Input: the 8 baked features (in [0, 1]) followed by the normalized view direction (3).
Layers: ReLU, ReLU, sigmoid — MobileNeRF's view-dependence network. Weights are stored
``[in][out]`` as MobileNeRF's ``mlp.json`` does.

A slimmable MLP keeps its hidden channels in importance order, so shrinking to width ``w``
is slicing the first ``w`` channels of both hidden layers (paper §3.1.1: "keeps the most
important r×L channels"). Selected MLP fine-tuning (paper §3.1.2) adds one separately
fine-tuned MLP per (width, bit depth ≤ D); ``SlimmableMLP.for_variant`` picks it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import ModuleType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from nerfhub.errors import InputError

N_FEATURES = 8
N_INPUTS = N_FEATURES + 3  # 8 features + view direction
N_OUTPUTS = 3
_LAYER_KEYS = ("0_weights", "0_bias", "1_weights", "1_bias", "2_weights", "2_bias")

F32 = NDArray[np.float32]


@dataclass(frozen=True)
class MLPWeights:
    """One dense ``11 → W → W → 3`` network (float32, weights ``[in][out]``)."""

    w0: F32
    b0: F32
    w1: F32
    b1: F32
    w2: F32
    b2: F32

    def __post_init__(self) -> None:
        arrays = {k: np.ascontiguousarray(getattr(self, k), dtype=np.float32) for k in _FIELDS}
        w = arrays["w0"].shape[-1] if arrays["w0"].ndim == 2 else -1
        expected = {
            "w0": (N_INPUTS, w),
            "b0": (w,),
            "w1": (w, w),
            "b1": (w,),
            "w2": (w, N_OUTPUTS),
            "b2": (N_OUTPUTS,),
        }
        for k, shape in expected.items():
            if arrays[k].shape != shape or w < 1:
                raise InputError(
                    f"MLP {k} has shape {arrays[k].shape}, expected {shape} for an "
                    f"{N_INPUTS}→W→W→{N_OUTPUTS} network"
                )
            if not np.all(np.isfinite(arrays[k])):
                raise InputError(f"MLP {k} contains NaN or infinite values")
            arrays[k].setflags(write=False)
            object.__setattr__(self, k, arrays[k])

    @property
    def width(self) -> int:
        return int(self.w0.shape[1])

    def sliced(self, width: int) -> MLPWeights:
        """The first ``width`` hidden channels of both hidden layers (paper §3.1.1)."""
        if not 1 <= width <= self.width:
            raise InputError(f"cannot shrink a width-{self.width} MLP to width {width}")
        return MLPWeights(
            w0=self.w0[:, :width],
            b0=self.b0[:width],
            w1=self.w1[:width, :width],
            b1=self.b1[:width],
            w2=self.w2[:width, :],
            b2=self.b2,
        )

    def to_mobilenerf(self) -> dict[str, Any]:
        """MobileNeRF's ``mlp.json`` key layout (``obj_num`` is added by the exporter)."""
        return {
            "0_weights": self.w0.tolist(),
            "1_weights": self.w1.tolist(),
            "2_weights": self.w2.tolist(),
            "0_bias": self.b0.tolist(),
            "1_bias": self.b1.tolist(),
            "2_bias": self.b2.tolist(),
        }

    @classmethod
    def from_mobilenerf(cls, obj: Mapping[str, Any]) -> MLPWeights:
        missing = [k for k in _LAYER_KEYS if k not in obj]
        if missing:
            raise InputError(f"MLP record lacks {', '.join(missing)}")
        try:
            return cls(
                w0=np.asarray(obj["0_weights"], dtype=np.float32),
                b0=np.asarray(obj["0_bias"], dtype=np.float32),
                w1=np.asarray(obj["1_weights"], dtype=np.float32),
                b1=np.asarray(obj["1_bias"], dtype=np.float32),
                w2=np.asarray(obj["2_weights"], dtype=np.float32),
                b2=np.asarray(obj["2_bias"], dtype=np.float32),
            )
        except (TypeError, ValueError) as exc:
            raise InputError(f"MLP record holds non-numeric or ragged weights: {exc}") from exc

    @classmethod
    def random(cls, width: int, seed: int = 0, scale: float = 1.0) -> MLPWeights:
        """He-initialized weights (tests, benchmarks, training's starting point)."""
        rng = np.random.default_rng(seed)

        def he(n_in: int, n_out: int) -> F32:
            return (rng.standard_normal((n_in, n_out)) * scale * np.sqrt(2.0 / n_in)).astype(
                np.float32
            )

        return cls(
            w0=he(N_INPUTS, width),
            b0=np.zeros(width, np.float32),
            w1=he(width, width),
            b1=np.zeros(width, np.float32),
            w2=he(width, N_OUTPUTS),
            b2=np.zeros(N_OUTPUTS, np.float32),
        )


_FIELDS = ("w0", "b0", "w1", "b1", "w2", "b2")


def mlp_forward(xp: ModuleType, params: MLPWeights | Mapping[str, Any], x: Any) -> Any:
    """Evaluate the network on rows ``x`` of shape (..., 11); returns RGB in (0, 1).

    ``xp`` is ``numpy`` (the reference renderer) or ``jax.numpy`` (training, where
    ``params`` is a pytree dict with the MLPWeights field names and gradients flow).
    """
    p = params if isinstance(params, Mapping) else {k: getattr(params, k) for k in _FIELDS}
    h = xp.maximum(x @ p["w0"] + p["b0"], 0.0)
    h = xp.maximum(h @ p["w1"] + p["b1"], 0.0)
    logits = h @ p["w2"] + p["b2"]
    return 1.0 / (1.0 + xp.exp(-logits))


def weights_as_dict(weights: MLPWeights) -> dict[str, F32]:
    """The MLP as a plain dict pytree (for JAX / optax)."""
    return {k: getattr(weights, k) for k in _FIELDS}


def weights_from_dict(d: Mapping[str, Any]) -> MLPWeights:
    return MLPWeights(**{k: np.asarray(d[k], dtype=np.float32) for k in _FIELDS})


@dataclass(frozen=True)
class SlimmableMLP:
    """One master MLP whose prefixes serve every width, plus the SMF copies.

    ``finetuned[(w, d)]`` is the MLP fine-tuned for width ``w`` on features truncated to
    ``d`` bits (paper §3.1.2); any (width, bits) without one uses ``master.sliced(w)``.
    """

    master: MLPWeights
    widths: tuple[int, ...]
    finetuned: Mapping[tuple[int, int], MLPWeights] = field(default_factory=dict)

    def __post_init__(self) -> None:
        widths = tuple(sorted({int(w) for w in self.widths}))
        if not widths or widths[0] < 1 or widths[-1] != self.master.width:
            raise InputError(
                f"widths {self.widths} must be positive and end at the master width "
                f"{self.master.width}"
            )
        for (w, d), mlp in self.finetuned.items():
            if w not in widths or not 1 <= d <= 8 or mlp.width != w:
                raise InputError(f"fine-tuned MLP ({w}, {d} bits) does not fit widths {widths}")
        object.__setattr__(self, "widths", widths)
        object.__setattr__(self, "finetuned", dict(self.finetuned))

    def for_variant(self, width: int, bits: int = 8) -> MLPWeights:
        """The MLP a variant of this width and bit depth renders with."""
        if width not in self.widths:
            raise InputError(f"width {width} is not one of this model's widths {self.widths}")
        if not 1 <= bits <= 8:
            raise InputError(f"bit depth must be 1..8, got {bits}")
        tuned = self.finetuned.get((width, bits))
        return tuned if tuned is not None else self.master.sliced(width)

    def to_json(self) -> dict[str, Any]:
        return {
            "widths": list(self.widths),
            "master": self.master.to_mobilenerf(),
            "finetuned": {f"{w}:{d}": m.to_mobilenerf() for (w, d), m in self.finetuned.items()},
        }

    @classmethod
    def from_json(cls, obj: Mapping[str, Any]) -> SlimmableMLP:
        try:
            finetuned = {}
            for key, rec in dict(obj.get("finetuned", {})).items():
                w, d = (int(s) for s in str(key).split(":"))
                finetuned[(w, d)] = MLPWeights.from_mobilenerf(rec)
            return cls(
                master=MLPWeights.from_mobilenerf(obj["master"]),
                widths=tuple(int(w) for w in obj["widths"]),
                finetuned=finetuned,
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"malformed mlp.json: {exc}") from exc


def importance_order(weights: MLPWeights) -> NDArray[np.int64]:
    """Hidden-channel order, most important first, for the *second* hidden layer's input.

    Importance of a channel = L1 norm of its outgoing weights (the NeRFHub prototype's
    criterion). Returned for layer 1 (rows of w1 / columns of w0) and applied jointly by
    ``reorder_hidden``; layer 2's channels are ranked by their rows of w2.
    """
    return np.argsort(-np.abs(weights.w1).sum(axis=1), kind="stable")


def reorder_hidden(weights: MLPWeights) -> MLPWeights:
    """Permute both hidden layers into importance order; the function is unchanged.

    Layer-1 channels are ranked by the L1 norm of their outgoing weights (rows of w1),
    layer-2 channels by theirs (rows of w2). Permuting hidden units consistently leaves the
    network's output identical. Apply it after the widest network has been trained alone
    and before narrower widths join (paper §3.1.1); applied to an MLP that is already
    slimmable it would scramble the prefixes the narrower widths were trained as.
    """
    p1 = importance_order(weights)
    p2 = np.argsort(-np.abs(weights.w2).sum(axis=1), kind="stable")
    return MLPWeights(
        w0=weights.w0[:, p1],
        b0=weights.b0[p1],
        w1=weights.w1[p1][:, p2],
        b1=weights.b1[p2],
        w2=weights.w2[p2],
        b2=weights.b2,
    )
