"""The differentiable part of the grid field (JAX): interpolation, compositing, the step.

``trilinear`` interpolates the grid at unit points, node-centred (docs/formats.md);
``composite`` volume-renders flat, ray-sorted samples (``offline/train/rays.py``) over a
white background (paper §2.1, Equation 2, as a sum over samples), continuous or binarized
with a straight-through estimator (paper §4: MobileNeRF's binarized training); ``make_step``
is the jitted Adam step of one grid size on the photometric loss plus the field's
regularisers (TV, opacity entropy, mask opacity; ``FieldConfig`` in
``offline/train/field.py``), training only the active rows (``offline/train/active_set.py``).
Pure functions of their arrays: the same batch and state give the same update.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any


def trilinear(grid: Any, pts: Any, res: int, lookup: Any = None) -> Any:
    """Interpolate ``grid`` (res³, C) at unit points (M, 3); node-centred (docs/formats.md).

    With ``lookup`` (res³,) ``grid`` holds only some nodes' rows: node n is row lookup[n]."""
    import jax.numpy as jnp

    x = jnp.clip(pts, 0.0, 1.0) * (res - 1)
    i0 = jnp.clip(jnp.floor(x).astype(jnp.int32), 0, res - 2)
    f = x - i0
    out = 0.0
    for dx in (0, 1):
        wx = f[:, 0] if dx else 1.0 - f[:, 0]
        for dy in (0, 1):
            wy = f[:, 1] if dy else 1.0 - f[:, 1]
            for dz in (0, 1):
                wz = f[:, 2] if dz else 1.0 - f[:, 2]
                idx = ((i0[:, 0] + dx) * res + (i0[:, 1] + dy)) * res + (i0[:, 2] + dz)
                row = idx if lookup is None else lookup[idx]
                out = out + grid[row] * (wx * wy * wz)[:, None]
    return out


def composite(
    sigma_delta: Any,
    rgb: Any,
    ray: Any,
    start: Any,
    n_rays: int,
    hard: float = 0.0,
    with_opacity: bool = False,
) -> Any:
    """Volume rendering of flat samples sorted by ray over a white background.

    ``sigma_delta`` (M,) optical depth of each sample, ``rgb`` (M, 3), ``ray`` (M,) the ray
    slot, ``start`` (M,) 1 at each ray's first sample; returns (n_rays, 3). Transmittance is
    a segmented exclusive scan. ``hard`` > 0 binarizes every sample's opacity at that
    threshold with a straight-through estimator (forward 0 or 1, backward the identity):
    MobileNeRF's binarized training, a ray then shows the colour of its first opaque sample.
    ``with_opacity``: also return each ray's accumulated opacity, (n_rays,).
    """
    import jax
    import jax.numpy as jnp

    soft = 1.0 - jnp.exp(-sigma_delta)
    if hard > 0.0:
        alpha = soft + jax.lax.stop_gradient((soft > hard).astype(soft.dtype) - soft)

        def product(a: Any, b: Any) -> Any:  # segmented inclusive product of (1 - alpha)
            return jnp.where(b[1] > 0, b[0], a[0] * b[0]), jnp.maximum(a[1], b[1])

        inclusive, _ = jax.lax.associative_scan(product, (1.0 - alpha, start))
        trans = jnp.where(start > 0, 1.0, jnp.roll(inclusive, 1))  # exclusive product
        w = alpha * trans
    else:

        def total(a: Any, b: Any) -> Any:  # segmented inclusive sum of optical depth
            return b[0] + (1.0 - b[1]) * a[0], jnp.maximum(a[1], b[1])

        inclusive, _ = jax.lax.associative_scan(total, (sigma_delta, start))
        w = soft * jnp.exp(-(inclusive - sigma_delta))
    colour = jax.ops.segment_sum(w[:, None] * rgb, ray, num_segments=n_rays)
    acc = jax.ops.segment_sum(w, ray, num_segments=n_rays)
    out = colour + (1.0 - acc)[:, None]
    return (out, acc) if with_opacity else out


