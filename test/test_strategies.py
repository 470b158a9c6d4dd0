"""Strategies on the default robot and on plain functions: anytime, budgets, seeds, dedupe."""

import math
import time

import numpy as np
import pytest

from mpm_ros.core.certificate import certify
from mpm_ros.core.errors import ConfigError
from mpm_ros.core.generic import FunctionSpec
from mpm_ros.core.minima import MinimaSet, Minimum
from mpm_ros.core.problem import PostureSpec, ProblemSettings
from mpm_ros.core.robot import default_config_path
from mpm_ros.core.search import RunConfig, Tally, run_search
from mpm_ros.core.strategies import (
    STRATEGIES,
    LocalSolve,
    MaxSigmaMin,
    Starts,
    strategy_named,
)
from mpm_ros.core.workers import start_indices

SPEC = PostureSpec(str(default_config_path()))


def paper_counterexample(x):
    """Two minima and no other critical point (the paper's note on its assumption)."""
    return float((x[0] ** 2 - 1) ** 2 + (x[0] ** 2 * x[1] - x[0] - 1) ** 2)


@pytest.mark.parametrize('strategy', ['mpm', 'nominal', 'uniform'])
def test_each_strategy_finds_rechecked_feasible_minima_on_the_robot(search, strategy):
    seen = []
    result = search.run(SPEC, RunConfig(strategy=strategy, budget_s=120.0, max_solves=12, seed=3),
                        on_solve=lambda solve, minima, new: seen.append((solve, len(minima))))
    assert result.stats.local_solves == 12
    assert result.minima, f'{strategy} found no feasible minimum in 12 solves'
    problem, _ = search.problem(SPEC)
    costs = [m.cost for m in result.minima]
    assert costs == sorted(costs)
    for minimum in result.minima:
        report = problem.check(minimum.x)
        assert report.feasible
        assert max(report.foot_position_errors) <= 1e-3
        assert report.min_distance >= 0.0 and report.com_margin >= 0.0
        assert minimum.cost == pytest.approx(problem.cost(minimum.x))
    # Anytime: every certified solve was streamed as it finished, and only those.
    assert len(seen) == result.stats.certified
    assert all(solve.certified and solve.kkt_residual <= 1e-4 for solve, _ in seen)
    assert (result.local_maximum is not None) == (strategy == 'mpm')
    if strategy == 'mpm':
        nominal_cost = problem.cost(result.nominal_x)
        assert problem.cost(result.local_maximum.x) > nominal_cost


def test_same_seed_same_postures_with_a_solve_limit(search):
    config = RunConfig(strategy='nominal', budget_s=120.0, max_solves=4, seed=11)
    first = search.run(SPEC, config)
    second = search.run(SPEC, config)
    # Reproducible only while the solve limit, not the clock, ends the run.
    assert first.stop_reason == second.stop_reason == 'max_solves'
    assert [m.cost for m in first.minima] == pytest.approx([m.cost for m in second.minima])
    other = search.run(SPEC, RunConfig(strategy='nominal', budget_s=120.0, max_solves=4, seed=12))
    assert [m.cost for m in other.minima] != pytest.approx([m.cost for m in first.minima])


def slow_rosenbrock(x):
    """Rosenbrock's valley at 3 ms an evaluation: one solve from a corner takes seconds."""
    time.sleep(0.003)
    x = np.asarray(x)
    return float(np.sum(100.0 * (x[1:] - x[:-1] ** 2) ** 2 + (1 - x[:-1]) ** 2))


def test_budget_ends_the_run_and_cuts_the_solve_in_flight():
    # The clock, not the CPU, makes the solve long, so the bound holds on a slow machine too:
    # an uncut solve would end seconds after the budget, a cut one an iteration after it.
    spec = FunctionSpec(cost=slow_rosenbrock, lower=(-2.0,) * 6, upper=(2.0,) * 6)
    result = run_search(spec, RunConfig(strategy='uniform', budget_s=0.3, seed=0))
    assert result.stop_reason == 'budget' and result.stats.local_solves == 1
    assert result.stats.elapsed_s < 0.3 + 0.5


def test_max_postures_stops_early(search):
    result = search.run(SPEC, RunConfig(strategy='nominal', budget_s=120.0, max_postures=2,
                                        seed=5))
    assert result.stop_reason == 'max_postures'
    assert len(result.minima) == 2


