"""auto: the allocator's rule on made-up outcomes, and whole runs with one and two workers."""

import json
import math
import threading

import numpy as np
import pytest
from test_strategies import paper_counterexample  # minima at (-1, 0) and (1, 2)

from mpm_ros.core.allocator import (
    ARMS,
    MAXIMIZATION_PRIOR_SOLVES,
    MIN_SOLVES_AFTER_MAXIMIZATION,
    PRIOR_SOLVE_S,
    Allocator,
)
from mpm_ros.core.generic import FunctionSpec
from mpm_ros.core.options import BY_NAME
from mpm_ros.core.problem import PostureSpec
from mpm_ros.core.robot import default_config_path
from mpm_ros.core.search import RunConfig, run_search
from mpm_ros.core.strategies import STRATEGIES
from mpm_ros.tools.cli import run

SPEC = PostureSpec(str(default_config_path()))
WORK = 80  # SQP iterations of a made-up start


def feed(allocator, arm, costs):
    """Start and finish one start of ``arm`` per cost (None: not certified)."""
    for cost in costs:
        allocator.started(arm)
        allocator.record(arm, WORK, cost, cost is not None)


def test_auto_is_a_strategy_of_the_library_the_cli_and_the_node():
    assert STRATEGIES[-1] == 'auto' and set(ARMS) == set(STRATEGIES[:-1])
    assert ARMS[0] == 'mpm'  # and its first start (test below)
    assert 'auto' in BY_NAME['strategy'].choices  # the CLI's choices and the node's parameter
    assert RunConfig(strategy='auto').effective_sigma == pytest.approx(math.radians(20.0))


def test_the_first_start_is_max_sigma_min_when_its_maximization_fits():
    assert Allocator(cost_resolution=0.02).choose(horizon=math.inf) == 'mpm'
    # A horizon too short for the maximization and the solves after it (known once the run
    # has a pace): a sampling arm instead, since Max-σ-Min could make no start.
    short = Allocator(cost_resolution=0.02)
    feed(short, 'nominal', [3000.0])
    room = (MAXIMIZATION_PRIOR_SOLVES + MIN_SOLVES_AFTER_MAXIMIZATION) * WORK
    assert short.choose(horizon=room - 1) in ('nominal', 'uniform')
    assert short.value('mpm', MAXIMIZATION_PRIOR_SOLVES * WORK) == 0.0
    assert short.choose(horizon=room) == 'mpm'


def test_before_the_first_solve_the_horizon_is_the_budget_at_the_prior_pace():
    # The run loop's horizon before anything has finished: seconds left / PRIOR_SOLVE_S, in
    # solves of the pooled mean work (1 iteration before any). A 0.25-s run has no room for
    # the maximization and a solve after it, so it starts sampling; 0.5 s has.
    fresh = Allocator(cost_resolution=0.02)
    assert fresh.mean_work() == 1.0
    assert fresh.choose(horizon=0.25 / PRIOR_SOLVE_S) in ('nominal', 'uniform')
    assert fresh.choose(horizon=0.5 / PRIOR_SOLVE_S) == 'mpm'


def test_the_arm_with_the_cheaper_minima_gets_the_starts():
    allocator = Allocator(cost_resolution=0.02)
    feed(allocator, 'nominal', [3000.0, 2500.0, 3500.0, 2800.0])
    allocator.maximization_done()
    feed(allocator, 'mpm', [300.0, 150.0, 500.0, 250.0])
    feed(allocator, 'uniform', [1500.0, 9000.0, 4000.0, 30000.0])
    values = {arm: allocator.value(arm, horizon=20 * WORK) for arm in ARMS}
    assert values['mpm'] > values['uniform'] > values['nominal'] > 0
    assert allocator.choose(horizon=20 * WORK) == 'mpm'
    # Thompson draws: mostly the same choice, not always, and reproducible from the generator.
    picks = [allocator.choose(20 * WORK, np.random.default_rng([7, i])) for i in range(200)]
    assert picks.count('mpm') > 150
    assert picks == [allocator.choose(20 * WORK, np.random.default_rng([7, i]))
                     for i in range(200)]


def test_an_untried_arm_is_not_made_attractive_by_the_gap_between_two_tried_ones():
    # Max-σ-Min's minima cost ~10, nominal sampling's ~400 (asinh units 3.7 apart), each arm
    # tight about its own mean. The untried uniform arm takes the pooled mean and the spread
    # *within* arms: its tail does not reach Max-σ-Min's. (Pooling the spread of all four
    # values, about 1.9, made its value 0.998 against Max-σ-Min's 1.34: tried at once.)
    allocator = Allocator(cost_resolution=1e-3)
    allocator.maximization_done()
    feed(allocator, 'mpm', [10.0, 12.0])
    feed(allocator, 'nominal', [400.0, 480.0])
    horizon = 20 * WORK
    values = {arm: allocator.value(arm, horizon) for arm in ARMS}
    assert values['uniform'] < 0.01 * values['mpm']
    assert values['nominal'] < 0.01 * values['mpm']
    assert allocator.choose(horizon) == 'mpm'


