"""A worker's problem cache gives the memory of the problems it drops back to the system."""

from dataclasses import replace
import os

import numpy as np
from robots import CONFIG

from mpm_ros.core.obstacles import Obstacle
from mpm_ros.core.problem import PostureSpec
from mpm_ros.core.workers import ProblemCache
from mpm_ros.tools.soak import resources

# Measured on S1, one problem with its solver and a solve: ~15 MB live. Over ten problems
# built, at most two kept, the process grew by 31–46 MB (one or two live problems); without
# giving the freed heap back by 53 MB after the fifth and 117 MB after the tenth, growing by
# ~14 MB a problem (glibc keeps the freed pieces).
GROWTH_MB = 75.0


def rss_mb() -> float:
    return resources(os.getpid()).rss_mb


def test_problems_dropped_from_the_cache_do_not_stay_in_the_process():
    base = PostureSpec(str(CONFIG))
    cache = ProblemCache(size=2)

    def moved(i):
        return replace(base, obstacles=(Obstacle('bar', 'box', (0.1, 0.1, 0.1),
                                                 (1.0 + 0.01 * i, 0.0, 0.5), (0, 0, 0, 1)),))

    first, _ = cache.get(moved(0))
    assert cache.get(moved(0))[0] is first  # a cached problem is not rebuilt
    before = rss_mb()
    growth = []
    for i in range(1, 11):
        problem, solver = cache.get(moved(i))
        solver.solve(problem.perturb(problem.nominal_x, 0.3, np.random.default_rng(i)))
        growth.append(rss_mb() - before)
    print(f'\nRSS growth per problem built (MB): {[round(g) for g in growth]}')
    assert max(growth[4:]) < GROWTH_MB