def test_two_workers_share_the_work(search):
    result = search.run(SPEC, RunConfig(strategy='mpm', budget_s=120.0, max_solves=8, seed=2,
                                        workers=2))
    assert result.stats.workers == 2 and result.stats.local_solves == 8
    assert result.stats.worker_failures == 0
    assert result.minima


@pytest.mark.parametrize('strategy', ['mpm', 'nominal', 'uniform'])
def test_generic_function_path_ends_sanely_on_the_paper_counterexample(strategy):
    spec = FunctionSpec(cost=paper_counterexample, lower=(-3.0, -3.0), upper=(3.0, 3.0))
    result = run_search(spec, RunConfig(strategy=strategy, budget_s=0.5, seed=1,
                                        sigma=0.3))
    assert result.stop_reason == 'budget'
    assert 1 <= len(result.minima) <= 2
    for minimum in result.minima:
        assert minimum.cost < 1e-4
        assert any(np.allclose(minimum.x, target, atol=1e-2) for target in ([-1, 0], [1, 2]))


def test_lambda_cost_falls_back_to_one_worker_with_a_warning():
    spec = FunctionSpec(cost=lambda x: float(x @ x), lower=(-1.0,), upper=(1.0,))
    result = run_search(spec, RunConfig(strategy='nominal', budget_s=0.2, workers=2, seed=0))
    assert result.stats.workers == 1
    assert any('one worker' in w for w in result.warnings)
    assert result.minima[0].x == pytest.approx([0.0], abs=1e-3)


def test_dedupe_merges_points_along_a_flat_valley_and_keeps_the_cheaper():
    flat = np.array([[1.0, 0.0]])
    minima = MinimaSet(threshold=0.1, cost_resolution=1e-6)
    assert minima.add(Minimum(np.zeros(2), np.zeros(2), 1.0, flat, 0))
    assert not minima.add(Minimum(np.ones(2), np.array([0.8, 0.01]), 0.99, flat, 1))
    assert minima.add(Minimum(np.ones(2), np.array([0.0, 0.5]), 1.0, np.zeros((0, 2)), 2))
    best = minima.sorted()[0]
    assert best.cost == 0.99 and best.hits == 2


@pytest.mark.parametrize('bad', [dict(budget_s=0.0), dict(budget_s=-1.0),
                                 dict(budget_s=math.inf), dict(budget_s=math.nan),
                                 dict(strategy='random'), dict(workers=0),
                                 dict(max_postures=0)])
def test_impossible_run_configs_are_refused(bad):
    with pytest.raises(ConfigError):
        RunConfig(**bad)


def test_strategy_objects_answer_centre_and_start_i(search):
    problem, solver = search.problem(SPEC)
    assert STRATEGIES == ('mpm', 'nominal', 'uniform', 'auto')  # auto: test_auto.py
    with pytest.raises(ConfigError, match='valid: mpm, nominal, uniform'):
        strategy_named('auto')
    nominal = strategy_named('nominal')
    centre, maximum, certificate = nominal.centre(problem, solver, problem.nominal_x,
                                                  deadline=math.inf, should_stop=bool)
    assert maximum is None and certificate is None
    assert np.array_equal(centre, problem.nominal_x)
    starts = Starts(nominal, centre, 0.3, seed=4)
    # Start i depends on (seed, i) alone, whichever process asks and in whatever order.
    later, first = starts.point(problem, 5), starts.point(problem, 0)
    assert np.array_equal(first, starts.point(problem, 0))
    assert np.array_equal(later, Starts(nominal, centre, 0.3, seed=4).point(problem, 5))
    assert not np.array_equal(first, later)
    assert np.array_equal(first[:7], problem.nominal_x[:7])
    uniform = Starts(strategy_named('uniform'), centre, 0.3, seed=4).point(problem, 0)
    assert np.all(uniform[7:] >= problem.lower) and np.all(uniform[7:] <= problem.upper)
    assert isinstance(strategy_named('mpm'), MaxSigmaMin)


def test_start_indices_interleave_without_overlap():
    slots = [list(start_indices(slot, 3, 10)) for slot in range(3)]
    assert slots == [[0, 3, 6, 9], [1, 4, 7], [2, 5, 8]]
    assert sorted(i for s in slots for i in s) == list(range(10))


