"""Where one SQP iteration's time goes: the per-part table of ``mpm-speed --parts`` (a benchmark).

Local solves from fixed starts (the nominal perturbed by σ = 20°, uniform samples, and
perturbations of the certified local maximum by σ = 5°: the three strategies' starts), on each
variant — the compiled SQP loop on the compiled kernel (``loop``, the default), the Python SQP
loop on the compiled kernel (``kernel``) and the Python reference of both (``reference``) —
each start solved by every variant back to back. Reported per iteration, in µs: the compiled
kernel's parts (its own timers: kinematics, torques with the wrench QP, distances, torque
derivatives, rows with the feet and COM Jacobians, the feet projection), the bindings (the
Python side of the problem's calls beyond what the kernel measured inside), the QP (DAQP and
its wrapper, or the compiled loop's dual QP), the rest of the compiled loop and the rest of
the SQP in Python; and per solve the iterations, evaluations and linearizations (counted by
the Python calls: the compiled loop's own are within it).
"""

from __future__ import annotations

from collections import Counter, defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
import statistics
import time
from typing import Any

import numpy as np

from mpm_ros.core.native import Engine
from mpm_ros.core.problem import PostureProblem, PostureSpec
from mpm_ros.core.sqp import SqpSettings, SqpSolver

KERNEL_PARTS = ('kinematics', 'torques', 'wrench_qp', 'distances', 'probes',
                'torque_derivatives', 'rows', 'feet_com', 'projection')
LOOP_PARTS = ('sqp_qp', 'sqp_loop', 'sqp_problem')  # the compiled loop's timers
# (label, engine, compiled loop): the three variants compared.
VARIANTS: tuple[tuple[str, Engine, bool], ...] = (('loop', 'native', True),
                                                 ('kernel', 'native', False),
                                                 ('reference', 'python', False))


@dataclass
class PartTimes:
    """Accumulated wall time (s) and calls of each measured part, over some solves."""

    seconds: defaultdict[str, float] = field(default_factory=lambda: defaultdict(float))
    calls: Counter[str] = field(default_factory=Counter)
    iterations: int = 0
    solves: int = 0
    total_s: float = 0.0


def _timed(times: PartTimes, label: str, function: Callable[..., Any]) -> Callable[..., Any]:
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        start = time.perf_counter()
        try:
            return function(*args, **kwargs)
        finally:
            times.seconds[label] += time.perf_counter() - start
            times.calls[label] += 1
    return wrapper


def starts(problem: PostureProblem, count: int) -> dict[str, list[Any]]:
    """``count`` starts of each strategy (fixed seeds), projected onto the feet."""
    rng = [np.random.default_rng([7, i]) for i in range(3 * count)]
    maximum = SqpSolver(problem).solve(problem.nominal_x, 'maximize').x
    draws = {
        'nominal': [problem.perturb(problem.nominal_x, np.radians(20), rng[i])
                    for i in range(count)],
        'uniform': [problem.sample_uniform(rng[count + i]) for i in range(count)],
        'mpm': [problem.perturb(maximum, np.radians(5), rng[2 * count + i])
                for i in range(count)],
    }
    return {name: [p for x in xs if (p := problem.project(x)) is not None]
            for name, xs in draws.items()}


def measure(problem: PostureProblem, points: Sequence[Any], times: PartTimes,
            compiled_loop: bool = True) -> None:
    """Solve from each point, adding its parts' times to ``times``."""
    solver = SqpSolver(problem, SqpSettings(compiled_loop=compiled_loop))
    instrumented = {name: getattr(problem, name) for name in ('evaluate', 'linearize',
                                                              'project')}
    for name, function in instrumented.items():
        setattr(problem, name, _timed(times, name, function))
    qp = solver._qp  # the backend the solver calls: DAQP by default
    qp_solve = qp.solve
    qp.solve = _timed(times, 'qp', qp_solve)  # type: ignore[method-assign]
    try:
        if problem.native is not None:
            problem.native.reset_timings()
        for x in points:
            start = time.perf_counter()
            result = solver.solve(x)
            times.total_s += time.perf_counter() - start
            times.iterations += result.iterations
            times.solves += 1
        if problem.native is not None:
            for part, (seconds, calls) in problem.native.timings().items():
                times.seconds['kernel:' + part] += seconds
                times.calls['kernel:' + part] += calls
    finally:
        for name in instrumented:
            delattr(problem, name)  # back to the class's methods
        qp.solve = qp_solve  # type: ignore[method-assign]


