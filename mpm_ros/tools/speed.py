"""``mpm-speed``: the project's local solver against the SLSQP reference (a benchmark).

For each strategy and seed, runs the same search twice in this one process — once with the
project's SQP, once with scipy's SLSQP (:mod:`mpm_ros.core.slsqp`) —, same problem, same starts
(same seed, and Max-σ-Min's local maximum found by the project's solver in both), same budget,
one worker, the two runs back to back so that the machine's load weighs on both alike. Every
minimum either returns is certified the same way (:mod:`mpm_ros.core.certificate`). Prints,
per strategy, the medians over the seeds of: certified minima per second, distinct certified
minima, best and median cost, time to the first certified minimum (from the call,
maximization included), and the ratio of the two solvers' rates; ``--json`` writes every run.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
import json
import math
import os
from pathlib import Path
import statistics

from mpm_ros.core.obstacles import Obstacle
from mpm_ros.core.problem import PostureSpec
from mpm_ros.core.robot import default_config_path
from mpm_ros.core.search import RunConfig, RunResult, Search
from mpm_ros.core.sqp import SqpSettings
from mpm_ros.core.strategies import LOCAL_SOLVERS, STRATEGIES

# S2 (paper section IV): a bar in front of the robot at chest height.
BAR = Obstacle('bar', 'box', (0.1, 1.0, 0.1), position=(0.45, 0.0, 1.1))
SCENARIOS = ('S1', 'S2')
# The local solvers compared: the two of --local-solver, and the SQP's alternatives (its QPs by
# OSQP instead of DAQP; the Gauss–Newton model of the cost instead of BFGS on the Lagrangian).
SOLVERS: dict[str, tuple[str, SqpSettings]] = {
    'sqp': ('sqp', SqpSettings()),
    'slsqp': ('slsqp', SqpSettings()),
    'sqp-osqp': ('sqp', SqpSettings(qp_solver='osqp')),
    'sqp-gauss-newton': ('sqp', SqpSettings(hessian='gauss-newton')),
}


def scenario_spec(name: str) -> PostureSpec:
    """S1 (no obstacle) or S2 (the bar) on the default robot."""
    obstacles = (BAR,) if name == 'S2' else ()
    return PostureSpec(str(default_config_path()), obstacles=obstacles)


def run_row(result: RunResult, solver: str) -> dict[str, float | str | int | None]:
    """The figures of one run."""
    s = result.stats
    costs = sorted(m.cost for m in result.minima)
    return {
        'strategy': result.strategy, 'solver': solver, 'seed': result.seed,
        'elapsed_s': s.elapsed_s, 'local_solves': s.local_solves, 'certified': s.certified,
        'stalled': s.stalled, 'distinct': s.distinct,
        'certified_per_s': s.certified / s.elapsed_s,
        'best': costs[0] if costs else None,
        'median': statistics.median(costs) if costs else None,
        'first_s': s.time_to_first_s, 'maximization_s': s.maximization_s,
    }


def _median(rows: Sequence[dict[str, float | str | int | None]], key: str) -> float:
    values = [float(v) for r in rows if isinstance(v := r[key], (int, float))]
    return statistics.median(values) if values else math.nan


def summary(rows: Sequence[dict[str, float | str | int | None]],
            strategies: Sequence[str], solvers: Sequence[str]) -> str:
    """The table of medians (markdown), one line per strategy and solver."""
    lines = ['| strategy | solver | certified minima / s | distinct certified | best cost | '
             'median cost | first certified (s) | rate vs slsqp |',
             '|---|---|---|---|---|---|---|---|']
    for strategy in strategies:
        rates = {}
        for solver in solvers:
            mine = [r for r in rows if r['strategy'] == strategy and r['solver'] == solver]
            rates[solver] = _median(mine, 'certified_per_s')
        for solver in solvers:
            mine = [r for r in rows if r['strategy'] == strategy and r['solver'] == solver]
            reference = rates.get('slsqp', math.nan)
            ratio = f'{rates[solver] / reference:.1f}×' if reference > 0 else '—'
            lines.append(
                f'| {strategy} | {solver} | {rates[solver]:.2f} | '
                f'{_median(mine, "distinct"):.0f} | {_median(mine, "best"):.1f} | '
                f'{_median(mine, "median"):.1f} | {_median(mine, "first_s"):.2f} | '
                f'{ratio} |')
    return '\n'.join(lines)


def main(argv: Sequence[str] | None = None) -> None:
    """Parse, run every (seed, strategy, solver), print each run and the table of medians."""
    parser = argparse.ArgumentParser(prog='mpm-speed', description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--strategies', default=','.join(STRATEGIES),
                        help='comma-separated, from: ' + ', '.join(STRATEGIES))
    parser.add_argument('--solvers', default=','.join(LOCAL_SOLVERS),
                        help='comma-separated, from: ' + ', '.join(SOLVERS) + " (the SQP's "
                        "variants find Max-σ-Min's maximum with their own settings)")
    parser.add_argument('--budget', type=float, default=10.0, help='seconds per run')
    parser.add_argument('--seeds', type=int, default=3)
    parser.add_argument('--scenario', choices=SCENARIOS, default='S1')
    parser.add_argument('--json', type=Path, help='write every run here')
    args = parser.parse_args(argv)
    strategies = [s for s in args.strategies.split(',') if s]
    solvers = [s for s in args.solvers.split(',') if s]
    for name, chosen, valid in (('strategy', strategies, STRATEGIES),
                                ('solver', solvers, tuple(SOLVERS))):
        unknown = [c for c in chosen if c not in valid]
        if unknown:
            parser.error(f'unknown {name} {unknown[0]!r}; valid: {", ".join(valid)}')
    spec = scenario_spec(args.scenario)
    search = Search()
    rows = []
    try:
        search.problem(spec)
        for seed in range(args.seeds):
            for strategy in strategies:
                for solver in solvers:
                    # The project's solver finds Max-σ-Min's local maximum in both runs:
                    # the same starts for both local solvers.
                    local_solver, settings = SOLVERS[solver]
                    result = search.run(spec, RunConfig(
                        strategy=strategy, budget_s=args.budget, seed=seed, workers=1,
                        local_solver=local_solver, centre_solver='sqp', sqp=settings))
                    row = run_row(result, solver)
                    rows.append(row)
                    print(f'{strategy:8s} {solver:16s} seed {seed}: {row["certified"]} certified '
                          f'({row["certified_per_s"]:.2f}/s) of {row["local_solves"]} solves, '
                          f'{row["distinct"]} distinct, best {row["best"]}', flush=True)
    finally:
        search.close()
    load = os.getloadavg()[0] if hasattr(os, 'getloadavg') else math.nan
    print(f'\n{args.scenario}, {args.budget:g} s per run, one worker, {args.seeds} seeds, '
          f'medians; load average at the end {load:.2f}\n')
    print(summary(rows, strategies, solvers))
    if args.json:
        args.json.write_text(json.dumps({'scenario': args.scenario, 'budget_s': args.budget,
                                         'load_average': load, 'runs': rows}, indent=1))


if __name__ == '__main__':
    main()
