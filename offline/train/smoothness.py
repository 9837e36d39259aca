"""The neighbour-smoothness prior on the texel features, and its gather-only gradient.

Beyond the paper: the mean squared feature difference between texels of adjacent
triangles (``TexelTrainConfig.smooth_weight``, ``docs/training.md``). It fills in texels
few training pixels see and removes speckle in novel views. Training adds
``smoothness_grad`` to the photometric gradient instead of differentiating ``smoothness``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from nerfhub.offline.scene.mlp import N_FEATURES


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
