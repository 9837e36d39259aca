"""Checkpoints: exact round trips, atomic replacement, clear errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from nerfhub.errors import InputError
from nerfhub.offline.train.checkpoint import Checkpointer, resume


def test_nested_state_round_trips_exactly(tmp_path: Path) -> None:
    state = {
        "grid": np.arange(12, dtype=np.float32).reshape(3, 4),
        "opt": [np.zeros(2), (np.ones(3, np.int32), 7)],
        "history": [{"step": 1, "loss": 0.5}],
        "flag": None,
    }
    ck = Checkpointer(tmp_path, "stage")
    assert ck.load() is None
    ck.save(42, state, {"note": "x"})
    step, back, meta = ck.load()  # type: ignore[misc]
    assert step == 42
    assert meta == {"note": "x"}
    np.testing.assert_array_equal(back["grid"], state["grid"])
    assert back["grid"].dtype == np.float32
    assert isinstance(back["opt"][1], tuple)
    assert back["opt"][1][1] == 7
    assert back["history"] == [{"step": 1, "loss": 0.5}]
    assert back["flag"] is None


def test_a_new_save_replaces_the_old_atomically(tmp_path: Path) -> None:
    ck = Checkpointer(tmp_path, "s")
    ck.save(1, {"a": np.zeros(3)})
    ck.save(2, {"a": np.ones(3)})
    step, back, _ = ck.load()  # type: ignore[misc]
    assert step == 2
    np.testing.assert_array_equal(back["a"], np.ones(3))
    assert [p.name for p in tmp_path.iterdir()] == ["s.ckpt.npz"]


def test_a_corrupt_checkpoint_names_the_file(tmp_path: Path) -> None:
    ck = Checkpointer(tmp_path, "s")
    ck.path.write_bytes(b"not a checkpoint")
    with pytest.raises(InputError, match=r"s\.ckpt\.npz"):
        ck.load()


def test_resume_returns_a_save_of_the_same_fingerprint_and_refuses_another(
    tmp_path: Path,
) -> None:
    ck = Checkpointer(tmp_path, "stage")
    assert resume(None, "abc", "unused") is None
    assert resume(ck, "abc", "unused") is None
    ck.save(3, {"x": np.zeros(2)}, {"fingerprint": "abc"})
    step, state, meta = resume(ck, "abc", "unused")  # type: ignore[misc]
    np.testing.assert_array_equal(state["x"], np.zeros(2))
    assert (step, meta["fingerprint"]) == (3, "abc")
    with pytest.raises(InputError, match=r"stage\.ckpt\.npz: written for other data; clear it"):
        resume(ck, "def", "written for other data")