def test_before_any_minimum_the_arm_that_certifies_most_often():
    allocator = Allocator(cost_resolution=0.02)
    feed(allocator, 'nominal', [None, None, None])
    allocator.maximization_done()
    feed(allocator, 'mpm', [None])
    feed(allocator, 'uniform', [None, None, None])
    # Only one failure for mpm: the best chance of a first certified minimum.
    assert allocator.choose(horizon=10 * WORK) == 'mpm'
    assert allocator.value('mpm', 0.0) == 0.0  # nothing fits: no value


def test_a_spent_maximization_is_no_longer_an_overhead():
    before = Allocator(cost_resolution=0.02)
    feed(before, 'nominal', [3000.0])
    after = Allocator(cost_resolution=0.02)
    feed(after, 'nominal', [3000.0])
    after.maximization_done()
    assert after.value('mpm', 4 * WORK) > before.value('mpm', 4 * WORK)


def test_one_worker_with_a_solve_limit_is_reproducible(search):
    config = RunConfig(strategy='auto', budget_s=60.0, max_solves=6, seed=3, workers=1)
    first, second = search.run(SPEC, config), search.run(SPEC, config)
    assert first.stop_reason == second.stop_reason == 'max_solves'
    assert first.stats.local_solves == 6
    assert first.stats.arm_solves == second.stats.arm_solves
    assert sum(n for _, n in first.stats.arm_solves) == 6
    assert [m.cost for m in first.minima] == pytest.approx([m.cost for m in second.minima])
    assert first.minima and all(m.kkt_residual <= 1e-4 for m in first.minima)
    # Max-σ-Min's arm was tried (the horizon held its maximization): one maximization, lazily.
    assert dict(first.stats.arm_solves)['mpm'] >= 1
    assert first.local_maximum is not None and first.stats.maximization_s is not None
    problem, _ = search.problem(SPEC)
    assert problem.cost(first.local_maximum.x) > problem.cost(problem.nominal_x)


def test_two_workers_share_an_auto_run_up_to_the_solve_limit(search):
    arms = []
    result = search.run(SPEC, RunConfig(strategy='auto', budget_s=60.0, max_solves=7, seed=5,
                                        workers=2),
                        on_solve=lambda solve, minima, new: arms.append(solve.arm))
    assert result.stop_reason == 'max_solves'
    assert result.stats.workers == 2 and result.stats.worker_failures == 0
    assert result.stats.local_solves == 7 == sum(n for _, n in result.stats.arm_solves)
    assert result.minima and set(arms) <= set(ARMS)
    # The next run of the pool is not disturbed by starts queued for this one.
    after = search.run(SPEC, RunConfig(strategy='nominal', budget_s=60.0, max_solves=2, seed=1,
                                       workers=2))
    assert after.stats.local_solves == 2 and after.stats.worker_failures == 0


def test_budget_posture_limit_and_cancel_end_an_auto_run(search):
    config = RunConfig(strategy='auto', budget_s=1.0, seed=2, workers=2)
    timed = search.run(SPEC, config)
    # The solves in flight stop at their next iteration: within the grace, and slack.
    assert timed.stop_reason == 'budget'
    assert timed.stats.elapsed_s < config.budget_s + config.grace_s + 0.4
    capped = search.run(SPEC, RunConfig(strategy='auto', budget_s=60.0, max_postures=2,
                                        seed=2))
    assert capped.stop_reason == 'max_postures' and len(capped.minima) == 2
    cancel = threading.Event()
    cancel.set()
    cancelled = search.run(SPEC, RunConfig(strategy='auto', budget_s=60.0, seed=2),
                           cancel=cancel)
    assert cancelled.stop_reason == 'cancelled' and not cancelled.minima


def test_auto_on_a_plain_function_ends_at_its_minima():
    spec = FunctionSpec(cost=paper_counterexample, lower=(-3.0, -3.0), upper=(3.0, 3.0))
    result = run_search(spec, RunConfig(strategy='auto', budget_s=60.0, max_solves=30, seed=1,
                                        sigma=0.3))
    assert result.stop_reason == 'max_solves' and result.stats.local_solves == 30
    assert 1 <= len(result.minima) <= 2
    for minimum in result.minima:
        assert any(np.allclose(minimum.x, target, atol=1e-2) for target in ([-1, 0], [1, 2]))


def test_cli_runs_auto(tmp_path, capsys):
    out = tmp_path / 'auto.json'
    assert run(['--strategy', 'auto', '--budget', '30', '--max-solves', '3', '--seed', '1',
                '--workers', '1', '--json', str(out), '--quiet']) == 0
    doc = json.loads(out.read_text())
    assert doc['strategy'] == 'auto' and doc['stats']['local_solves'] == 3
    assert 'auto:' in capsys.readouterr().out
