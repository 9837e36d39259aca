"""The compiled step of texel training: the loss through the fixed rasterization, Adam, and
the importance reorder of a training state.

Paper §3.1.1, §4. ``batch_loss`` is the reference renderer's exact pass 2
(``offline/render/shading.py``) on precomputed pixels (``offline/render/pixels.py``) at one
prefix width of the master MLP, on ``sigmoid`` of the free logits (as MobileNeRF), with the
features straight-through quantized to the atlas' 8 bits in the last phase
(``quantize_ste``). ``compiled_step`` is one Adam step (β = 0.9, 0.999, ε = 1e-8) on the
logits and on the MLP, with separate learning rates, compiled once per width.

At the reorder (``reorder_state``), the MLP's Adam moments are permuted with the very
permutation applied to its weights: Adam is elementwise, so the permuted run is the
unpermuted one relabelled — nothing is reset and no statistics are lost.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from nerfhub.offline.scene.mlp import MLPWeights, weights_as_dict
from nerfhub.offline.train.smoothness import smoothness_grad

#: Adam's constants (fixed so the compiled steps never depend on the configuration).
ADAM_B1, ADAM_B2, ADAM_EPS = 0.9, 0.999, 1e-8


def adam_transform() -> Any:
    """Adam's update rule (optax) with ``ADAM_B1``, ``ADAM_B2``, ``ADAM_EPS``; no learning rate."""
    import optax

    return optax.scale_by_adam(b1=ADAM_B1, b2=ADAM_B2, eps=ADAM_EPS)


# -- the loss and the compiled step ------------------------------------------------------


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
    adam = adam_transform()
    up_f, opt_f = adam.update(grads["logits"], opt_f)
    up_m, opt_m = adam.update(grads["mlp"], opt_m)
    new = {
        "logits": params["logits"] - lr_f * up_f,
        "mlp": jax.tree.map(lambda p, u: p - lr_m * u, params["mlp"], up_m),
    }
    return new, opt_f, opt_m, loss


_STEP: Any = None


def compiled_step() -> Any:
    """The jitted step, compiled once per (static) width and batch shape."""
    global _STEP
    if _STEP is None:
        import jax

        _STEP = jax.jit(_step_impl, static_argnames=("width", "prior"), donate_argnums=(0, 1, 2))
    return _STEP


_FEATURES: Any = None


def compiled_sigmoid() -> Any:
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


def reorder_state(params: dict[str, Any], opt_m: Any) -> tuple[dict[str, Any], Any]:
    """The training state with the MLP's hidden channels in importance order (paper §3.1.1),
    its Adam moments ``opt_m`` permuted alike; the logits are unchanged."""
    import jax.numpy as jnp

    p1, p2 = hidden_permutations(params["mlp"])
    mlp = {k: jnp.asarray(v) for k, v in permute_hidden(params["mlp"], p1, p2).items()}
    opt_m = opt_m._replace(mu=permute_hidden(opt_m.mu, p1, p2), nu=permute_hidden(opt_m.nu, p1, p2))
    return {"logits": params["logits"], "mlp": mlp}, opt_m