def test_tally_counts_solves_and_the_first_certified_time():
    def solve(certified, status='converged', at=1.0, feasible=None):
        return LocalSolve(index=0, x=np.zeros(2), cost=0.0, converged=status == 'converged',
                          feasible=certified if feasible is None else feasible,
                          certified=certified, status=status, iterations=1, elapsed_s=0.1,
                          finished_at_s=at,
                          flat_directions=np.zeros((0, 2)) if certified else None)
    tally = Tally()
    assert not tally.count(solve(False, 'qp_failure', at=0.5))
    assert not tally.count(solve(False, 'stalled', at=0.6, feasible=True))
    assert tally.count(solve(True, at=0.7))
    assert tally.count(solve(True, at=0.9))
    assert (tally.solves, tally.converged, tally.stalled, tally.feasible, tally.certified,
            tally.dropped) == (4, 2, 1, 3, 2, 1)
    assert tally.first_certified_s == 0.7


def test_no_returned_posture_pulls_tips_or_slides(search):
    result = search.run(SPEC, RunConfig(strategy='nominal', budget_s=60.0, max_solves=10,
                                        seed=21))
    problem, _ = search.problem(SPEC)
    assert result.minima
    for minimum in result.minima:
        posture = problem.posture(minimum.x)
        assert posture.feasible and posture.holdable
        for load in posture.feet:
            assert load.normal_force >= problem.contact.min_normal_force - 1e-6
            assert load.cop_margin is not None and load.cop_margin >= -1e-9
            assert load.friction_use is not None and load.friction_use <= 1.0 + 1e-9


def test_minima_where_the_wrench_qp_holds_rows_active_are_certified(search):
    # Where the feet wrenches sit on a contact row (a foot at f_min, a CoP on a sole's edge,
    # friction at the pyramid) the cost's curvature jumps: the SQP must still converge there,
    # and the certificate, recomputed here without the solver's hints, must hold.
    result = search.run(SPEC, RunConfig(strategy='mpm', budget_s=60.0, max_solves=8, seed=3))
    assert result.stop_reason == 'max_solves'
    problem, _ = search.problem(SPEC)
    on_a_row = [m for m in result.minima if problem.static_torque.evaluate(
        problem.kinematics.at(m.x, derivatives=True)).active_rows.size]
    assert on_a_row, 'no minimum with an active wrench row: the test checks nothing'
    for minimum in on_a_row:
        certificate = certify(problem, minimum.x)
        assert certificate.certified, certificate.reason
        assert certificate.kkt_residual <= 1e-4


def test_a_larger_nominal_weight_keeps_suggestions_closer_to_the_nominal(search):
    mean_deviation = []
    for weight in (0.0, 1e4, 1e5):
        spec = PostureSpec(str(default_config_path()),
                           settings=ProblemSettings(nominal_weight=weight))
        result = search.run(spec, RunConfig(strategy='nominal', budget_s=60.0, max_solves=8,
                                            seed=4))
        problem, _ = search.problem(spec)
        assert result.minima
        mean_deviation.append(np.mean([np.linalg.norm(m.x[7:] - problem.nominal_x[7:])
                                       for m in result.minima]))
    assert mean_deviation[0] > mean_deviation[1] > mean_deviation[2]


def test_two_solves_of_one_basin_are_one_minimum_with_two_hits():
    # A quartic bowl on a box: every start reaches the single minimum.
    spec = FunctionSpec(cost=bowl, lower=(-1.0, -1.0), upper=(1.0, 1.0))
    result = run_search(spec, RunConfig(strategy='uniform', budget_s=30.0, max_solves=6,
                                        seed=3, workers=1))
    assert len(result.minima) == 1 and result.minima[0].hits == 6


def test_a_flat_valley_is_one_minimum_however_many_solves_reach_it():
    spec = FunctionSpec(cost=trough, lower=(-1.0, -1.0), upper=(1.0, 1.0))
    result = run_search(spec, RunConfig(strategy='uniform', budget_s=30.0, max_solves=8,
                                        seed=5, workers=1))
    assert len(result.minima) == 1
    only = result.minima[0]
    assert only.hits == 8 and not only.isolated and only.flat_directions.shape == (1, 2)


def bowl(x):
    return float((x[0] - 0.1) ** 4 + (x[1] + 0.2) ** 2)


def trough(x):
    return float((x[0] - 0.3) ** 2)
