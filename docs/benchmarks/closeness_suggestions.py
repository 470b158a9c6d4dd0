"""How far the k = 8 suggestions lie from the nominal under the closeness term, per weight.

S1 (the default robot, no obstacle); for each weight w ((N·m)² per rad², the arguments) 4-s runs
of Max-σ-Min, nominal sampling and auto, seeds 1–3, one worker. The suggestions are chosen by
the node's rule (``SelectionRule.for_nominal``). Prints, per strategy, the mean over the seeds
of: the suggestions' count, the cheapest posture's distance to the nominal, the suggestions'
median and largest distance (rad), and the best cost.

    .venv/bin/python docs/benchmarks/closeness_suggestions.py 1000 1500 3000
"""

import sys

import numpy as np

from mpm_ros.core.options import RunConfig
from mpm_ros.core.problem import PostureSpec, ProblemSettings
from mpm_ros.core.robot import default_config_path
from mpm_ros.core.search import Search
from mpm_ros.core.selection import SelectionRule, select_minima

search = Search()
for weight in [float(arg) for arg in sys.argv[1:]]:
    spec = PostureSpec(str(default_config_path()),
                       settings=ProblemSettings(nominal_weight=weight))
    problem, _ = search.problem(spec)
    rule = SelectionRule.for_nominal(problem.cost(problem.nominal_x))
    nominal = problem.coordinates(problem.nominal_x)
    for strategy in ('mpm', 'nominal', 'auto'):
        rows = []
        for seed in (1, 2, 3):
            run = search.run(spec, RunConfig(strategy=strategy, budget_s=4.0, seed=seed,
                                             workers=1))
            if not run.minima:
                print(f'w={weight:g} {strategy} seed {seed}: no minimum in 4 s')
                continue
            suggested = select_minima(run.minima, rule)
            distances = [np.linalg.norm(run.minima[s.index].coordinates - nominal)
                         for s in suggested]
            rows.append((len(suggested),
                         np.linalg.norm(run.minima[0].coordinates - nominal),
                         np.median(distances), max(distances), run.minima[0].cost))
        count, best, median, farthest, cost = np.mean(rows, axis=0)
        print(f'w={weight:g} {strategy}: {count:.1f} suggestions, the cheapest {best:.2f} rad '
              f'from the nominal, suggestions median {median:.2f} largest {farthest:.2f} rad, '
              f'best cost {cost:.0f}', flush=True)
