"""The nodes one stretch of field training can touch: lazy (sparse) Adam's active set.

Between two occupancy refreshes every sample lies in an occupied cell, so only the nodes
within one node of an occupied one get a gradient. ``ActiveSet`` gathers those rows (with
their Adam moments) for the jitted step (``make_step`` in ``offline/train/volume.py``) and
writes them back into the host's dense grid (``sync``), which is what checkpoints hold.
An untouched node keeps its value instead of coasting on its momentum, as sparse-voxel
fields train (DVGO, Plenoxels). A set that covers most of the grid, or a small grid, is
the whole grid instead: plain dense Adam, the same update (docs/training.md § Stages).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from nerfhub.offline.train.rays import bucket

#: from this fraction of active nodes the whole grid is trained (dense Adam, dense TV): the
#: sparse form's indirections (a row lookup per corner, index pairs for TV) then cost more
#: than the nodes they skip — a forward-facing scene filling its NDC box keeps most of its
#: nodes active, a synthetic object a small fraction (docs/training.md § Stages)
DENSE_FROM = 0.5
#: grids of fewer nodes always train densely: their dense step is cheap, while each refresh
#: of a sparse set may change its padded sizes and recompile the step, which costs more
#: than a small grid's dense steps save
DENSE_BELOW_NODES = 100**3


class ActiveSet:
    """The nodes one stretch of training can touch, and the host's dense copy of the grid.

    A kept sample lies in an occupied cell (its nearest node is occupied), so the eight
    corners it interpolates are within one node of an occupied one: the occupancy dilated
    by one node is every node the loss reaches (plus, through the TV term, the pairs with
    one end in it). Between two occupancy refreshes the step trains those rows only
    (``make_step``); ``sync`` writes them back into the dense grid and Adam moments, which
    are what checkpoints hold. Row counts are padded to ``bucket`` sizes (few jit shapes);
    the last row is a spare that every node outside the set maps to. When the set covers
    ``DENSE_FROM`` of the grid or more, it is the whole grid, in node order, with no
    lookup (``act`` empty): plain dense training; so is a grid of fewer than
    ``DENSE_BELOW_NODES`` nodes.
    """

    def __init__(
        self,
        grid: NDArray[np.float32],
        mu: NDArray[np.float32],
        nu: NDArray[np.float32],
        count: int,
        occ: NDArray[np.bool_],
    ) -> None:
        import jax.numpy as jnp
        from scipy.ndimage import maximum_filter

        self.grid, self.mu, self.nu, self.count = grid, mu, nu, count
        res = occ.shape[0]
        active = maximum_filter(occ, size=3)
        flat = active.reshape(-1)
        if flat.mean() >= DENSE_FROM or res**3 < DENSE_BELOW_NODES:  # the whole grid, densely
            self.slots = np.arange(res**3)
            self.size = res**3
            self.act = {}
            return
        self.slots = np.flatnonzero(flat)
        k = len(self.slots)
        size = bucket(k + 1, 4096)
        lookup = np.full(res**3, size - 1, np.int32)
        lookup[self.slots] = np.arange(k, dtype=np.int32)
        # TV pairs (n, n + axis step) with an active end; inactive ends index ``fixed``
        node = np.arange(res**3, dtype=np.int64).reshape(res, res, res)
        pa, pb = [], []
        for ax in range(3):
            lo = tuple(slice(0, -1) if a == ax else slice(None) for a in range(3))
            hi = tuple(slice(1, None) if a == ax else slice(None) for a in range(3))
            both = active[lo] | active[hi]
            pa.append(node[lo][both])
            pb.append(node[hi][both])
        a, b = np.concatenate(pa), np.concatenate(pb)
        ends = np.concatenate([a, b])
        outside = np.unique(ends[~flat[ends]])
        n_fixed = bucket(len(outside) + 1, 4096)
        fixed = np.zeros(n_fixed, np.float32)
        fixed[: len(outside)] = grid[outside, 0]

        def ext(n: NDArray[np.int64]) -> NDArray[np.int32]:
            return np.where(flat[n], lookup[n], size + np.searchsorted(outside, n)).astype(np.int32)

        n_pairs = bucket(len(a) + 1, 4096)
        tv_a = np.full(n_pairs, size - 1, np.int32)  # padding pairs: spare row with itself
        tv_b = tv_a.copy()
        tv_a[: len(a)], tv_b[: len(b)] = ext(a), ext(b)
        self.size = size
        # on the device once: a step would otherwise copy every index array in each time
        self.act = {
            k: jnp.asarray(v)
            for k, v in (("lookup", lookup), ("tv_a", tv_a), ("tv_b", tv_b), ("fixed", fixed))
        }

    def device_state(self) -> tuple[Any, Any]:
        """The active rows and their Adam state, as the step takes them."""
        import jax.numpy as jnp
        import optax

        def rows(a: NDArray[np.float32]) -> Any:
            out = np.zeros((self.size, a.shape[1]), np.float32)
            out[: len(self.slots)] = a[self.slots]
            return jnp.asarray(out)

        state = optax.ScaleByAdamState(
            count=jnp.asarray(self.count, jnp.int32), mu=rows(self.mu), nu=rows(self.nu)
        )
        return rows(self.grid), state

    def sync(self, vals: Any, opt_state: Any) -> None:
        """Write the trained rows back into the dense grid and moments (host)."""
        k = len(self.slots)
        self.grid[self.slots] = np.asarray(vals)[:k]
        self.mu[self.slots] = np.asarray(opt_state.mu)[:k]
        self.nu[self.slots] = np.asarray(opt_state.nu)[:k]
        self.count = int(opt_state.count)
