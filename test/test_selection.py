"""The choice of k suggestions (mpm_ros.core.selection) on synthetic sets with known clusters."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
import pytest

from mpm_ros.core.errors import ConfigError, InvalidInputError
from mpm_ros.core.minima import Minimum
from mpm_ros.core.selection import SelectionRule, select_minima, select_suggestions

DIM = 28  # WAREC-1's joints


def clusters(centres: list[float], sizes: list[int], spread: float = 0.05,
             seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points around centres c·e (e = the all-ones direction / sqrt(DIM)), costs, labels."""
    rng = np.random.default_rng(seed)
    direction = np.ones(DIM) / np.sqrt(DIM)
    points, labels = [], []
    for label, (centre, size) in enumerate(zip(centres, sizes)):
        points.append(centre * direction + rng.uniform(-spread, spread, size=(size, DIM))
                      / np.sqrt(DIM))
        labels += [label] * size
    coordinates = np.vstack(points)
    costs = rng.uniform(100.0, 150.0, size=len(labels))  # all within a factor 2 of the best
    return coordinates, costs, np.array(labels)


def test_one_suggestion_per_cluster_and_the_cheapest_of_each():
    coordinates, costs, labels = clusters([0.0, 1.0, 2.0, 3.0], [5, 12, 3, 9])
    chosen = select_suggestions(coordinates, costs, SelectionRule(k=4))
    assert sorted(labels[s.index] for s in chosen) == [0, 1, 2, 3]
    for s in chosen:
        members = np.flatnonzero(labels == labels[s.index])
        assert s.cost == costs[members].min()
        assert s.cell_size == members.size
        assert s.nearest > 0.8  # the clusters are 1 rad apart, each at most 0.1 rad wide
    assert [s.cost for s in chosen] == sorted(s.cost for s in chosen)
    assert chosen[0].index == int(np.argmin(costs))


def test_more_suggestions_than_clusters_spread_over_them_first():
    coordinates, costs, labels = clusters([0.0, 2.0, 4.0], [10, 10, 10], seed=3)
    chosen = select_suggestions(coordinates, costs, SelectionRule(k=6))
    counts = np.bincount(labels[[s.index for s in chosen]], minlength=3)
    assert counts.min() >= 1 and counts.sum() == 6
    assert sum(s.cell_size for s in chosen) == 30


def test_k_larger_than_the_set_suggests_every_candidate_sorted_by_cost():
    coordinates, costs, _ = clusters([0.0, 1.0], [2, 3])
    chosen = select_suggestions(coordinates, costs, SelectionRule(k=50))
    assert sorted(s.index for s in chosen) == list(range(5))
    assert [s.index for s in chosen] == list(np.argsort(costs, kind='stable'))
    assert all(s.cell_size == 1 for s in chosen)


def test_one_suggestion_is_the_cheapest_and_an_empty_set_gives_none():
    coordinates, costs, _ = clusters([0.0, 1.0], [4, 4])
    (only,) = select_suggestions(coordinates, costs, SelectionRule(k=1))
    assert only.index == int(np.argmin(costs)) and only.cell_size == 8
    assert only.nearest == float('inf')
    assert select_suggestions(np.zeros((0, DIM)), np.zeros(0)) == ()
    assert select_minima([]) == ()


def test_equal_costs_and_equal_distances_break_by_input_order():
    # Three points on a line, the outer two at the same distance from the middle one.
    coordinates = np.array([[0.0], [-1.0], [1.0]])
    costs = np.array([5.0, 5.0, 5.0])
    chosen = select_suggestions(coordinates, costs, SelectionRule(k=2))
    # Cheapest = the first of the equal costs; the farthest tie goes to the earlier input.
    assert [s.index for s in chosen] == [0, 1]
    assert select_suggestions(coordinates, costs, SelectionRule(k=2)) == chosen


def test_duplicates_are_suggested_only_when_nothing_else_is_left():
    coordinates = np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [1.0, 0.0]])
    costs = np.array([1.0, 1.5, 1.2, 1.1])
    two = select_suggestions(coordinates, costs, SelectionRule(k=2))
    assert [s.index for s in two] == [0, 3]  # one per place, the cheaper of each
    assert [s.cell_size for s in two] == [2, 2]
    four = select_suggestions(coordinates, costs, SelectionRule(k=4))
    assert sorted(s.index for s in four) == [0, 1, 2, 3]
    assert min(s.nearest for s in four) == 0.0


