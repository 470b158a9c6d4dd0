"""The local solver's laboratory: variants of the SQP and the SLSQP reference on fixed starts.

Every variant solves the same starts — for each scenario (S1: no obstacle, S2: the bar, see
:mod:`mpm_ros.tools.speed`) and each start rule (``nominal``: the nominal + N(0, (20°)²);
``uniform``: uniform within the joint limits; ``mpm``: the certified local maximum + N(0, (5°)²),
that maximum found once per scenario by the *legacy* SQP settings, so the starts do not move when
the default does) start i of seed ``--seed``, exactly as a run draws them (:class:`Starts`) —
through :func:`~mpm_ros.core.strategies.local_solve`: the solve, its certificate, the saddle
escapes. The variants take turns on each start, so the machine's load weighs on all alike.

Counted per solve, in the solver's calls only (the certificate works on the bare problem):
iterations (all legs), evaluations (values at a point: ``evaluate``), linearizations
(derivatives at a point: ``linearize``, the Lagrangian gradients of a difference Hessian, and
SLSQP's ``fixed_linearization``, which is both an evaluation and a linearization), and the wall
time of the solver alone. Printed per (scenario, start rule, variant): medians and totals of
those, certified solves, certified minima per 1000 evaluations and per 1000 linearizations, the
median and best certified cost in (N·m)²; ``--json`` writes every solve.

    .venv/bin/python -m mpm_ros.tools.solver_lab --starts 20 --variants legacy,sqp,slsqp
"""

from __future__ import annotations

import argparse
import ast
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
import json
import math
import os
from pathlib import Path
import statistics
import time
from typing import Any

from mpm_ros.core.certificate import certify
from mpm_ros.core.errors import ConfigError, choices_message
from mpm_ros.core.linearization import Evaluation, Linearization, Sense
from mpm_ros.core.slsqp import SlsqpSolver
from mpm_ros.core.sqp import SqpResult, SqpSettings, SqpSolver
from mpm_ros.core.strategies import LocalSolver, Starts, local_solve, strategy_named
from mpm_ros.core.types import FloatArray
from mpm_ros.tools.speed import SCENARIOS, scenario_spec

START_RULES = ('nominal', 'uniform', 'mpm')
# The SQP as it was at 365c695 (refined pieces only once the model stalls), spelt out so that
# its row stays the same whatever the defaults become; it also finds Max-σ-Min's centre.
LEGACY = SqpSettings(refine='adaptive')
VARIANTS: dict[str, tuple[str, SqpSettings]] = {
    'legacy': ('sqp', LEGACY),
    'sqp': ('sqp', SqpSettings()),
    'gauss-newton': ('sqp', SqpSettings(hessian='gauss-newton', refine='adaptive')),
    'slsqp': ('slsqp', SqpSettings()),
}


@dataclass
class Counts:
    """Calls into the problem since the last reset."""

    evaluations: int = 0
    linearizations: int = 0
    refined: int = 0
    projections: int = 0


class CountingProblem:
    """A problem that counts the solver's calls (everything else passes through)."""

    # The calls are counted in the Python loop: no compiled one, which makes its own inside.
    compiled_sqp = None

    def __init__(self, problem: Any) -> None:
        """Wrap ``problem``."""
        self._problem = problem
        self.counts = Counts()

    def __getattr__(self, name: str) -> Any:
        """Everything not counted is the problem's own."""
        return getattr(self._problem, name)

    def evaluate(self, x: FloatArray) -> Evaluation:
        """Counted :meth:`PostureProblem.evaluate`."""
        self.counts.evaluations += 1
        return self._problem.evaluate(x)

    def linearize(self, evaluation: Evaluation, refine: bool,
                  curvature: bool = True) -> Linearization:
        """Counted :meth:`PostureProblem.linearize`."""
        self.counts.linearizations += 1
        self.counts.refined += bool(refine)
        return self._problem.linearize(evaluation, refine, curvature)

    def lagrangian_gradient(self, x: FloatArray, reference: Linearization, sign: float,
                            eq_multipliers: FloatArray,
                            row_multipliers: FloatArray) -> FloatArray:
        """Counted :meth:`PostureProblem.lagrangian_gradient` (a linearization)."""
        self.counts.linearizations += 1
        return self._problem.lagrangian_gradient(
            x, reference, sign, eq_multipliers, row_multipliers)

    def fixed_linearization(self, x: FloatArray, groups: tuple[int, ...]) -> Linearization:
        """Counted :meth:`PostureProblem.fixed_linearization` (evaluation and linearization)."""
        self.counts.evaluations += 1
        self.counts.linearizations += 1
        return self._problem.fixed_linearization(x, groups)

    def project(self, x: FloatArray, near: Linearization | None = None) -> FloatArray | None:
        """Counted :meth:`PostureProblem.project`."""
        self.counts.projections += 1
        return self._problem.project(x, near)


