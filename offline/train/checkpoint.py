"""Atomic, resumable checkpoints of training state (pytrees of arrays + JSON metadata).

A training loop in nerfhub is written as ``state = step(state, i)`` with every random
choice derived from ``(seed, i)``, so a run resumed from the checkpoint of step ``k``
replays steps ``k+1 ..`` exactly as an uninterrupted run would (issue #3: "resume equals a
straight run"). A checkpoint is one ``.npz`` written to a temporary file and renamed, so a
crash mid-write leaves the previous checkpoint intact.
"""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any

import numpy as np

from nerfhub.atomic import atomic_write_bytes
from nerfhub.errors import InputError

_META_KEY = "__meta__"


class TrainingDiverged(InputError):  # noqa: N818 (reads as what happened, not a category)
    """The loss became NaN or infinite at ``step``; the last good checkpoint is kept."""

    def __init__(self, message: str, step: int) -> None:
        super().__init__(message)
        self.step = step


def _flatten(tree: Any, prefix: str, out: dict[str, np.ndarray]) -> Any:
    """Arrays go to ``out`` under path keys; the returned skeleton records the structure."""
    if isinstance(tree, dict):
        return {"__dict__": {k: _flatten(v, f"{prefix}/{k}", out) for k, v in tree.items()}}
    if isinstance(tree, (list, tuple)):
        kind = "__list__" if isinstance(tree, list) else "__tuple__"
        return {kind: [_flatten(v, f"{prefix}/{i}", out) for i, v in enumerate(tree)]}
    if tree is None or isinstance(tree, (bool, int, float, str)):
        return {"__value__": tree}
    out[prefix] = np.asarray(tree)
    return {"__array__": prefix}


def _unflatten(skeleton: Any, arrays: Any) -> Any:
    if "__dict__" in skeleton:
        return {k: _unflatten(v, arrays) for k, v in skeleton["__dict__"].items()}
    if "__list__" in skeleton:
        return [_unflatten(v, arrays) for v in skeleton["__list__"]]
    if "__tuple__" in skeleton:
        return tuple(_unflatten(v, arrays) for v in skeleton["__tuple__"])
    if "__value__" in skeleton:
        return skeleton["__value__"]
    return np.array(arrays[skeleton["__array__"]])


class Checkpointer:
    """Saves and restores the latest state of one named training stage.

    ``state`` is any nest of dicts / lists / tuples of arrays and scalars (optax states are
    NamedTuples: convert with ``jax.tree.map(np.asarray, ...)`` and rebuild with
    ``jax.tree.unflatten`` from the leaves, see ``leaves``/``restore_like``).
    """

    def __init__(self, folder: Path | str, name: str) -> None:
        self.path = Path(folder) / f"{name}.ckpt.npz"

    def exists(self) -> bool:
        return self.path.is_file()

    def save(self, step: int, state: Any, meta: dict[str, Any] | None = None) -> None:
        arrays: dict[str, np.ndarray] = {}
        skeleton = _flatten(state, "s", arrays)
        header = {"step": int(step), "skeleton": skeleton, "meta": meta or {}}
        arrays[_META_KEY] = np.frombuffer(json.dumps(header).encode(), np.uint8)
        buf = io.BytesIO()
        np.savez(buf, allow_pickle=False, **arrays)
        atomic_write_bytes(self.path, buf.getvalue())

    def load(self) -> tuple[int, Any, dict[str, Any]] | None:
        """``(step, state, meta)`` of the last save, or None when there is none."""
        if not self.path.is_file():
            return None
        try:
            with np.load(self.path, allow_pickle=False) as z:
                header = json.loads(bytes(z[_META_KEY]).decode())
                state = _unflatten(header["skeleton"], z)
        except (OSError, ValueError, KeyError, json.JSONDecodeError) as exc:
            raise InputError(
                f"{self.path}: unreadable checkpoint ({exc}); delete it to restart"
            ) from exc
        return int(header["step"]), state, dict(header.get("meta", {}))

    def clear(self) -> None:
        self.path.unlink(missing_ok=True)


def resume(
    checkpointer: Checkpointer | None, fingerprint: Any, mismatch: str
) -> tuple[int, Any, dict[str, Any]] | None:
    """The last save of ``checkpointer`` (None: no checkpointer, or nothing saved yet); a
    save made under another ``fingerprint`` is refused with ``mismatch`` as the message."""
    if checkpointer is None:
        return None
    saved = checkpointer.load()
    if saved is not None and saved[2].get("fingerprint") != fingerprint:
        raise InputError(f"{checkpointer.path}: {mismatch}; clear it to restart")
    return saved


def leaves(tree: Any) -> list[np.ndarray]:
    """The leaves of a JAX pytree as numpy arrays (for saving optax states)."""
    import jax

    return [np.asarray(x) for x in jax.tree.leaves(tree)]


def restore_like(template: Any, saved_leaves: list[np.ndarray]) -> Any:
    """Rebuild a pytree shaped like ``template`` from saved leaves (device arrays)."""
    import jax
    import jax.numpy as jnp

    treedef = jax.tree.structure(template)
    expected = len(jax.tree.leaves(template))
    if expected != len(saved_leaves):
        raise InputError(
            f"checkpoint holds {len(saved_leaves)} arrays, the model expects {expected}"
        )
    return jax.tree.unflatten(treedef, [jnp.asarray(x) for x in saved_leaves])
