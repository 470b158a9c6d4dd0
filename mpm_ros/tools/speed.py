"""``mpm-speed``: the speed benchmark of the posture engine (not a test).

Runs a strategy on the default robot (S1: biped stance, self-collision on, no obstacle) several
times and prints the median of each figure over the repeats, measured in this one run:
local solves per second, feasible distinct minima per second, time to the first feasible
suggestion (from the call, maximization included) and maximization time.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
import statistics

from mpm_ros.core.problem import PostureSpec
from mpm_ros.core.robot import default_config_path
from mpm_ros.core.search import RunConfig, Search
from mpm_ros.core.strategies import STRATEGIES


def main(argv: Sequence[str] | None = None) -> None:
    """Parse, run the repeats, print one line per repeat and the medians."""
    parser = argparse.ArgumentParser(prog='mpm-speed', description=__doc__)
    parser.add_argument('--strategy', choices=STRATEGIES, default='mpm')
    parser.add_argument('--budget', type=float, default=5.0, help='seconds per repeat')
    parser.add_argument('--repeats', type=int, default=5)
    parser.add_argument('--workers', type=int, default=1)
    args = parser.parse_args(argv)
    spec = PostureSpec(str(default_config_path()))
    search = Search()
    rows = []
    try:
        search.problem(spec)
        for seed in range(args.repeats):
            result = search.run(spec, RunConfig(strategy=args.strategy, budget_s=args.budget,
                                                seed=seed, workers=args.workers))
            s = result.stats
            row = {'solves_per_s': s.local_solves / s.elapsed_s,
                   'distinct_per_s': s.distinct / s.elapsed_s,
                   'feasible_per_s': s.feasible / s.elapsed_s,
                   'first_s': s.time_to_first_s if s.time_to_first_s is not None else float('nan'),
                   'max_s': s.maximization_s or 0.0,
                   'best': result.minima[0].cost if result.minima else float('nan')}
            rows.append(row)
            print(f'seed {seed}: ' + ', '.join(f'{k} {v:.3f}' for k, v in row.items()))
    finally:
        search.close()
    medians = {k: statistics.median(r[k] for r in rows) for k in rows[0]}
    print(f'median over {args.repeats} x {args.budget:g} s, {args.strategy}, '
          f'{args.workers} worker(s): ' + ', '.join(f'{k} {v:.3f}' for k, v in medians.items()))


if __name__ == '__main__':
    main()