@functools.lru_cache(maxsize=8)
def make_step(
    res: int,
    shift: float,
    tv_weight: float,
    hard: float = 0.0,
    entropy_weight: float = 0.0,
    mask_weight: float = 0.0,
) -> Callable[..., Any]:
    """The jitted sparse Adam step for one grid size (cached: a resumed or repeated run in
    the same process does not recompile). The learning rate is an argument, so the optimizer
    state holds no schedule and checkpoints stay plain arrays.

    The step trains only the *active* nodes (``ActiveSet``): ``vals`` (K, 4) with their Adam
    moments, ``lookup`` maps every grid node to its row. A dense Adam update of the whole
    grid costs more than rendering a step's samples (benchmarks/bench_field.py); a sample
    only ever touches active nodes, so the result differs from dense Adam only in that an
    untouched node keeps its value instead of coasting on its momentum (lazy Adam, as
    sparse-voxel fields train: DVGO, Plenoxels).

    ``hard``: the binarization threshold of ``composite`` (0 = continuous opacity);
    ``entropy_weight``: of the samples' mean opacity entropy; ``mask_weight``: of the rays'
    opacity error against the batch's ``alpha`` (``FieldConfig``)."""
    import jax
    import jax.numpy as jnp
    import optax

    tv_norm = float((res - 1) * res * res)  # the dense TV's mean over each axis' pairs

    def render(vals: Any, lookup: Any, batch: dict[str, Any], n_rays: int) -> Any:
        """The continuous render, the binarized one when ``hard`` (else None), the
        samples' mean opacity entropy (0 without ``entropy_weight``) and the rays'
        accumulated opacity."""
        raw = trilinear(vals, batch["pts"], res, lookup)
        sigma_delta = jax.nn.softplus(raw[:, 0] + shift) * batch["delta"]
        rgb = jax.nn.sigmoid(raw[:, 1:])
        ray, start = batch["ray"], batch["start"]
        soft, opacity = composite(sigma_delta, rgb, ray, start, n_rays, with_opacity=True)
        entropy: Any = 0.0
        if entropy_weight > 0.0:
            a = jnp.clip(1.0 - jnp.exp(-sigma_delta), 1e-6, 1.0 - 1e-6)
            h = -(a * jnp.log(a) + (1.0 - a) * jnp.log(1.0 - a))
            real = (batch["delta"] > 0).astype(h.dtype)  # padding samples have delta 0
            entropy = jnp.sum(h * real) / jnp.maximum(jnp.sum(real), 1.0)
        if hard <= 0.0:
            return soft, None, entropy, opacity
        return soft, composite(sigma_delta, rgb, ray, start, n_rays, hard), entropy, opacity

    def tv(vals: Any, act: dict[str, Any]) -> Any:
        """Σ of squared neighbour differences of the raw density over every pair with an
        active end (the inactive end's value is a constant), normalised as the dense mean;
        every pair of the grid when the set is the whole grid (``act`` has no ``tv_a``)."""
        if "tv_a" not in act:
            d = vals[:, 0].reshape(res, res, res)
            return sum(jnp.sum(jnp.diff(d, axis=a) ** 2) for a in range(3)) / tv_norm
        d = jnp.concatenate([vals[:, 0], act["fixed"]])
        return jnp.sum((d[act["tv_a"]] - d[act["tv_b"]]) ** 2) / tv_norm

    def loss_fn(vals: Any, batch: dict[str, Any], act: dict[str, Any]) -> Any:
        n_rays = batch["target"].shape[0]
        soft, binary, entropy, opacity = render(vals, act.get("lookup"), batch, n_rays)
        n_kept = jnp.maximum(batch["ray_mask"].sum(), 1.0)

        def mse_of(rgb: Any) -> Any:
            err = ((rgb - batch["target"]) ** 2).mean(-1) * batch["ray_mask"]
            return err.sum() / n_kept

        mse = mse_of(soft)
        # tv_weight 0 leaves the TV term out of the graph (a 0 × TV would still cost its
        # gathers and scatters, a large part of a sparse step)
        reg = tv_weight * tv(vals, act) if tv_weight > 0 else 0.0
        reg = reg + entropy_weight * entropy
        if mask_weight > 0.0:
            miss = (opacity - batch["alpha"]) ** 2 * batch["ray_mask"]
            reg = reg + mask_weight * miss.sum() / n_kept
        if binary is None:
            return mse + reg, mse
        # binarized phase: the hard render's loss, plus the continuous one that keeps the
        # density's gradients alive where the straight-through estimator saturates (an
        # opaque sample's soft opacity is ~1 and passes almost no gradient); the reported
        # loss is the hard render's, what the mesh will show
        hard_mse = mse_of(binary)
        return hard_mse + mse + reg, hard_mse

    adam = optax.scale_by_adam()

    @jax.jit
    def step(vals: Any, opt_state: Any, batch: dict[str, Any], act: dict[str, Any], lr: Any) -> Any:
        (_, mse), grads = jax.value_and_grad(loss_fn, has_aux=True)(vals, batch, act)
        updates, opt_state = adam.update(grads, opt_state, vals)
        return vals - lr * updates, opt_state, mse

    return step
