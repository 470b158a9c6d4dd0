"""A budget is a budget, whatever the worker count; worker counts and seeds are checked.

The time bounds are on the run's own reported ``elapsed_s`` (its clock starts once every
worker process is up, ``setup_s``), with slack for a machine several times slower than ours;
before the workers were started ahead of the clock, a 0.5 s run with two workers reported
1.03 s here and one with four 1.08 s.
"""

import json
import math
import subprocess
import sys

import pytest

from mpm_ros.core.errors import ConfigError
from mpm_ros.core.generic import FunctionSpec
from mpm_ros.core.problem import PostureSpec
from mpm_ros.core.robot import default_config_path
from mpm_ros.core.search import (
    FAILED_STARTS_TO_STOP,
    GRACE_MIN_S,
    RunConfig,
    Search,
    run_search,
)
from mpm_ros.core.workers import WORKERS_PER_CORE, max_workers, usable_cores
from mpm_ros.tools.cli import run as cli

SPEC = PostureSpec(str(default_config_path()))
# Beyond the grace: one SQP iteration or certificate of this process's solve in flight, on a
# machine several times slower than ours (measured here: 5–45 ms past the budget, load 5).
SLACK_S = 0.3


def always_raises(x):
    """A model that raises wherever a start can be (as a broken setting fails every start).

    Around the centre of the box (where the problem is checked when it is built) it evaluates.
    """
    if abs(x).max() > 1e-3:
        raise RuntimeError('simulated model failure')
    return 0.0


def never_finite(x):
    """A model that is NaN wherever a start can be: every solve ends without a usable point."""
    return math.nan if abs(x).max() > 1e-3 else 0.0


# The most this machine allows (cores × 2), up to 8: a 64-core runner would start 128.
MOST_WORKERS = min(max_workers(), 8)


@pytest.mark.parametrize('workers', sorted({1, 2, MOST_WORKERS}))
def test_a_half_second_budget_ends_within_its_grace_for_any_allowed_worker_count(workers):
    search = Search()  # a cold pool: starting the workers is part of the test
    try:
        config = RunConfig(strategy='mpm', budget_s=0.5, seed=1, workers=workers)
        result = search.run(SPEC, config)
    finally:
        search.close()
    stats = result.stats
    assert result.stop_reason == 'budget'
    assert stats.workers == workers and stats.worker_failures == 0
    assert stats.budget_s == 0.5 and stats.setup_s >= 0.0
    assert config.grace_s == GRACE_MIN_S
    assert config.budget_s <= stats.elapsed_s < config.budget_s + config.grace_s + SLACK_S, stats
    print(f'{workers} workers: {stats.elapsed_s:.3f} s for a 0.5 s budget '
          f'(setup {stats.setup_s:.2f} s, {stats.local_solves} solves)')


def test_the_grace_is_a_share_of_long_budgets():
    assert RunConfig(budget_s=0.5).grace_s == pytest.approx(0.1)
    assert RunConfig(budget_s=10.0).grace_s == pytest.approx(0.5)


@pytest.mark.parametrize('workers', [0, -3, max_workers() + 1, 999])
def test_worker_counts_the_machine_cannot_run_are_refused_by_the_library(workers):
    with pytest.raises(ConfigError, match='workers must be'):
        RunConfig(workers=workers)
    with pytest.raises(ConfigError, match='workers must be'):
        Search().warm(workers)


def test_the_largest_allowed_worker_count_is_named_in_the_refusal():
    with pytest.raises(ConfigError) as refused:
        RunConfig(workers=999)
    assert f'at most {max_workers()} on this machine' in str(refused.value)
    assert f'{usable_cores()} cores' in str(refused.value)
    assert RunConfig(workers=max_workers()).effective_workers == max_workers()
    assert RunConfig(workers=None).effective_workers == usable_cores()


def test_an_absurd_worker_count_is_one_line_and_exit_2_in_the_cli():
    done = subprocess.run([sys.executable, '-m', 'mpm_ros.tools.cli', '--workers', '999',
                           '--budget', '0.5'], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        f'mpm-suggest: error: workers must be at most {max_workers()} on this machine '
        f'({WORKERS_PER_CORE} per core, {usable_cores()} cores), got 999']
    assert done.stdout == ''


def test_a_negative_seed_is_refused_by_the_library():
    for seed in (-1, -7, 1.5, True):
        with pytest.raises(ConfigError, match='seed must be a non-negative integer'):
            RunConfig(seed=seed)
    assert RunConfig(seed=0).seed == 0 and RunConfig(seed=None).seed is None


def test_seed_minus_one_is_a_fresh_seed_in_the_cli_as_on_the_node(tmp_path, capsys):
    out = tmp_path / 'run.json'
    code = cli(['--seed', '-1', '--budget', '60', '--max-solves', '2', '--workers', '1',
                '--quiet', '--json', str(out)])
    assert code in (0, 1)
    doc = json.loads(out.read_text())
    assert doc['seed'] >= 0
    assert doc['stats']['local_solves'] == 2 and doc['stats']['dropped'] == 0
    assert not [w for w in doc['warnings'] if 'dropped' in w]
    assert cli(['--seed', '-2', '--quiet']) == 2
    assert 'seed must be a non-negative integer' in capsys.readouterr().err


@pytest.mark.parametrize('cost, reason', [
    (always_raises, 'RuntimeError: simulated model failure'),
    (never_finite, 'the local solve ended nonfinite'),
])
@pytest.mark.parametrize('workers', [1, 2])
def test_a_run_whose_every_start_fails_stops_after_a_few_and_says_why(workers, cost, reason):
    spec = FunctionSpec(cost=cost, lower=(-1.0, -1.0), upper=(1.0, 1.0))
    result = run_search(spec, RunConfig(strategy='uniform', budget_s=60.0, seed=0,
                                        workers=workers))
    stats = result.stats
    assert result.stop_reason == 'failed'
    assert not result.minima
    # A few starts, not a budget's worth (37 330 in one second before this rule).
    assert FAILED_STARTS_TO_STOP <= stats.dropped < FAILED_STARTS_TO_STOP + 50
    assert stats.elapsed_s < 30.0
    assert result.warnings[0].startswith('stopped: the first')
    assert reason in result.warnings[0]
    # One warning per reason, with its count, not one per start.
    assert len(result.warnings) <= 3, result.warnings
    assert math.isfinite(stats.elapsed_s)