def table(results: dict[tuple[str, str], PartTimes]) -> str:
    """Markdown: one column per (engine, strategy), one row per part (µs per iteration)."""
    columns = sorted(results, key=lambda k: (k[1], k[0]))
    header = '| part (µs per iteration) | ' + ' | '.join(f'{e} / {s}' for e, s in columns) + ' |'
    lines = [header, '|---|' + '---|' * len(columns)]

    def per_iteration(times: PartTimes, seconds: float) -> str:
        return f'{seconds / max(times.iterations, 1) * 1e6:.0f}'

    kernel_rows = [('kinematics', ('kinematics',)),
                   ('torques + wrench QP', ('torques',)),
                   ('  of which the wrench QP', ('wrench_qp',)),
                   ('distances (candidates, witnesses, probes)', ('distances', 'probes')),
                   ('torque derivatives', ('torque_derivatives',)),
                   ('rows, feet and COM Jacobians', ('rows', 'feet_com')),
                   ('feet projection', ('projection',))]
    for label, parts in kernel_rows:
        cells = []
        for key in columns:
            t = results[key]
            inside = sum(t.seconds['kernel:' + p] for p in parts)
            cells.append(per_iteration(t, inside) if t.calls['kernel:' + parts[0]] else '—')
        lines.append(f'| {label} | ' + ' | '.join(cells) + ' |')
    cells_eval, cells_qp, cells_loop, cells_sqp, cells_total = [], [], [], [], []
    for key in columns:
        t = results[key]
        kernel = sum(t.seconds['kernel:' + p] for p in KERNEL_PARTS if p != 'wrench_qp')
        loop, in_loop = t.seconds['kernel:sqp_loop'], t.seconds['kernel:sqp_problem']
        loop_qp = t.seconds['kernel:sqp_qp']
        problem_calls = t.seconds['evaluate'] + t.seconds['linearize'] + t.seconds['project']
        cells_eval.append(per_iteration(t, problem_calls - (kernel - in_loop)))
        cells_qp.append(per_iteration(t, t.seconds['qp'] + loop_qp))
        cells_loop.append(per_iteration(t, loop - in_loop - loop_qp)
                          if t.calls['kernel:sqp_loop'] else '—')
        cells_sqp.append(per_iteration(t, t.total_s - problem_calls - t.seconds['qp'] - loop))
        cells_total.append(per_iteration(t, t.total_s))
    lines.append('| problem calls from Python (bindings; all of it on the reference) | '
                 + ' | '.join(cells_eval) + ' |')
    lines.append("| QP (DAQP and its wrapper; the compiled loop's dual QP) | "
                 + ' | '.join(cells_qp) + ' |')
    lines.append("| the compiled loop's own (line search, updates, tests, copies) | "
                 + ' | '.join(cells_loop) + ' |')
    lines.append('| the SQP in Python (line search, updates, tests) | '
                 + ' | '.join(cells_sqp) + ' |')
    lines.append('| **one iteration** | ' + ' | '.join(f'**{c}**' for c in cells_total) + ' |')
    for label, key_name in (('iterations per solve', None), ('evaluations per iteration',
                                                             'evaluate'),
                            ('linearizations per iteration', 'linearize')):
        cells = []
        for key in columns:
            t = results[key]
            if key_name is None:
                cells.append(f'{t.iterations / max(t.solves, 1):.0f}')
            else:
                cells.append(f'{t.calls[key_name] / max(t.iterations, 1):.2f}')
        lines.append(f'| {label} | ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines)


def run(spec: PostureSpec, count: int,
        variants: Sequence[tuple[str, Engine, bool]] = VARIANTS,
        repeats: int = 1) -> dict[tuple[str, str], PartTimes]:
    """The parts of every (variant, strategy) on the same starts, variants alternating."""
    problems = {engine: replace(spec, settings=replace(spec.settings, engine=engine)).build()
                for _, engine, _ in variants}
    points = starts(problems[variants[0][1]], count)
    results: dict[tuple[str, str], PartTimes] = {}
    for _ in range(repeats):
        for strategy, xs in points.items():
            for x in xs:
                for label, engine, compiled_loop in variants:
                    times = results.setdefault((label, strategy), PartTimes())
                    measure(problems[engine], [x], times, compiled_loop)
    return results


def median_iterations(results: dict[tuple[str, str], PartTimes]) -> float:
    """The median over columns of iterations per solve (a summary figure)."""
    return statistics.median(t.iterations / max(t.solves, 1) for t in results.values())


__all__ = ['VARIANTS', 'PartTimes', 'measure', 'median_iterations', 'run', 'starts', 'table']
