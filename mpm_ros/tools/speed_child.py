"""One benchmark run per request, for ``mpm-speed`` (in its process or a child on another tree).

``mpm-speed --baseline DIR`` compares this checkout's engine with a frozen copy of an earlier one
(``git archive <commit> | tar -x -C DIR``): each engine runs in a child process of the same
interpreter and venv, started as ``python speed_child.py`` with ``PYTHONPATH`` set to its tree
(``DIR`` for the baseline, this checkout's for the current engine), reading one JSON request per
line on stdin and answering one JSON row per line on stdout. The scenarios and the solvers'
settings are defined here, from what every tree's core has (``PostureSpec``, ``Obstacle``,
``SqpSettings``, ``RunConfig``), so any engine since the project's speed table (commit 6b8cd8b)
can be measured against any later one, on the same problems.
"""

from __future__ import annotations

import json
import statistics
import sys
import time
from typing import Any

from mpm_ros.core.obstacles import Obstacle
from mpm_ros.core.problem import PostureSpec
from mpm_ros.core.robot import default_config_path
from mpm_ros.core.sqp import SqpSettings

# S2 (paper section IV): a bar in front of the robot at chest height.
BAR = Obstacle('bar', 'box', (0.1, 1.0, 0.1), position=(0.45, 0.0, 1.1))
SCENARIOS = ('S1', 'S2')
# The local solvers compared: the two of --local-solver, and the SQP's alternatives (its QPs by
# OSQP instead of DAQP; the Gauss–Newton model of the cost instead of BFGS on the Lagrangian),
# each with the settings of the tree that runs it.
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


def machine_probe() -> float:
    """Seconds for a 3-million-step Python loop: the speed of this machine, right now."""
    start = time.perf_counter()
    sum(i * i for i in range(3_000_000))
    return time.perf_counter() - start


def run_job(search: Any, job: dict[str, Any]) -> dict[str, Any]:
    """Run one search of ``job`` (scenario, strategy, solver, seed, budget_s) and report it."""
    from mpm_ros.core.search import RunConfig

    spec = scenario_spec(job['scenario'])
    search.problem(spec)  # built before the clock starts, as a warm node has it
    local_solver, settings = SOLVERS[job['solver']]
    # The project's SQP finds Max-σ-Min's local maximum in every run: the same starts for
    # every local solver.
    result = search.run(spec, RunConfig(
        strategy=job['strategy'], budget_s=job['budget_s'], seed=job['seed'], workers=1,
        local_solver=local_solver, centre_solver='sqp', sqp=settings))
    s = result.stats
    costs = sorted(m.cost for m in result.minima)
    return {
        'strategy': result.strategy, 'solver': job['solver'], 'seed': result.seed,
        'engine': job.get('engine', 'current'), 'elapsed_s': s.elapsed_s,
        'local_solves': s.local_solves, 'certified': s.certified, 'stalled': s.stalled,
        'dropped': s.dropped, 'distinct': s.distinct,
        'certified_per_s': s.certified / s.elapsed_s,
        'best': costs[0] if costs else None,
        'median': statistics.median(costs) if costs else None,
        'first_s': s.time_to_first_s, 'maximization_s': s.maximization_s,
    }


def main() -> None:
    """Serve run requests from stdin until it closes."""
    from mpm_ros.core.search import Search

    search = Search()
    try:
        for line in sys.stdin:
            job = json.loads(line)
            if job.get('probe'):
                print(json.dumps({'probe_s': machine_probe()}), flush=True)
                continue
            print(json.dumps(run_job(search, job)), flush=True)
    finally:
        search.close()


if __name__ == '__main__':
    main()
