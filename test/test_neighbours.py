""""More like this" in the core: a run around a chosen minimum looks for its neighbours.

A smooth function on a box with a lattice of minima (one every 2π/3 rad along each axis, made
unequal by a shallow bowl), so where the neighbours of a minimum lie is known: the run never
returns the chosen minimum itself, and the selection suggests the nearest others within the
cost band of the chosen one.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mpm_ros.core.errors import ConfigError, InvalidInputError
from mpm_ros.core.generic import FunctionSpec
from mpm_ros.core.minima import MinimaSet, Minimum, same_minimum
from mpm_ros.core.problem import PostureSpec
from mpm_ros.core.robot import default_config_path
from mpm_ros.core.search import RunConfig
from mpm_ros.core.selection import (
    Neighbourhood,
    SelectionRule,
    select_minima,
    select_neighbours,
)
from mpm_ros.core.sqp import SqpSolver

FREQUENCY = 3.0  # minima every 2π/3 rad along each axis
BOWL = 0.05
BOWL_CENTRE = 0.5


def lattice(x):
    """Σ (1 − cos 3 x_i) + 0.05 Σ (x_i − 0.5)²: a minimum near every 2π/3 lattice point."""
    return float(np.sum(1.0 - np.cos(FREQUENCY * x)) + BOWL * np.sum((x - BOWL_CENTRE) ** 2))


def lattice_gradient(x):
    return FREQUENCY * np.sin(FREQUENCY * x) + 2.0 * BOWL * (x - BOWL_CENTRE)


SPEC = FunctionSpec(cost=lattice, gradient=lattice_gradient, lower=(-3.0, -3.0),
                    upper=(3.0, 3.0))
SPACING = 2.0 * math.pi / FREQUENCY


def chosen_minimum(search, start):
    problem, _ = search.problem(SPEC)
    x = SqpSolver(problem).solve(np.asarray(start, dtype=float)).x
    return problem, x


def local_run(search, centre, **overrides):
    config = dict(strategy='mpm', budget_s=30.0, max_solves=24, seed=3, workers=1,
                  sigma=1.2, explore_from=(('x0', float(centre[0])), ('x1', float(centre[1]))))
    return search.run(SPEC, RunConfig(**{**config, **overrides}))


def test_a_local_run_never_returns_the_chosen_minimum_and_suggests_the_nearest(search):
    problem, centre = chosen_minimum(search, (SPACING, 0.2))
    result = local_run(search, centre)
    assert result.strategy == 'local' and result.local_maximum is None
    around = result.neighbourhood
    assert around is not None and around.certified
    assert around.cost == pytest.approx(problem.cost(centre))
    assert np.allclose(around.coordinates, centre)
    # Solves that came back to the chosen minimum are counted, not kept.
    assert result.stats.returned >= 1
    assert result.stats.distinct == len(result.minima) >= 2
    itself = Minimum(centre, centre, around.cost, np.zeros((0, 2)), -1)
    assert not any(same_minimum(itself, m, 0.1, problem.cost_resolution)
                   for m in result.minima)
    # The nearest others within a wide band, nearest first; the lattice's nearest points are
    # one spacing away.
    rule = SelectionRule(k=3, cost_factor=1.0, cost_floor=10.0)
    suggestions = select_minima(result.minima, rule, around)
    distances = [s.from_centre for s in suggestions]
    assert distances == sorted(distances) and len(suggestions) == min(3, len(result.minima))
    assert distances[0] == pytest.approx(SPACING, rel=0.15)
    assert all(s.cell_size == 1 and s.nearest > 0.1 for s in suggestions)


def test_the_strategy_mode_runs_the_strategy_from_the_chosen_posture(search):
    _, centre = chosen_minimum(search, (SPACING, 0.2))
    result = local_run(search, centre, explore_mode='strategy', max_solves=4)
    assert result.strategy == 'mpm' and result.local_maximum is not None
    assert result.neighbourhood is None and result.stats.returned == 0
    with pytest.raises(ConfigError, match='local, strategy'):
        RunConfig(explore_mode='far')


def test_without_a_centre_the_mode_changes_nothing(search):
    result = search.run(SPEC, RunConfig(strategy='nominal', max_solves=3, seed=1, sigma=0.5))
    assert result.strategy == 'nominal' and result.neighbourhood is None
    assert not RunConfig(strategy='nominal').local


def test_a_minima_set_counts_and_leaves_out_its_excluded_minima():
    flat = np.zeros((0, 2))
    chosen = Minimum(np.zeros(2), np.zeros(2), 1.0, flat, -1)
    minima = MinimaSet(0.1, 1e-6, excluded=(chosen,))
    assert not minima.add(Minimum(np.zeros(2), np.array([0.05, 0.0]), 1.01, flat, 0))
    assert minima.returned == 1 and len(minima) == 0
    # Near but 10 % dearer: another minimum by the rule.
    assert minima.add(Minimum(np.zeros(2), np.array([0.05, 0.0]), 1.1, flat, 1))
    assert minima.returned == 1 and len(minima) == 1


def test_neighbours_are_the_nearest_within_the_band_of_the_chosen_cost():
    points = np.array([[0.3, 0.0], [0.1, 0.0], [2.0, 0.0], [0.2, 0.0], [0.05, 0.0]])
    costs = np.array([1.5, 2.5, 0.2, 1.9, 2.01])
    around = Neighbourhood(np.zeros(2), 1.0)
    rule = SelectionRule.for_neighbours(1e-6, k=2, cost_factor=2.0)
    chosen = select_neighbours(points, costs, around, rule)
    # 2.5 and 2.01 are more than twice the chosen 1.0; the cheap far one is the third.
    assert [s.index for s in chosen] == [3, 0]
    assert [s.from_centre for s in chosen] == pytest.approx([0.2, 0.3])
    assert chosen[0].nearest == pytest.approx(0.1)
    everything = select_neighbours(points, costs, around, SelectionRule(k=50, cost_factor=3.0))
    assert [s.index for s in everything] == [4, 1, 3, 0, 2]
    # None in the band: no suggestion (the cheapest is not forced in).
    assert select_neighbours(points, costs + 5.0, around, rule) == ()
    # A chosen posture of cost about zero keeps the band of the resolution.
    zero = SelectionRule.for_neighbours(0.01, k=5)
    assert zero.cost_limit(0.0) == pytest.approx(0.01)


def test_neighbour_selection_refuses_a_centre_of_another_dimension():
    with pytest.raises(InvalidInputError, match='finite coordinates'):
        select_neighbours(np.zeros((2, 3)), np.ones(2), Neighbourhood(np.zeros(2), 1.0))


def test_on_the_robot_every_certified_solve_is_the_chosen_posture_again_or_a_neighbour(search):
    spec = PostureSpec(str(default_config_path()))
    problem, _ = search.problem(spec)
    first = search.run(spec, RunConfig(strategy='nominal', max_solves=3, seed=2, workers=1,
                                       budget_s=60.0))
    assert first.minima, 'no minimum to start from'
    chosen = first.minima[0]
    result = search.run(spec, RunConfig(
        strategy='auto', max_solves=6, seed=5, workers=1, budget_s=60.0,
        explore_from=tuple(zip(problem.joint_names, chosen.coordinates))))
    assert result.strategy == 'local' and result.stats.arm_solves == ()
    assert result.neighbourhood is not None and result.neighbourhood.certified
    assert result.neighbourhood.cost == pytest.approx(chosen.cost, rel=1e-6)
    stats = result.stats
    assert stats.certified == stats.returned + sum(m.hits for m in result.minima)
    assert not any(same_minimum(chosen, m, 0.1, problem.cost_resolution)
                   for m in result.minima)
