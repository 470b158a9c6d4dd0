"""One benchmark run per request, for ``mpm-speed`` (in its process or a child on another tree).

``mpm-speed --baseline DIR`` compares this checkout's engine with a frozen copy of an earlier one
(``git archive <commit> | tar -x -C DIR``): each engine runs in a child process of the same
interpreter and venv, started as ``python speed_child.py`` with ``PYTHONPATH`` set to its tree
(``DIR`` for the baseline, this checkout's for the current engine), reading one JSON request per
line on stdin and answering one JSON row per line on stdout. It imports only what both trees
have (``mpm_ros.core.search``, ``mpm_ros.tools.speed``'s scenarios and solvers), so any engine
since the project's speed table (commit 6b8cd8b) can be measured against any later one.
"""

from __future__ import annotations

import json
import statistics
import sys
import time
from typing import Any


def machine_probe() -> float:
    """Seconds for a 3-million-step Python loop: the speed of this machine, right now."""
    start = time.perf_counter()
    sum(i * i for i in range(3_000_000))
    return time.perf_counter() - start


def run_job(search: Any, job: dict[str, Any]) -> dict[str, Any]:
    """Run one search of ``job`` (scenario, strategy, solver, seed, budget_s) and report it."""
    from mpm_ros.core.search import RunConfig
    from mpm_ros.tools.speed import SOLVERS, scenario_spec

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
    if sys.path and sys.path[0].endswith('tools'):
        sys.path.pop(0)  # run by path: this folder is not a package root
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