@dataclass
class TimedSolver:
    """A local solver whose solves are timed (seconds, accumulated)."""

    solver: LocalSolver
    seconds: float = 0.0

    def solve(self, x0: FloatArray, sense: Sense = 'minimize', deadline: float | None = None,
              should_stop: Callable[[], bool] | None = None,
              hessian: FloatArray | None = None) -> SqpResult:
        """The wrapped solver's solve, timed."""
        began = time.perf_counter()
        try:
            return self.solver.solve(x0, sense, deadline, should_stop, hessian)
        finally:
            self.seconds += time.perf_counter() - began


@dataclass
class Bench:
    """One scenario's problem, its counting wrapper and the variants' solvers."""

    problem: Any
    counting: CountingProblem
    solvers: dict[str, LocalSolver] = field(default_factory=dict)


def variant(name: str) -> tuple[str, SqpSettings]:
    """A named variant, or the SQP with settings spelt ``field=value+field=value``.

    Raises:
        ConfigError: an unknown name, field or value (the message names it).

    """
    if name in VARIANTS:
        return VARIANTS[name]
    fields: dict[str, Any] = {}
    for item in name.split('+'):
        key, sep, text = item.partition('=')
        if not sep or key not in SqpSettings.__dataclass_fields__:
            raise ConfigError(choices_message('variant', name, tuple(VARIANTS)) +
                              ' (or field=value+field=value of SqpSettings)')
        try:
            fields[key] = ast.literal_eval(text)
        except (ValueError, SyntaxError):
            fields[key] = text
    try:
        return 'sqp', SqpSettings(**fields)
    except (TypeError, ValueError) as error:
        raise ConfigError(f'variant {name!r}: {error}') from error


def make_bench(scenario: str, variants: Sequence[str]) -> Bench:
    """The problem of ``scenario`` and one solver per variant on its counting wrapper."""
    problem = scenario_spec(scenario).build()
    counting = CountingProblem(problem)
    bench = Bench(problem, counting)
    for name in variants:
        kind, settings = variant(name)
        bench.solvers[name] = SlsqpSolver(counting) if kind == 'slsqp' else \
            SqpSolver(counting, settings)
    return bench


def centre_of(bench: Bench, rule: str) -> tuple[FloatArray, float]:
    """The start rule's centre and σ (rad): Max-σ-Min's maximum by the legacy SQP, certified.

    Raises:
        RuntimeError: when the maximum is not certified (the starts would mean nothing).

    """
    strategy = strategy_named(rule)
    sigma = math.radians(strategy.default_sigma_deg)
    origin = bench.problem.nominal_x
    if rule != 'mpm':
        return origin, sigma
    maximum = SqpSolver(bench.problem, LEGACY).solve(origin, 'maximize')
    verdict = certify(bench.problem, maximum.x, 'maximize', hint=maximum.linearization)
    if not verdict.certified:
        raise RuntimeError(f'the local maximum is not certified: {verdict.reason}')
    return maximum.x, sigma


def solve_row(bench: Bench, name: str, starts: Starts, index: int) -> dict[str, Any]:
    """One start solved by one variant: counts, time, certificate, cost."""
    counts = bench.counting.counts = Counts()
    timed = TimedSolver(bench.solvers[name])
    solve = local_solve(bench.problem, timed, starts, index, math.inf, time.monotonic(), None)
    return {'variant': name, 'index': index, 'status': solve.status,
            'certified': solve.certified, 'cost': solve.cost, 'iterations': solve.iterations,
            'evaluations': counts.evaluations, 'linearizations': counts.linearizations,
            'refined': counts.refined, 'projections': counts.projections,
            'solver_s': timed.seconds,
            'escapes': solve.saddle_escapes, 'reason': solve.reason}


def _stats(values: Sequence[float]) -> tuple[float, float]:
    return (statistics.median(values), float(sum(values))) if values else (math.nan, 0.0)


