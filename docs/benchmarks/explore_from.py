"""How far a run centred at a chosen suggestion ("more like this") lands from it.

A 3-s Max-σ-Min run on the default robot (seed 1); three of its suggestions (ranks 2–4) are sent
back as the centre (``RunConfig.explore_from``, what ``~/explore_from`` sets) of 3-s runs
(seed 2) of Max-σ-Min and of nominal sampling at σ = 5°, 10° and 20°. Prints, per run, how
many certified minima it found and their joint-space distance (rad) to the chosen posture.

    .venv/bin/python docs/benchmarks/explore_from.py
"""

import math

import numpy as np

from mpm_ros.core.options import RunConfig
from mpm_ros.core.problem import PostureSpec
from mpm_ros.core.robot import default_config_path
from mpm_ros.core.search import Search
from mpm_ros.core.selection import SelectionRule, select_minima

spec = PostureSpec(str(default_config_path()))
search = Search()
problem, _ = search.problem(spec)
names = list(problem.joint_names)
first = search.run(spec, RunConfig(strategy='mpm', budget_s=3.0, seed=1, workers=1))
rule = SelectionRule.for_nominal(problem.cost(problem.nominal_x))
for suggestion in select_minima(first.minima, rule)[1:4]:
    chosen = first.minima[suggestion.index].coordinates
    centre = tuple(zip(names, chosen))
    for strategy, sigma_deg in (('mpm', None), ('nominal', 5.0), ('nominal', 10.0),
                                ('nominal', 20.0)):
        sigma = None if sigma_deg is None else math.radians(sigma_deg)
        run = search.run(spec, RunConfig(strategy=strategy, sigma=sigma, budget_s=3.0, seed=2,
                                         workers=1, explore_from=centre))
        from_centre = np.linalg.norm(problem.coordinates(run.centre_x) - chosen)
        if not run.minima:
            print(f'suggestion {suggestion.index + 1}: {strategy}: no minimum in 3 s')
            continue
        distances = np.array([np.linalg.norm(m.coordinates - chosen) for m in run.minima])
        print(f'suggestion {suggestion.index + 1} (cost {suggestion.cost:.0f}): {strategy} '
              f'σ {sigma_deg or 5:g}°: centre {from_centre:.2f} rad away, '
              f'{len(run.minima)} minima at {distances.min():.2f}–{distances.max():.2f} rad '
              f'(median {np.median(distances):.2f})', flush=True)
