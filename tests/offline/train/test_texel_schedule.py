"""The schedule of constrained progressive training and each step's seeded choices."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from nerfhub.errors import InputError
from nerfhub.offline.train.texel_schedule import TexelTrainConfig, sample_step, width_weights
from tests.offline.train.test_texels import CONFIG


def test_schedule_adds_widths_from_wide_to_narrow() -> None:
    phases = CONFIG.phases()
    assert [p.name for p in phases] == ["widest", "join-48", "join-32", "join-16", "quantized"]
    assert [p.widths for p in phases] == [
        (64,),
        (64, 48),
        (64, 48, 32),
        (64, 48, 32, 16),
        (64, 48, 32, 16),
    ]
    assert [p.quantized for p in phases] == [False] * 4 + [True]
    assert [(p.start, p.stop) for p in phases] == [
        (0, 200),
        (200, 300),
        (300, 400),
        (400, 500),
        (500, 600),
    ]
    assert CONFIG.total_steps == 600
    base = dataclasses.replace(CONFIG, progressive=False)
    assert [(p.name, p.widths) for p in base.phases()] == [("single", (16,)), ("quantized", (16,))]


def test_width_sampling_is_uniform_over_the_active_set() -> None:
    picks = [sample_step(0, s, 100, 4, 4)[0] for s in range(4000)]
    counts = np.bincount(picks, minlength=4)
    assert np.all(np.abs(counts - 1000) < 120), counts
    a, b = sample_step(3, 17, 1000, 8, 2), sample_step(3, 17, 1000, 8, 2)
    assert a[0] == b[0]
    np.testing.assert_array_equal(a[1], b[1])


def test_inverse_width_sampling_favours_the_narrow_widths() -> None:
    widths = (64, 48, 32, 16)
    p = width_weights(widths, "inverse")
    assert p is not None
    picks = [sample_step(0, s, 100, 4, 4, p)[0] for s in range(4000)]
    counts = np.bincount(picks, minlength=4) / 4000
    np.testing.assert_allclose(counts, p, atol=0.03)
    assert counts[3] > counts[0]
    assert width_weights(widths, "uniform") is None


def test_bad_config_raises_typed_errors() -> None:
    with pytest.raises(InputError, match="batch"):
        TexelTrainConfig(batch=0)
    with pytest.raises(InputError, match="lr_mlp"):
        TexelTrainConfig(lr_mlp=float("nan"))
    with pytest.raises(InputError, match="widths"):
        TexelTrainConfig(widths=())
