"""Fronts, hypervolume, thinning and the convergence indicators (pure functions)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nerfhub.offline.profile.pareto import (
    Indicators,
    cluster_count,
    dominated_pairs,
    front_indices,
    hypervolume,
    indicators,
    pareto_mask,
    thin_front,
)

points_strategy = st.lists(
    st.tuples(st.integers(1, 50), st.integers(0, 40)), min_size=1, max_size=40
).map(lambda pts: np.asarray(pts, np.float64))


@given(points_strategy)
@settings(max_examples=200, deadline=None)
def test_front_has_no_dominated_point_and_dominates_the_rest(pts: np.ndarray) -> None:
    front = front_indices(pts)
    assert dominated_pairs(pts[front]) == []
    on = set(front.tolist())
    for j in range(len(pts)):
        if j not in on:  # every other point is dominated by (or equal to) a front point
            assert any(pts[i, 0] <= pts[j, 0] and pts[i, 1] >= pts[j, 1] for i in front), (
                j,
                pts[j],
            )


def test_front_is_sorted_by_size_and_keeps_one_of_duplicates() -> None:
    pts = np.array([[3, 5], [1, 1], [3, 5], [2, 4], [4, 4]], np.float64)
    assert front_indices(pts).tolist() == [1, 3, 0]
    assert pareto_mask(pts).sum() == 3


def _brute_hypervolume(pts: np.ndarray, ref: float) -> float:
    # integrate the dominated staircase on a fine grid of sizes
    xs = np.linspace(0, ref, 20001)[:-1] + ref / 40000
    best = np.zeros_like(xs)
    for s, q in pts:
        best = np.where(xs >= s, np.maximum(best, q), best)
    return float(best.sum() * ref / 20000)


@given(points_strategy)
@settings(max_examples=50, deadline=None)
def test_hypervolume_matches_the_area_under_the_staircase(pts: np.ndarray) -> None:
    ref = 60.0
    assert hypervolume(pts, ref) == pytest.approx(_brute_hypervolume(pts, ref), rel=2e-3, abs=0.1)


def test_hypervolume_ignores_points_beyond_the_reference() -> None:
    assert hypervolume(np.array([[10.0, 5.0]]), 10.0) == 0.0
    assert hypervolume(np.array([[5.0, -1.0]]), 10.0) == 0.0
    assert hypervolume(np.array([[4.0, 2.0]]), 10.0) == pytest.approx(12.0)


def test_thin_front_keeps_both_ends_and_the_count() -> None:
    sizes = np.arange(100, dtype=np.float64)
    pts = np.column_stack([sizes, np.sqrt(sizes)])
    keep = thin_front(pts, 10)
    assert len(keep) == 10
    assert keep[0] == 0
    assert keep[-1] == 99
    assert list(keep) == sorted(keep)
    assert len(thin_front(pts[:5], 10)) == 5


def test_thinning_loses_little_hypervolume() -> None:
    sizes = np.linspace(1, 100, 200)
    pts = np.column_stack([sizes, 10 * np.log(sizes)])
    keep = thin_front(pts, 30)
    assert hypervolume(pts[keep], 101.0) >= 0.98 * hypervolume(pts, 101.0)


def test_cluster_count_uses_megabytes_and_decibels() -> None:
    # two groups 5 dB apart; sizes differ by bytes only (far below 1 MB)
    pts = np.array([[1000, 20.0], [2000, 20.5], [3000, 25.5], [4000, 26.0]])
    assert cluster_count(pts, eps=1.0) == 2
    assert cluster_count(pts, eps=10.0) == 1
    assert cluster_count(np.zeros((0, 2))) == 0


def test_indicators_and_settling() -> None:
    pts = np.array([[1e5, 20.0], [2e5, 30.0], [3e5, 25.0]])
    ind = indicators(pts, 4e5, generation=3)
    assert (ind.generation, ind.evaluations) == (3, 3)
    assert (ind.max_quality, ind.min_quality) == (30.0, 20.0)
    assert (ind.min_size, ind.max_size) == (1e5, 3e5)
    same = Indicators(**{**ind.to_json(), "generation": 4})
    assert same.settled_against(ind, 1e-3)
    moved = Indicators(**{**ind.to_json(), "hypervolume": ind.hypervolume * 1.01})
    assert not moved.settled_against(ind, 1e-3)
    split = Indicators(**{**ind.to_json(), "clusters": ind.clusters + 1})
    assert not split.settled_against(ind, 1e-3)
