"""The neighbour-smoothness prior: its neighbour table and its gather-only gradient."""

from __future__ import annotations

import numpy as np

from nerfhub.offline.train.smoothness import neighbour_table, smoothness, smoothness_grad


def test_neighbour_table_lists_every_pair_from_both_ends() -> None:
    pairs = np.array([[0, 1], [1, 2], [2, 0], [3, 1]])
    table = neighbour_table(pairs, 5)
    assert table.shape == (5, 3)  # texel 1 has three neighbours
    for t in range(5):
        want = sorted([b for a, b in pairs if a == t] + [a for a, b in pairs if b == t])
        row = table[t].tolist()
        assert sorted(x for x in row if x != t) == want
        assert row.count(t) == 3 - len(want)  # padded with itself: a zero difference


def test_smoothness_gradient_is_autodiffs_with_gathers_only() -> None:
    import jax
    import jax.numpy as jnp

    rng = np.random.default_rng(3)
    pairs = rng.integers(0, 40, (90, 2))
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    logits = rng.standard_normal((40, 8)).astype(np.float32)
    want = jax.grad(smoothness)(jnp.asarray(logits), jnp.asarray(pairs))
    got = smoothness_grad(
        jax.nn.sigmoid(jnp.asarray(logits)),
        jnp.asarray(neighbour_table(pairs, 40)),
        np.float32(len(pairs)),
    )
    scale = float(np.abs(np.asarray(want)).max())
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-4, atol=1e-5 * scale)
