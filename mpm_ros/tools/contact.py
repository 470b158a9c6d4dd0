"""The contact model's benchmark: what holdable feet wrenches cost, and what they change.

``python -m mpm_ros.tools.contact`` measures, on the default robot (S1), in one process:

1. **Cost per evaluation** of each cost mode at the same postures (the nominal perturbed by
   σ = 20° and projected onto the feet): the median time of ``evaluate`` (value, equalities,
   groups: what a line-search trial costs) and of ``linearize`` (plus every derivative: what an
   accepted step costs). ``contact`` solves the 12-variable wrench QP at each evaluation;
   ``unconstrained-wrench`` is the least-squares distribution under the equilibrium only.
2. **What the old cost returned**: a run with ``unconstrained-wrench`` (same strategy, budget,
   seed), each returned posture judged by its own least-squares wrenches — a foot that pulls
   (f_z < 0), a centre of pressure outside a sole, a friction use above 1 — and by the contact
   model (can any distribution within the contact rows hold it?). The same run with
   ``contact`` beside it: certified minima, best cost, and that none of its postures needs any
   of these.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Sequence
from functools import partial
import json
import math
from pathlib import Path
import statistics
import time

import numpy as np

from mpm_ros.core.posture import Posture
from mpm_ros.core.problem import PostureProblem, PostureSpec, ProblemSettings
from mpm_ros.core.robot import default_config_path
from mpm_ros.core.search import RunConfig, Search
from mpm_ros.core.terms.static_torque import COST_MODES, CostMode

ROW_TOLERANCE = 1e-6  # N, m, and friction use: what counts as outside a contact row


def spec(mode: CostMode) -> PostureSpec:
    """S1 on the default robot with the cost ``mode``."""
    return PostureSpec(str(default_config_path()), settings=ProblemSettings(cost=mode))


def sample_postures(problem: PostureProblem, count: int, seed: int) -> list[np.ndarray]:
    """``count`` postures: the nominal perturbed by 20° and projected onto the feet."""
    rng = np.random.default_rng(seed)
    postures: list[np.ndarray] = []
    while len(postures) < count:
        projected = problem.project(problem.perturb(problem.nominal_x, math.radians(20.0), rng))
        if projected is not None:
            postures.append(projected)
    return postures


def seconds_per_call(call: Callable[[], object], repeats: int) -> float:
    """Mean seconds of ``call()`` over ``repeats`` calls."""
    began = time.perf_counter()
    for _ in range(repeats):
        call()
    return (time.perf_counter() - began) / repeats


def evaluation_costs(search: Search, count: int, repeats: int,
                     seed: int) -> dict[str, dict[str, float]]:
    """Median µs of ``evaluate`` and ``linearize`` per cost mode, at the same postures.

    The modes take turns at each posture, so that a change of the machine's load weighs on
    all of them alike.
    """
    problems = {mode: search.problem(spec(mode))[0] for mode in COST_MODES}
    points = sample_postures(problems['contact'], count, seed)
    timings: dict[str, dict[str, list[float]]] = {
        mode: {'evaluate_us': [], 'linearize_us': []} for mode in COST_MODES}
    for x in points:
        for mode, problem in problems.items():
            evaluation = problem.evaluate(x)
            timings[mode]['evaluate_us'].append(
                1e6 * seconds_per_call(partial(problem.evaluate, x), repeats))
            timings[mode]['linearize_us'].append(
                1e6 * seconds_per_call(partial(problem.linearize, evaluation, True, False),
                                       repeats))
    return {mode: {key: statistics.median(values) for key, values in figures.items()}
            for mode, figures in timings.items()}


def needs(posture: Posture) -> dict[str, bool]:
    """Which unholdable loads the posture's own wrench distribution asks for.

    Beyond ``ROW_TOLERANCE`` (the wrench QP's rows hold to rounding, ~1e-9, not exactly).
    """
    return {
        'pulls': any(f.normal_force < -ROW_TOLERANCE for f in posture.feet),
        'cop_outside': any(f.cop_margin is not None and f.cop_margin < -ROW_TOLERANCE
                           for f in posture.feet),
        'slides': any(f.friction_use is not None and f.friction_use > 1.0 + ROW_TOLERANCE
                      for f in posture.feet),
    }


def returned_postures(search: Search, strategy: str, budget_s: float, seed: int,
                      cheapest: int) -> dict[str, dict[str, object]]:
    """The same S1 run under both wrench models, each returned posture judged."""
    spec_of = {mode: spec(mode) for mode in ('unconstrained-wrench', 'contact')}
    contact_problem, _ = search.problem(spec_of['contact'])
    out: dict[str, dict[str, object]] = {}
    for mode, posture_spec in spec_of.items():
        problem, _ = search.problem(posture_spec)
        result = search.run(posture_spec, RunConfig(strategy=strategy, budget_s=budget_s,
                                                    seed=seed, workers=1))
        verdicts = []
        for minimum in result.minima:
            posture = problem.posture(minimum.x)
            verdict: dict[str, object] = dict(needs(posture), cost=posture.cost)
            margins = [f.cop_margin for f in posture.feet if f.cop_margin is not None]
            verdict['cop_margin'] = min(margins) if margins else None
            verdict['holdable'] = contact_problem.check(minimum.x).holdable
            verdicts.append(verdict)

        def count(rows: Sequence[dict[str, object]], key: str, value: bool = True) -> int:
            return sum(1 for r in rows if r[key] is value)

        margins = [float(v['cop_margin']) for v in verdicts  # type: ignore[arg-type]
                   if v['cop_margin'] is not None]
        row: dict[str, object] = {'certified_minima': len(verdicts),
                                  'best_cost': verdicts[0]['cost'] if verdicts else None,
                                  'worst_cop_margin_m': min(margins) if margins else None}
        for label, rows in (('all', verdicts), (f'cheapest_{cheapest}', verdicts[:cheapest])):
            row[label] = {'postures': len(rows), 'pulls': count(rows, 'pulls'),
                          'cop_outside': count(rows, 'cop_outside'),
                          'slides': count(rows, 'slides'),
                          'not_holdable': count(rows, 'holdable', False)}
        out[mode] = row
    return out


def report(costs: dict[str, dict[str, float]], runs: dict[str, dict[str, object]],
           cheapest: int) -> str:
    """Markdown tables of both measurements."""
    lines = ['| cost mode | evaluate (µs) | linearize (µs) |', '|---|---|---|']
    lines += [f'| {mode} | {c["evaluate_us"]:.0f} | {c["linearize_us"]:.0f} |'
              for mode, c in costs.items()]
    lines += ['', '| run with | certified minima | best cost (N·m)² | postures judged | pulls | '
              'CoP outside a sole | slides | not holdable |', '|---|---|---|---|---|---|---|---|']
    for mode, row in runs.items():
        best = row['best_cost']
        for label in ('all', f'cheapest_{cheapest}'):
            judged = row[label]
            assert isinstance(judged, dict)
            lines.append(
                f'| {mode} ({label.replace("_", " ")}) | {row["certified_minima"]} | '
                f'{best if best is None else f"{best:.1f}"} | {judged["postures"]} | '
                f'{judged["pulls"]} | {judged["cop_outside"]} | {judged["slides"]} | '
                f'{judged["not_holdable"]} |')
    return '\n'.join(lines)


def main(argv: Sequence[str] | None = None) -> None:
    """Measure and print (module docstring)."""
    parser = argparse.ArgumentParser(prog='python -m mpm_ros.tools.contact',
                                     description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--postures', type=int, default=50, help='postures timed per mode')
    parser.add_argument('--repeats', type=int, default=20, help='calls timed per posture')
    parser.add_argument('--strategy', default='mpm', help='strategy of the two runs')
    parser.add_argument('--budget', type=float, default=10.0, help='seconds per run')
    parser.add_argument('--seed', type=int, default=1, help='seed of both runs')
    parser.add_argument('--cheapest', type=int, default=10, help='size of the cheapest group')
    parser.add_argument('--json', default=None, help='write the figures as JSON')
    args = parser.parse_args(argv)
    search = Search()
    try:
        costs = evaluation_costs(search, args.postures, args.repeats, args.seed)
        runs = returned_postures(search, args.strategy, args.budget, args.seed, args.cheapest)
    finally:
        search.close()
    print(report(costs, runs, args.cheapest))
    if args.json:
        Path(args.json).write_text(json.dumps({'evaluation': costs, 'runs': runs}, indent=1))


if __name__ == '__main__':
    main()
