"""Where a chosen suggestion's neighbours lie: a fixed number of solves around it, by σ.

The first two suggestions of a default request (Max-σ-Min, 4 s, seed 4) on the default robot
are the chosen postures. Around each, ``SOLVES`` local solves per σ start from the local
mode's starts (:class:`~mpm_ros.core.strategies.LocalSampling`: the chosen posture + N(0, σ²)
on every joint, seed 21) with the chosen posture left out, as in a run: no budget, so the
figures do not depend on the machine's speed, only on how many solves a budget allows. Prints,
per chosen posture and σ, how many solves came back to it, the distinct others, their
joint-space distance to it (nearest; rad) and the median of the eight nearest that cost at
most twice as much (what the page would show with k = 8).

    .venv/bin/python docs/benchmarks/neighbours.py [SOLVES]     # default 30
"""

import math
import statistics
import sys
import time

import numpy as np

from mpm_ros.core.minima import DEFAULT_DISTINCT_THRESHOLD, MinimaSet, Minimum
from mpm_ros.core.problem import PostureSpec
from mpm_ros.core.robot import default_config_path
from mpm_ros.core.search import RunConfig, Search
from mpm_ros.core.selection import Neighbourhood, SelectionRule, select_minima
from mpm_ros.core.strategies import LocalSampling, Starts, local_solve

SIGMAS_DEG = (10.0, 20.0, 30.0)


def main() -> None:
    """Run the experiment (module docstring)."""
    solves = int(sys.argv[1]) if len(sys.argv) > 1 else 30
    spec = PostureSpec(str(default_config_path()))
    search = Search()
    problem, solver = search.problem(spec)
    rule = SelectionRule.for_nominal(problem.cost(problem.nominal_x))
    first = search.run(spec, RunConfig(strategy='mpm', budget_s=4.0, seed=4, workers=1))
    neighbour_rule = SelectionRule.for_neighbours(problem.cost_resolution, k=8)
    for suggestion in select_minima(first.minima, rule)[:2]:
        chosen = first.minima[suggestion.index]
        for sigma_deg in SIGMAS_DEG:
            starts = Starts(LocalSampling(), chosen.x, math.radians(sigma_deg), 21)
            minima = MinimaSet(DEFAULT_DISTINCT_THRESHOLD, problem.cost_resolution,
                               excluded=(chosen,))
            began = time.monotonic()
            certified = 0
            for index in range(solves):
                solve = local_solve(problem, solver, starts, index, time.monotonic() + 120.0,
                                    began, None)
                if not solve.certified or solve.flat_directions is None:
                    continue
                certified += 1
                minima.add(Minimum(x=solve.x, coordinates=problem.coordinates(solve.x),
                                   cost=solve.cost, flat_directions=solve.flat_directions,
                                   solve_index=index))
            found = minima.sorted()
            distances = sorted(float(np.linalg.norm(m.coordinates - chosen.coordinates))
                               for m in found)
            shown = select_minima(found, neighbour_rule,
                                  Neighbourhood(chosen.coordinates, chosen.cost))
            near = [s.from_centre for s in shown if s.from_centre is not None]
            print(f'chosen cost {chosen.cost:.0f}, σ {sigma_deg:g}°: {solves} solves '
                  f'({time.monotonic() - began:.0f} s), {certified} certified, '
                  f'{minima.returned} back to it, {len(found)} others, nearest '
                  f'{distances[0] if distances else math.nan:.2f} rad; {len(near)} within 2x, '
                  f'median of the nearest 8 '
                  f'{statistics.median(near) if near else math.nan:.2f} rad', flush=True)
    search.close()


if __name__ == '__main__':  # worker processes import this module
    main()
