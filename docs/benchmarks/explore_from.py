"""What "more like this" gives: 3-s runs around a chosen suggestion, by explore mode.

A default request (Max-σ-Min, 2 s, seed 1; longer when it finds fewer than four suggestions)
on the default robot; each of its first four suggestions is sent back as the centre
(``RunConfig.explore_from``, what ``~/explore_from`` sets) of 3-s runs (seed 2):

* ``local`` (the default ``explore_mode``): the chosen posture's neighbours, whatever the
  strategy, with one worker and with two;
* ``strategy`` with Max-σ-Min (what "more like this" did before) and with nominal sampling.

Each run's k = 8 suggestions are chosen as the node does (neighbours: the nearest within
twice the chosen posture's cost; otherwise the default rule). Prints, per run, the local
solves, how many came back to the chosen posture, the suggestions other than the chosen
posture (distinct from it by the project's rule), their joint-space distance to it (nearest,
median; rad) and their largest cost as a multiple of the chosen one's, then the issue's
target per mode (>= 4 suggestions, nearest <= 0.5 rad, median <= 1.5 rad, each within 2x).

    .venv/bin/python docs/benchmarks/explore_from.py
"""

import os
import statistics
import time

import numpy as np

from mpm_ros.core.minima import DEFAULT_DISTINCT_THRESHOLD, same_minimum
from mpm_ros.core.problem import PostureSpec
from mpm_ros.core.robot import default_config_path
from mpm_ros.core.search import RunConfig, Search
from mpm_ros.core.selection import SelectionRule, select_minima

BUDGET_S = 3.0
MODES = (('local', 'mpm', 1), ('local', 'mpm', 2), ('strategy', 'mpm', 1),
         ('strategy', 'nominal', 1))


def main() -> None:
    """Run the benchmark (module docstring)."""
    spec = PostureSpec(str(default_config_path()))
    search = Search()
    problem, _ = search.problem(spec)
    nominal_cost = problem.cost(problem.nominal_x)
    rule = SelectionRule.for_nominal(nominal_cost)
    neighbour_rule = SelectionRule.for_neighbours(problem.cost_resolution)
    budget = 2.0
    while True:
        first = search.run(spec, RunConfig(strategy='mpm', budget_s=budget, seed=1, workers=1))
        chosen_ones = select_minima(first.minima, rule)[:4]
        if len(chosen_ones) == 4 or budget >= 16:
            break
        budget *= 2
    print(f'chosen: the first {len(chosen_ones)} suggestions of a {budget:g}-s mpm run (seed 1), '
          f'costs {[round(s.cost) for s in chosen_ones]} (N·m)²; load {os.getloadavg()[0]:.1f}',
          flush=True)
    search.warm(2)
    rows: dict[tuple[str, str, int], list[tuple[int, float, float, float]]] = {}
    for suggestion in chosen_ones:
        chosen = first.minima[suggestion.index]
        centre = tuple(zip(problem.joint_names, chosen.coordinates))
        for mode, strategy, workers in MODES:
            began = time.monotonic()
            run = search.run(spec, RunConfig(strategy=strategy, budget_s=BUDGET_S, seed=2,
                                             workers=workers, explore_from=centre,
                                             explore_mode=mode))
            picked = select_minima(run.minima, neighbour_rule if run.neighbourhood else rule,
                                   run.neighbourhood)
            others = [run.minima[s.index] for s in picked
                      if not same_minimum(chosen, run.minima[s.index], DEFAULT_DISTINCT_THRESHOLD,
                                          problem.cost_resolution)]
            distances = [float(np.linalg.norm(m.coordinates - chosen.coordinates)) for m in others]
            ratio = max((m.cost / chosen.cost for m in others), default=float('nan'))
            nearest = min(distances, default=float('nan'))
            median = statistics.median(distances) if distances else float('nan')
            rows.setdefault((mode, strategy, workers), []).append(
                (len(others), nearest, median, ratio))
            print(f'suggestion {suggestion.index + 1} (cost {chosen.cost:.0f}) {mode:8s} '
                  f'{strategy:7s} {workers} worker(s): {run.stats.local_solves} solves, '
                  f'{run.stats.returned} back to it, {len(run.minima)} minima; {len(others)} '
                  f'suggestions other than it, nearest {nearest:.2f} rad, median {median:.2f} '
                  f'rad, costliest {ratio:.2f}x its cost ({time.monotonic() - began:.1f} s)',
                  flush=True)
    print(f'\nper mode, over the {len(chosen_ones)} chosen postures (target: >= 4 suggestions, '
          'nearest <= 0.5 rad, median <= 1.5 rad, each <= 2x):')
    for (mode, strategy, workers), found in rows.items():
        counts = [c for c, *_ in found]
        nearest = [n for _, n, _, _ in found if n == n]
        medians = [m for _, _, m, _ in found if m == m]
        ratios = [r for *_, r in found if r == r]
        met = sum(1 for c, n, m, r in found if c >= 4 and n <= 0.5 and m <= 1.5 and r <= 2.0)
        print(f'{mode} {strategy} {workers}w: suggestions {min(counts)}-{max(counts)}, nearest '
              f'{min(nearest, default=float("nan")):.2f}-{max(nearest, default=float("nan")):.2f}'
              f' rad, median {min(medians, default=float("nan")):.2f}-'
              f'{max(medians, default=float("nan")):.2f} rad, costliest '
              f'{max(ratios, default=float("nan")):.2f}x; target met {met}/{len(found)}')
    print(f'load at the end {os.getloadavg()[0]:.1f}')
    search.close()


if __name__ == '__main__':  # worker processes import this module
    main()