def test_expensive_minima_are_left_out_unless_the_floor_lets_them_in():
    coordinates, _, labels = clusters([0.0, 1.0, 2.0], [3, 3, 3])
    costs = np.where(labels == 2, 1000.0, 10.0 + labels)  # cluster 2: 100 times the best
    chosen = select_suggestions(coordinates, costs, SelectionRule(k=2))
    assert sorted(labels[s.index] for s in chosen) == [0, 1]
    assert sum(s.cell_size for s in chosen) == 6
    assert 2 not in {labels[s.index] for s in select_suggestions(coordinates, costs,
                                                                  SelectionRule(k=9))}
    assert SelectionRule().cost_limit(10.0) == 20.0
    floored = select_suggestions(coordinates, costs, SelectionRule(k=3, cost_floor=1000.0))
    assert sorted(labels[s.index] for s in floored) == [0, 1, 2]
    # A best cost of about zero does not shrink the band to nothing when there is a floor.
    near_zero = np.array([1e-4, 30.0, 50.0])
    points = np.array([[0.0], [1.0], [2.0]])
    assert len(select_suggestions(points, near_zero, SelectionRule(k=3))) == 1
    assert len(select_suggestions(points, near_zero, SelectionRule(k=3, cost_floor=40.0))) == 2


def test_the_rule_for_postures_floors_the_band_at_a_share_of_the_nominal_cost():
    rule = SelectionRule.for_nominal(7486.0, k=3)
    assert rule.k == 3 and rule.cost_floor == pytest.approx(374.3)
    assert rule.cost_limit(41.0) == pytest.approx(41.0 + 374.3)
    assert rule.cost_limit(3000.0) == 6000.0
    assert SelectionRule.for_nominal(-1.0).cost_floor == 0.0


def test_negative_costs_of_generic_functions():
    rule = SelectionRule(cost_factor=1.5)
    assert rule.cost_limit(-10.0) == -5.0
    chosen = select_suggestions(np.array([[0.0], [1.0], [2.0]]), np.array([-10.0, -6.0, -4.0]),
                                rule)
    assert [s.index for s in chosen] == [0, 1]


@settings(max_examples=60, deadline=None)
@given(n=st.integers(1, 40), k=st.integers(1, 12), seed=st.integers(0, 2 ** 16),
       factor=st.floats(1.0, 4.0))
def test_any_set_gives_distinct_candidates_with_the_cheapest_first(n, k, seed, factor):
    rng = np.random.default_rng(seed)
    coordinates = rng.normal(size=(n, 5)).round(1)  # rounding makes ties and duplicates
    costs = rng.uniform(1.0, 5.0, size=n).round(1)
    rule = SelectionRule(k=k, cost_factor=factor)
    chosen = select_suggestions(coordinates, costs, rule)
    indices = [s.index for s in chosen]
    in_band = np.flatnonzero(costs <= rule.cost_limit(costs.min()))
    assert len(set(indices)) == len(indices) == min(k, in_band.size)
    assert set(indices) <= set(in_band.tolist())
    assert chosen[0].cost == costs.min()
    assert [s.cost for s in chosen] == sorted(s.cost for s in chosen)
    assert sum(s.cell_size for s in chosen) == in_band.size


def test_minima_objects_and_bad_input():
    coordinates, costs, labels = clusters([0.0, 1.0], [3, 3])
    order = np.argsort(costs)
    minima = [Minimum(x=np.zeros(3), coordinates=coordinates[i], cost=float(costs[i]),
                      flat_directions=np.zeros((0, DIM)), solve_index=int(i)) for i in order]
    chosen = select_minima(minima, SelectionRule(k=2))
    assert chosen[0].index == 0  # minima sorted by cost: the best is posture 1
    assert sorted(labels[order[s.index]] for s in chosen) == [0, 1]
    with pytest.raises(InvalidInputError, match='finite'):
        select_suggestions(np.array([[np.nan]]), np.array([1.0]))
    with pytest.raises(InvalidInputError, match='one row per cost'):
        select_suggestions(np.zeros((2, 3)), np.zeros(3))
    for bad in (dict(k=0), dict(k=51), dict(k=2.5), dict(cost_factor=0.5),
                dict(cost_factor=float('nan')), dict(cost_floor=-1.0)):
        with pytest.raises(ConfigError):
            SelectionRule(**bad)