def summary(rows: Sequence[dict[str, Any]], variants: Sequence[str]) -> str:
    """The markdown table: one line per (scenario, start rule, variant)."""
    lines = ['| scenario | starts | variant | certified | iterations med / total | '
             'evaluations med / total | linearizations med / total | certified / 1000 ev | '
             'certified / 1000 lin | refined lin total | cost median | cost best | '
             'solver ms med |',
             '|---|---|---|---|---|---|---|---|---|---|---|---|---|']
    groups = sorted({(r['scenario'], r['rule']) for r in rows},
                    key=lambda k: (k[0], START_RULES.index(k[1])))
    for scenario, rule in groups:
        for name in variants:
            mine = [r for r in rows if (r['scenario'], r['rule'], r['variant']) ==
                    (scenario, rule, name)]
            if not mine:
                continue
            certified = [r for r in mine if r['certified']]
            costs = [r['cost'] for r in certified]
            it, ev, lin, ms = (_stats([float(r[k]) for r in mine]) for k in
                               ('iterations', 'evaluations', 'linearizations', 'solver_s'))
            lines.append(
                f'| {scenario} | {rule} | {name} | {len(certified)}/{len(mine)} | '
                f'{it[0]:.0f} / {it[1]:.0f} | {ev[0]:.0f} / {ev[1]:.0f} | '
                f'{lin[0]:.0f} / {lin[1]:.0f} | {1000 * len(certified) / max(ev[1], 1):.2f} | '
                f'{1000 * len(certified) / max(lin[1], 1):.2f} | '
                f'{sum(r["refined"] for r in mine)} | '
                f'{statistics.median(costs) if costs else math.nan:.1f} | '
                f'{min(costs) if costs else math.nan:.2f} | {1000 * ms[0]:.0f} |')
    return '\n'.join(lines)


def main(argv: Sequence[str] | None = None) -> None:
    """Parse, solve every start by every variant in turns, print the rows and the table."""
    parser = argparse.ArgumentParser(prog='solver_lab', description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--variants', default='legacy,sqp,slsqp',
                        help='comma-separated, from: ' + ', '.join(VARIANTS) +
                        ' (or the SQP with field=value+field=value of SqpSettings)')
    parser.add_argument('--scenarios', default=','.join(SCENARIOS))
    parser.add_argument('--rules', default=','.join(START_RULES),
                        help='start rules, from: ' + ', '.join(START_RULES))
    parser.add_argument('--starts', type=int, default=20, help='starts per scenario and rule')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--json', type=Path, help='write every solve here')
    parser.add_argument('--quiet', action='store_true', help='only the table')
    args = parser.parse_args(argv)
    variants = [v for v in args.variants.split(',') if v]
    scenarios = [s for s in args.scenarios.split(',') if s]
    rules = [r for r in args.rules.split(',') if r]
    for name in variants:
        try:
            variant(name)
        except ConfigError as error:
            parser.error(str(error))
    for kind, chosen, valid in (('scenario', scenarios, SCENARIOS),
                                ('start rule', rules, START_RULES)):
        unknown = [c for c in chosen if c not in valid]
        if unknown:
            parser.error(f'unknown {kind} {unknown[0]!r}; valid: {", ".join(valid)}')
    if args.starts < 1:
        parser.error(f'--starts must be >= 1, got {args.starts}')
    rows: list[dict[str, Any]] = []
    for scenario in scenarios:
        bench = make_bench(scenario, variants)
        for rule in rules:
            centre, sigma = centre_of(bench, rule)
            starts = Starts(strategy_named(rule), centre, sigma, args.seed)
            for index in range(args.starts):
                # Variants in turns, the first one rotating: load drifts weigh on all alike.
                order = variants[index % len(variants):] + variants[:index % len(variants)]
                for name in order:
                    row = {'scenario': scenario, 'rule': rule,
                           **solve_row(bench, name, starts, index)}
                    rows.append(row)
                    if not args.quiet:
                        print(f'{scenario} {rule:7s} {index:3d} {name:14s} {row["status"]:15s} '
                              f'cert {row["certified"]!s:5s} cost {row["cost"]:9.2f} '
                              f'it {row["iterations"]:4d} ev {row["evaluations"]:4d} '
                              f'lin {row["linearizations"]:4d} '
                              f'{1000 * row["solver_s"]:6.0f} ms', flush=True)
    load = os.getloadavg()[0] if hasattr(os, 'getloadavg') else math.nan
    print(f'\nseed {args.seed}, {args.starts} starts per (scenario, rule); load average at the '
          f'end {load:.2f}\n')
    print(summary(rows, variants))
    if args.json:
        args.json.write_text(json.dumps({'seed': args.seed, 'starts': args.starts,
                                         'load_average': load, 'rows': rows}, indent=1,
                                        default=float))


if __name__ == '__main__':
    main()
