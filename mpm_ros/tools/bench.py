"""``mpm-bench``: the paper's evaluation (section IV) on our WAREC-1, and a speed experiment.

A sweep is one Dask task per (scenario, strategy, local solver, budget, seed); each task runs
one search on a Dask worker and returns one CSV row (counts, costs, success, times, diversity,
closeness to the nominal). The paper's three strategies run with the project's SQP and, as a
reference, with scipy's SLSQP on the same starts (same seed; Max-σ-Min's local maximum found by
the SQP in both); ``auto`` runs with the SQP. Rows are
appended to ``runs.csv`` as tasks complete, so an interrupted sweep resumes where it stopped:
tasks whose key is already in the CSV are skipped. A LocalCluster (``--n-workers`` processes,
one thread each) is started unless ``--scheduler ADDRESS`` names a running scheduler.

After the sweep, the speed experiment runs in this process (not inside Dask, so the two do not
compete for cores): S1, each strategy with ``workers=1`` and ``workers=2``, a few repeats.
Then ``summary.csv``, ``speed_summary.csv``, ``tables.md`` and the PNG plots are written.

Scenarios (paper section IV): S1 biped stance, both arms down, no obstacle; S2 the same plus a
bar (a 6 cm square box, 60 cm long, along y) in front of the left arm at elbow height. A preset
may add the closeness term (``ProblemSettings.nominal_weight``) to both.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Iterable, Iterator, Sequence
import contextlib
import csv
from dataclasses import dataclass
import datetime
import itertools
import json
import math
import os
from pathlib import Path
import platform
import statistics
import subprocess
import sys
import time
from typing import Any, TextIO

import numpy as np

from mpm_ros.core.allocator import ARMS
from mpm_ros.core.obstacles import Obstacle
from mpm_ros.core.problem import PostureProblem, PostureSpec, ProblemSettings
from mpm_ros.core.robot import default_config_path
from mpm_ros.core.search import RunConfig, RunResult, Search
from mpm_ros.core.selection import SelectionRule, select_minima
from mpm_ros.core.strategies import LOCAL_SOLVERS, PAPER_STRATEGIES, STRATEGIES

SCENARIOS: tuple[str, ...] = ('S1', 'S2')
# In front of the hanging left arm (x = 0, y = 0.40, z 0.6..1.6) at elbow height, 5 cm clear
# of the nominal posture: arm postures that swing the left arm forward must go around it.
BAR = Obstacle('bar', 'box', (0.06, 0.6, 0.06), position=(0.15, 0.55, 1.0))
TASK_FIELDS: tuple[str, ...] = ('scenario', 'strategy', 'solver', 'budget_s', 'seed')
# Radii (rad) at which a run's minima are also grouped (greedy by increasing cost: a minimum
# joins the first kept one within the radius), since distinct minima of WAREC-1 are rarely
# closer than 0.4 rad.
GROUP_RADII: tuple[float, ...] = (0.5, 1.0, 2.0)
GROUP_FIELDS: tuple[str, ...] = tuple(f'groups_{r:g}' for r in GROUP_RADII)
RESULT_FIELDS: tuple[str, ...] = (
    'local_solves', 'converged', 'feasible', 'certified', 'distinct', 'isolated', 'flat',
    'success', 'best_cost', 'mean_cost', 'median_cost', 'best_torque_cost',
    'best_nominal_distance', 'best_max_deviation', 'suggestions_nominal_distance', 'mean_hits',
    'max_hits', *GROUP_FIELDS,
    'time_to_first_s', 'maximization_s', 'elapsed_s', 'pairwise_distance', 'nominal_distance',
    'dropped', 'stop_reason', 'arm_solves', 'nominal_weight', 'load1', 'worker', 'engine',
    'error')
FIELDS: tuple[str, ...] = TASK_FIELDS + RESULT_FIELDS
SPEED_FIELDS: tuple[str, ...] = (
    'scenario', 'strategy', 'workers', 'repeat', 'budget_s', 'local_solves', 'feasible',
    'distinct', 'isolated', 'elapsed_s', 'solves_per_s', 'feasible_per_s', 'distinct_per_s',
    'time_to_first_s', 'maximization_s', 'best_cost', 'load1', 'engine')
ENGINE_PATHS = ('mpm_ros/core', 'urdf')  # what the measured figures depend on
# Per-task cost beyond the budget (scheduling, the solve in flight at the deadline), measured.
TASK_OVERHEAD_S = 0.1
_SEARCH: dict[str, Search] = {}  # one per process, so a Dask worker loads the robot once


@dataclass(frozen=True)
class Preset:
    """A sweep: which tasks, and the speed experiment's size.

    Attributes:
        scenarios: scenario names (``SCENARIOS``).
        strategies: strategy names.
        budgets: (budget in seconds, seeds at that budget) pairs.
        fixed_budget: the budget whose rows the counts and diversity tables and bars use.
        speed_budget: seconds per speed repeat.
        speed_repeats: repeats per (strategy, workers) in the speed experiment.
        solvers: local solvers; every one but 'sqp' runs only ``reference_strategies``.
        reference_strategies: the strategies also solved by the reference solvers (auto is
            not: its starts follow its own solves, so they would not be the same starts).
        nominal_weight: the closeness term's weight, (N·m)² per rad² (0: the paper's problem).

    """

    scenarios: tuple[str, ...]
    strategies: tuple[str, ...]
    budgets: tuple[tuple[float, int], ...]
    fixed_budget: float
    speed_budget: float
    speed_repeats: int
    solvers: tuple[str, ...] = ('sqp',)
    reference_strategies: tuple[str, ...] = PAPER_STRATEGIES
    nominal_weight: float = 0.0


# The closeness weight of the 'closeness' preset: in its sweep on S1 the median run's farthest
# of the k = 8 suggestions lay within 0.8 rad (joint-space distance) of the nominal for nominal
# sampling, auto and (from 1 s) uniform sampling; at 1000 it reached 1.95 rad
# (docs/benchmarks.md).
CLOSENESS_WEIGHT = 1500.0
# Budgets: a certified local solve of WAREC-1 takes about 0.2–0.5 s on one core and the
# maximization 0.3–2 s, so 0.25 s barely fits one solve and 20 s holds 40–100.
PRESETS: dict[str, Preset] = {
    'quick': Preset(scenarios=SCENARIOS, strategies=STRATEGIES,
                    budgets=((0.5, 3), (2.0, 2)), fixed_budget=2.0,
                    speed_budget=3.0, speed_repeats=1, solvers=LOCAL_SOLVERS),
    'full': Preset(scenarios=SCENARIOS, strategies=STRATEGIES,
                   budgets=((0.25, 30), (0.5, 30), (1.0, 30), (2.0, 20), (4.0, 15), (8.0, 12),
                            (20.0, 6)),
                   fixed_budget=20.0, speed_budget=5.0, speed_repeats=3, solvers=LOCAL_SOLVERS),
    'closeness': Preset(scenarios=('S1',), strategies=STRATEGIES,
                        budgets=((0.25, 10), (0.5, 10), (1.0, 10), (2.0, 8), (4.0, 6),
                                 (8.0, 4), (20.0, 3)),
                        fixed_budget=20.0, speed_budget=5.0, speed_repeats=0,
                        nominal_weight=CLOSENESS_WEIGHT),
}


@dataclass(frozen=True)
class Task:
    """One run of the sweep (``nominal_weight``: of the closeness term, (N·m)² per rad²)."""

    scenario: str
    strategy: str
    budget_s: float
    seed: int
    solver: str = 'sqp'
    nominal_weight: float = 0.0

    @property
    def key(self) -> tuple[str, str, str, str, str]:
        """The resume key, as the CSV spells it (``TASK_FIELDS``)."""
        return (self.scenario, self.strategy, self.solver, format_budget(self.budget_s),
                str(self.seed))


def format_budget(budget_s: float) -> str:
    """A budget as written in the CSV (no float noise, so keys compare as strings)."""
    return f'{budget_s:g}'


def scenario_spec(name: str, nominal_weight: float = 0.0) -> PostureSpec:
    """The posture problem of scenario ``name`` ('S1' or 'S2'), closeness weight (N·m)²/rad²."""
    config = str(default_config_path())
    settings = ProblemSettings(nominal_weight=nominal_weight)
    if name == 'S1':
        return PostureSpec(config, settings=settings)
    if name == 'S2':
        return PostureSpec(config, obstacles=(BAR,), settings=settings)
    raise ValueError(f'unknown scenario {name!r}; choose from {", ".join(SCENARIOS)}')


def configurations(preset: Preset) -> list[tuple[str, str]]:
    """The (strategy, solver) pairs of a preset.

    Every strategy with the SQP, the reference strategies with every other solver too.
    """
    return [(strategy, solver) for strategy in preset.strategies for solver in preset.solvers
            if solver == 'sqp' or strategy in preset.reference_strategies]


def tasks_of(preset: Preset) -> list[Task]:
    """Every task of a preset, seed-major, so an interrupted sweep has every cell partly done."""
    tasks = []
    max_seeds = max(n for _, n in preset.budgets)
    for seed in range(max_seeds):
        for scenario, (strategy, solver), (budget, seeds) in itertools.product(
                preset.scenarios, configurations(preset), preset.budgets):
            if seed < seeds:
                tasks.append(Task(scenario, strategy, budget, seed, solver,
                                  preset.nominal_weight))
    return tasks


def estimate_s(tasks: Sequence[Task], n_workers: int) -> float:
    """Wall-clock estimate of a sweep on ``n_workers`` single-threaded workers."""
    return sum(t.budget_s + TASK_OVERHEAD_S for t in tasks) / max(1, n_workers)


def engine_version() -> str:
    """The engine measured: ``$MPM_BENCH_ENGINE`` if set, else the package's git commit.

    ``+dirty`` is added when an engine file has uncommitted changes.
    """
    label = os.environ.get('MPM_BENCH_ENGINE')
    if label:
        return label
    root = Path(__file__).resolve().parents[2]
    try:
        commit = subprocess.run(['git', 'rev-parse', '--short=10', 'HEAD'], cwd=root,
                                capture_output=True, text=True, check=True,
                                timeout=10).stdout.strip()
        dirty = subprocess.run(['git', 'status', '--porcelain', '--untracked-files=no', '--',
                                *ENGINE_PATHS],
                               cwd=root, capture_output=True, text=True, check=True,
                               timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return 'unknown'
    return commit + ('+dirty' if dirty else '')


def machine() -> dict[str, Any]:
    """Cores and CPU model of this machine."""
    model = platform.processor() or 'unknown'
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                model = line.split(':', 1)[1].strip()
                break
    except OSError:
        pass
    return {'nproc': os.cpu_count(), 'cpu': model, 'python': platform.python_version(),
            'platform': platform.platform()}


def _search() -> Search:
    search = _SEARCH.get('search')
    if search is None:
        search = _SEARCH['search'] = Search()
    return search


def diversity(coordinates: Sequence[np.ndarray], nominal: np.ndarray) -> tuple[float, float]:
    """Mean pairwise Euclidean distance among the points, and mean distance to ``nominal``.

    NaN where undefined (fewer than two points, or none).
    """
    if not coordinates:
        return math.nan, math.nan
    points = np.asarray(coordinates, dtype=float)
    to_nominal = float(np.mean(np.linalg.norm(points - nominal, axis=1)))
    if len(points) < 2:
        return math.nan, to_nominal
    diff = points[:, None, :] - points[None, :, :]
    dist = np.linalg.norm(diff, axis=2)
    upper = dist[np.triu_indices(len(points), k=1)]
    return float(np.mean(upper)), to_nominal


def groups(coordinates: Sequence[np.ndarray], radius: float) -> int:
    """How many groups the points (sorted by increasing cost) make at ``radius``.

    Greedy: a point joins the first kept point within ``radius`` (Euclidean), else it is kept.
    """
    kept: list[np.ndarray] = []
    for point in coordinates:
        if not any(float(np.linalg.norm(point - other)) < radius for other in kept):
            kept.append(point)
    return len(kept)


def load_average() -> float:
    """The 1-minute load average (NaN where the OS has none)."""
    try:
        return os.getloadavg()[0]
    except (AttributeError, OSError):
        return math.nan


def format_arm_solves(arm_solves: Sequence[tuple[str, int]]) -> str:
    """``auto``'s starts per arm as written in the CSV: 'nominal:3 mpm:10 uniform:2'."""
    return ' '.join(f'{name}:{count}' for name, count in arm_solves)


def parse_arm_solves(text: str) -> dict[str, int]:
    """The inverse of :func:`format_arm_solves` (empty for the other strategies)."""
    return {name: int(count) for name, count in (item.split(':') for item in text.split())}


def record(task: Task, result: RunResult, nominal: np.ndarray, engine: str,
           problem: PostureProblem) -> dict[str, Any]:
    """The CSV row of one finished run.

    ``problem`` gives the torques of the best posture and the nominal's cost, from which the
    run's k suggestions are chosen as the node would (``suggestions_nominal_distance``: the
    largest joint-space distance of one of them to the nominal, rad).
    """
    s = result.stats
    costs = [m.cost for m in result.minima]
    points = [np.asarray(m.coordinates) for m in result.minima]  # by increasing cost
    pairwise, to_nominal = diversity(points, nominal)
    best_torque = best_distance = best_deviation = suggestions_distance = math.nan
    if result.minima:
        rule = SelectionRule.for_nominal(problem.cost(result.nominal_x))
        suggestions_distance = max(float(np.linalg.norm(points[chosen.index] - nominal))
                                   for chosen in select_minima(result.minima, rule))
        best = result.minima[0]
        best_distance = float(np.linalg.norm(points[0] - nominal))
        best_deviation = float(np.abs(points[0] - nominal).max()) if points[0].size else 0.0
        best_torque = float(np.sum(np.square(problem.torques(best.x))))
    hits = [m.hits for m in result.minima]
    row = {
        'scenario': task.scenario, 'strategy': task.strategy, 'solver': task.solver,
        'budget_s': format_budget(task.budget_s), 'seed': task.seed,
        'local_solves': s.local_solves, 'converged': s.converged, 'feasible': s.feasible,
        'certified': s.certified,
        'distinct': s.distinct, 'isolated': s.isolated, 'flat': s.distinct - s.isolated,
        'success': int(s.distinct > 0),
        'best_cost': min(costs) if costs else math.nan,
        'mean_cost': statistics.fmean(costs) if costs else math.nan,
        'median_cost': statistics.median(costs) if costs else math.nan,
        'best_torque_cost': best_torque, 'best_nominal_distance': best_distance,
        'best_max_deviation': best_deviation,
        'suggestions_nominal_distance': suggestions_distance,
        'mean_hits': statistics.fmean(hits) if hits else math.nan,
        'max_hits': max(hits) if hits else 0,
        'time_to_first_s': s.time_to_first_s if s.time_to_first_s is not None else math.nan,
        'maximization_s': s.maximization_s if s.maximization_s is not None else math.nan,
        'elapsed_s': s.elapsed_s, 'pairwise_distance': pairwise,
        'nominal_distance': to_nominal, 'dropped': s.dropped, 'stop_reason': result.stop_reason,
        'arm_solves': format_arm_solves(s.arm_solves), 'nominal_weight': task.nominal_weight,
        'load1': load_average(), 'worker': f'{platform.node()}:{os.getpid()}', 'engine': engine,
        'error': '',
    }
    for name, radius in zip(GROUP_FIELDS, GROUP_RADII):
        row[name] = groups(points, radius)
    return row


def run_config(task: Task) -> RunConfig:
    """The run of a task, on one worker.

    Max-σ-Min's maximization is always the SQP's, so that a reference solver minimizes from
    the same starts.
    """
    return RunConfig(strategy=task.strategy, budget_s=task.budget_s, seed=task.seed, workers=1,
                     local_solver=task.solver, centre_solver='sqp')


def run_task(task: Task, engine: str = 'unknown') -> dict[str, Any]:
    """Run one task in this process (a Dask worker), reusing its cached robot and problems.

    A failing run is returned as a row with ``error`` set, so the sweep goes on and the
    failure is visible in the CSV (delete the row to retry it).
    """
    try:
        spec = scenario_spec(task.scenario, task.nominal_weight)
        search = _search()
        problem, _ = search.problem(spec)
        result = search.run(spec, run_config(task))
        return record(task, result, np.asarray(problem.coordinates(result.nominal_x)), engine,
                      problem)
    except Exception as exc:  # noqa: BLE001 - one failing run must not end the sweep
        row: dict[str, Any] = dict.fromkeys(FIELDS, '')
        row.update(scenario=task.scenario, strategy=task.strategy, solver=task.solver,
                   budget_s=format_budget(task.budget_s), seed=task.seed, engine=engine,
                   nominal_weight=task.nominal_weight,
                   worker=f'{platform.node()}:{os.getpid()}',
                   error=f'{type(exc).__name__}: {exc}'.replace('\n', ' '))
        return row


# -- CSV ------------------------------------------------------------------------------------


def read_rows(path: Path, fields: Sequence[str] = FIELDS) -> list[dict[str, str]]:
    """The complete rows of a results CSV (a line cut short by an interruption is ignored).

    Raises:
        ValueError: the file's header is not ``fields`` (a CSV from another version).

    """
    if not path.exists() or path.stat().st_size == 0:
        return []
    with path.open(newline='') as stream:
        reader = csv.reader(stream)
        header = next(reader, None)
        if header is None:
            return []
        if tuple(header) != tuple(fields):
            raise ValueError(f'{path}: unexpected header {header}; move the file away or use '
                             'another --out directory')
        return [dict(zip(fields, row)) for row in reader if len(row) == len(fields)]


class CsvAppender:
    """Appends rows to a CSV, writing the header first if the file is new; flushed per row."""

    def __init__(self, path: Path, fields: Sequence[str]) -> None:
        """Open ``path`` for appending; a last line cut short is terminated first."""
        self.fields = tuple(fields)
        path.parent.mkdir(parents=True, exist_ok=True)
        new = not path.exists() or path.stat().st_size == 0
        if not new:
            with path.open('rb') as raw:
                raw.seek(-1, os.SEEK_END)
                unterminated = raw.read(1) != b'\n'
        self._stream: TextIO = path.open('a', newline='')
        self._writer = csv.writer(self._stream)
        if new:
            self._writer.writerow(self.fields)
        elif unterminated:
            self._stream.write('\r\n')
        self._stream.flush()

    def write(self, row: dict[str, Any]) -> None:
        """Append one row and flush it to the OS."""
        self._writer.writerow([_cell(row.get(f, '')) for f in self.fields])
        self._stream.flush()

    def close(self) -> None:
        """Close the file."""
        self._stream.close()


def _cell(value: Any) -> str:
    if isinstance(value, float):
        return 'nan' if math.isnan(value) else repr(value)
    return str(value)


# -- progress ---------------------------------------------------------------------------------


class Progress:
    """A one-line progress bar on a terminal (stderr); silent when ``enabled`` is False."""

    def __init__(self, total: int, enabled: bool, label: str = 'tasks',
                 stream: TextIO | None = None) -> None:
        """Start the clock; nothing is drawn until the first :meth:`update`."""
        self.total = total
        self.enabled = enabled and total > 0
        self.label = label
        self.stream = stream or sys.stderr
        self.done = 0
        self.t0 = time.monotonic()

    def update(self, step: int = 1) -> None:
        """Count ``step`` more finished items and redraw."""
        self.done += step
        if not self.enabled:
            return
        elapsed = time.monotonic() - self.t0
        eta = elapsed / self.done * (self.total - self.done) if self.done else math.nan
        width = 30
        filled = int(width * self.done / self.total)
        self.stream.write(f'\r[{"#" * filled}{"." * (width - filled)}] {self.done}/{self.total}'
                          f' {self.label}, {elapsed:.0f} s, ETA {eta:.0f} s ')
        self.stream.flush()

    def close(self) -> None:
        """End the line."""
        if self.enabled and self.done:
            self.stream.write('\n')
            self.stream.flush()


# -- the sweep ----------------------------------------------------------------------------


def pending_tasks(tasks: Iterable[Task], csv_path: Path) -> list[Task]:
    """The tasks whose key is not in the CSV yet."""
    done = {tuple(row[f] for f in TASK_FIELDS) for row in read_rows(csv_path)}
    return [t for t in tasks if t.key not in done]


@dataclass(frozen=True)
class SweepStats:
    """What a sweep session did, for the throughput figures.

    Attributes:
        tasks: tasks run.
        wall_s: wall-clock seconds from the first submission to the last row.
        task_s: the runs' own seconds summed (each run's elapsed time).
        workers: Dask worker processes that the scheduler had when the sweep began.

    """

    tasks: int = 0
    wall_s: float = 0.0
    task_s: float = 0.0
    workers: int = 0

    @property
    def tasks_per_s(self) -> float:
        """Tasks finished per wall-clock second."""
        return self.tasks / self.wall_s if self.wall_s > 0 else math.nan

    @property
    def busy_share(self) -> float:
        """Share of the workers' wall-clock time spent inside runs (1: no scheduling gaps)."""
        return self.task_s / (self.wall_s * self.workers) if self.wall_s > 0 and \
            self.workers else math.nan


def run_sweep(client: Any, tasks: Sequence[Task], csv_path: Path, progress: bool = False,
              engine: str = 'unknown') -> SweepStats:
    """Run the tasks not yet in ``csv_path`` on a Dask client, appending rows as they finish."""
    from distributed import as_completed

    todo = pending_tasks(tasks, csv_path)
    if not todo:
        return SweepStats()
    workers = len(client.scheduler_info().get('workers', {}))
    writer = CsvAppender(csv_path, FIELDS)
    bar = Progress(len(todo), progress)
    t0 = time.monotonic()
    task_s = 0.0
    futures = [client.submit(run_task, task, engine, pure=False, key=f'mpm-bench-{i}-'
                             f'{"-".join(task.key)}-{os.getpid()}-{time.monotonic_ns()}')
               for i, task in enumerate(todo)]
    try:
        for future in as_completed(futures):
            row = future.result()
            writer.write(row)
            elapsed = _float(str(row.get('elapsed_s', '')))
            task_s += elapsed if math.isfinite(elapsed) else 0.0
            future.release()
            bar.update()
    finally:
        bar.close()
        writer.close()
        for future in futures:
            future.cancel()
    return SweepStats(tasks=len(todo), wall_s=time.monotonic() - t0, task_s=task_s,
                      workers=workers)


def run_speed(csv_path: Path, strategies: Sequence[str], budget_s: float, repeats: int,
              workers: Sequence[int] = (1, 2), scenario: str = 'S1', progress: bool = False,
              engine: str = 'unknown') -> int:
    """The speed experiment, in this process; resumable like the sweep. Returns runs done."""
    done = {(r['scenario'], r['strategy'], r['workers'], r['repeat'])
            for r in read_rows(csv_path, SPEED_FIELDS)}
    todo = [(s, w, k) for w in workers for s in strategies for k in range(repeats)
            if (scenario, s, str(w), str(k)) not in done]
    if not todo:
        return 0
    spec = scenario_spec(scenario)
    search = Search()
    writer = CsvAppender(csv_path, SPEED_FIELDS)
    bar = Progress(len(todo), progress, label='speed runs')
    try:
        search.problem(spec)
        warm: set[int] = set()
        for strategy, n_workers, repeat in todo:
            if n_workers > 1 and n_workers not in warm:
                # Spawn the worker processes and let them build the problem outside the timing.
                search.run(spec, RunConfig(strategy=strategy, budget_s=2.0, seed=10_000,
                                           workers=n_workers))
                warm.add(n_workers)
            result = search.run(spec, RunConfig(strategy=strategy, budget_s=budget_s,
                                                seed=repeat, workers=n_workers))
            s = result.stats
            writer.write({
                'scenario': scenario, 'strategy': strategy, 'workers': n_workers,
                'repeat': repeat, 'budget_s': format_budget(budget_s),
                'local_solves': s.local_solves, 'feasible': s.feasible, 'distinct': s.distinct,
                'isolated': s.isolated, 'elapsed_s': s.elapsed_s,
                'solves_per_s': s.local_solves / s.elapsed_s,
                'feasible_per_s': s.feasible / s.elapsed_s,
                'distinct_per_s': s.distinct / s.elapsed_s,
                'time_to_first_s': s.time_to_first_s if s.time_to_first_s is not None
                else math.nan,
                'maximization_s': s.maximization_s if s.maximization_s is not None
                else math.nan,
                'best_cost': result.minima[0].cost if result.minima else math.nan,
                'load1': load_average(), 'engine': engine})
            bar.update()
    finally:
        bar.close()
        writer.close()
        search.close()
    return len(todo)


# -- summaries ------------------------------------------------------------------------------


def _float(value: str) -> float:
    try:
        return float(value)
    except ValueError:
        return math.nan


def _finite(values: Iterable[float]) -> list[float]:
    return [v for v in values if math.isfinite(v)]


def _mean(values: Iterable[float]) -> float:
    finite = _finite(values)
    return statistics.fmean(finite) if finite else math.nan


def _median(values: Iterable[float]) -> float:
    finite = _finite(values)
    return statistics.median(finite) if finite else math.nan


SUMMARY_FIELDS: tuple[str, ...] = (
    'scenario', 'strategy', 'solver', 'budget_s', 'runs', 'errors', 'mean_solves',
    'success_rate', 'mean_best_cost', 'median_best_cost', 'mean_mean_cost', 'median_distinct',
    'mean_distinct', 'median_certified', 'median_isolated', 'median_flat', 'isolated_share',
    'median_feasible', 'mean_hits', 'max_hits',
    *(f'median_{name}' for name in GROUP_FIELDS),
    'mean_best_torque_cost', 'median_best_nominal_distance', 'median_best_max_deviation',
    'median_suggestions_nominal_distance',
    'median_time_to_first_s', 'median_maximization_s', 'median_pairwise_distance',
    'median_nominal_distance', 'distinct_per_s', 'median_load1',
    *(f'share_{arm}' for arm in ARMS))
_SOLVER_ORDER = {s: i for i, s in enumerate(LOCAL_SOLVERS)}
_STRATEGY_ORDER = {s: i for i, s in enumerate(STRATEGIES)}


def _grouped(rows: Sequence[dict[str, str]], third: str, kind: Callable[[str], Any]
             ) -> list[tuple[tuple[str, str, str, Any], list[dict[str, str]]]]:
    """Rows grouped by (scenario, strategy, solver, kind(row[third])), in table order."""
    groups_: dict[tuple[str, str, str, Any], list[dict[str, str]]] = {}
    for row in rows:
        key = (row['scenario'], row['strategy'], row.get('solver') or 'sqp', kind(row[third]))
        groups_.setdefault(key, []).append(row)
    return sorted(groups_.items(),
                  key=lambda kv: (kv[0][0], _SOLVER_ORDER.get(kv[0][2], 99),
                                  _STRATEGY_ORDER.get(kv[0][1], 99), kv[0][3]))


def summarize(rows: Sequence[dict[str, str]]) -> list[dict[str, Any]]:
    """One line per (scenario, strategy, solver, budget): means, medians and the success rate.

    ``mean_best_cost`` is the paper's Fig. 6 figure: the average over the successful runs of the
    lowest cost found (a run without a feasible posture has no cost).
    """
    out = []
    for (scenario, strategy, solver, budget), group in _grouped(rows, 'budget_s', float):
        ok = [r for r in group if not r['error']]

        def col(name: str, rows_: Sequence[dict[str, str]] = ok) -> list[float]:
            return [_float(r.get(name, '')) for r in rows_]

        distinct = sum(_finite(col('distinct')))
        line: dict[str, Any] = {
            'scenario': scenario, 'strategy': strategy, 'solver': solver, 'budget_s': budget,
            'runs': len(ok), 'errors': len(group) - len(ok),
            'mean_solves': _mean(col('local_solves')),
            'success_rate': _mean(col('success')),
            'mean_best_cost': _mean(col('best_cost')),
            'median_best_cost': _median(col('best_cost')),
            'mean_mean_cost': _mean(col('mean_cost')),
            'median_distinct': _median(col('distinct')), 'mean_distinct': _mean(col('distinct')),
            'median_certified': _median(col('certified')),
            'median_isolated': _median(col('isolated')), 'median_flat': _median(col('flat')),
            'isolated_share': sum(_finite(col('isolated'))) / distinct if distinct else math.nan,
            'median_feasible': _median(col('feasible')),
            'mean_hits': _mean(col('mean_hits')), 'max_hits': max(_finite(col('max_hits')),
                                                                  default=math.nan),
            'mean_best_torque_cost': _mean(col('best_torque_cost')),
            'median_best_nominal_distance': _median(col('best_nominal_distance')),
            'median_best_max_deviation': _median(col('best_max_deviation')),
            'median_suggestions_nominal_distance': _median(col('suggestions_nominal_distance')),
            'median_time_to_first_s': _median(col('time_to_first_s')),
            'median_maximization_s': _median(col('maximization_s')),
            'median_pairwise_distance': _median(col('pairwise_distance')),
            'median_nominal_distance': _median(col('nominal_distance')),
            'distinct_per_s': _mean(col('distinct')) / budget,
            'median_load1': _median(col('load1')),
        }
        for name in GROUP_FIELDS:
            line[f'median_{name}'] = _median(col(name))
        shares = [parse_arm_solves(r.get('arm_solves', '')) for r in ok] \
            if strategy == 'auto' else []
        for arm in ARMS:
            line[f'share_{arm}'] = _mean(
                share.get(arm, 0) / total for share in shares
                if (total := sum(share.values())) > 0) if strategy == 'auto' else math.nan
        out.append(line)
    return out


SPEED_SUMMARY_FIELDS: tuple[str, ...] = (
    'scenario', 'strategy', 'workers', 'repeats', 'solves_per_s', 'feasible_per_s',
    'distinct_per_s', 'time_to_first_s', 'maximization_s', 'solves_scaling',
    'distinct_scaling', 'load1')


def summarize_speed(rows: Sequence[dict[str, str]]) -> list[dict[str, Any]]:
    """Medians per (scenario, strategy, workers), and the rate ratio to one worker."""
    grouped = [((k[0], k[1], k[3]), g) for k, g in _grouped(rows, 'workers', int)]
    groups_ = dict(grouped)
    out = []
    for (scenario, strategy, workers), group in grouped:
        line: dict[str, Any] = {
            'scenario': scenario, 'strategy': strategy, 'workers': workers,
            'repeats': len(group)}
        for name in ('solves_per_s', 'feasible_per_s', 'distinct_per_s', 'time_to_first_s',
                     'maximization_s', 'load1'):
            line[name] = _median(_float(r.get(name, '')) for r in group)
        one = groups_.get((scenario, strategy, 1))
        for name, rate in (('solves_scaling', 'solves_per_s'),
                           ('distinct_scaling', 'distinct_per_s')):
            base = _median(_float(r[rate]) for r in one) if one else math.nan
            line[name] = line[rate] / base if base and math.isfinite(base) else math.nan
        out.append(line)
    return out


def write_csv(path: Path, fields: Sequence[str], rows: Iterable[dict[str, Any]]) -> None:
    """Write (replace) a CSV."""
    with path.open('w', newline='') as stream:
        writer = csv.writer(stream)
        writer.writerow(fields)
        for row in rows:
            writer.writerow([_cell(row.get(f, '')) for f in fields])


def _fmt(value: Any, digits: int = 2) -> str:
    if isinstance(value, float):
        if math.isnan(value):
            return '–'
        if abs(value) >= 1000:
            return f'{value:.0f}'
        return f'{value:.{digits}f}'
    return str(value)


def superiority(a: Sequence[float], b: Sequence[float]) -> float:
    """P(an a is lower than a b) over all pairs, ties counting half (Mann–Whitney U / n_a n_b).

    NaN values (runs without a feasible posture) are left out.
    """
    a_ok, b_ok = _finite(a), _finite(b)
    if not a_ok or not b_ok:
        return math.nan
    wins = sum(1.0 if x < y else 0.5 if x == y else 0.0 for x in a_ok for y in b_ok)
    return wins / (len(a_ok) * len(b_ok))


def ratio_interval(a: Sequence[float], b: Sequence[float], level: float = 0.9,
                   resamples: int = 2000, seed: int = 0) -> tuple[float, float]:
    """A bootstrap interval of mean(a) / mean(b) (runs resampled; NaN values left out)."""
    a_ok, b_ok = np.array(_finite(a)), np.array(_finite(b))
    if not a_ok.size or not b_ok.size:
        return math.nan, math.nan
    rng = np.random.default_rng(seed)
    ratios = rng.choice(a_ok, (resamples, a_ok.size)).mean(axis=1) / \
        rng.choice(b_ok, (resamples, b_ok.size)).mean(axis=1)
    tail = (1.0 - level) / 2.0
    return float(np.quantile(ratios, tail)), float(np.quantile(ratios, 1.0 - tail))


# The goal of auto (issue 12): at every budget, mean best cost within 5 % of the best of the
# paper's three strategies and success at least theirs minus 0.05 (all with the SQP).
AUTO_COST_TOLERANCE = 0.05
AUTO_SUCCESS_TOLERANCE = 0.05


def auto_goal(summary: Sequence[dict[str, Any]], rows: Sequence[dict[str, str]] = ()
              ) -> list[dict[str, Any]]:
    """Per (scenario, budget): auto against the best of the three, and whether it meets it."""
    best = _best_costs(rows)
    cells = {(s['scenario'], s['strategy'], s['budget_s']): s for s in summary
             if s['solver'] == 'sqp'}
    out = []
    for scenario, budget in sorted({(s[0], s[2]) for s in cells}):
        auto = cells.get((scenario, 'auto', budget))
        three = {k: cells[(scenario, k, budget)] for k in PAPER_STRATEGIES
                 if (scenario, k, budget) in cells}
        if auto is None or not three:
            continue
        costs = {k: v['mean_best_cost'] for k, v in three.items()
                 if math.isfinite(v['mean_best_cost'])}
        leader = min(costs, key=lambda k: costs[k]) if costs else ''
        top_success = max(v['success_rate'] for v in three.values())
        ratio = auto['mean_best_cost'] / costs[leader] if leader else math.nan
        low, high = ratio_interval(best.get((scenario, 'auto', 'sqp', budget), []),
                                   best.get((scenario, leader, 'sqp', budget), [])) \
            if leader else (math.nan, math.nan)
        cost_ok = (not math.isfinite(ratio) and not costs) or \
            ratio <= 1.0 + AUTO_COST_TOLERANCE
        success_ok = auto['success_rate'] >= top_success - AUTO_SUCCESS_TOLERANCE
        out.append({'scenario': scenario, 'budget_s': budget, 'leader': leader or '–',
                    'leader_cost': costs.get(leader, math.nan),
                    'auto_cost': auto['mean_best_cost'], 'ratio': ratio, 'ratio_low': low,
                    'ratio_high': high, 'cost_ok': cost_ok, 'top_success': top_success,
                    'auto_success': auto['success_rate'], 'success_ok': success_ok,
                    'shares': tuple(auto[f'share_{arm}'] for arm in ARMS)})
    return out


def _best_costs(rows: Sequence[dict[str, str]]
                ) -> dict[tuple[str, str, str, float], list[float]]:
    best: dict[tuple[str, str, str, float], list[float]] = {}
    for row in rows:
        if not row['error']:
            best.setdefault((row['scenario'], row['strategy'], row.get('solver') or 'sqp',
                             float(row['budget_s'])), []).append(_float(row['best_cost']))
    return best


def markdown_tables(summary: Sequence[dict[str, Any]], speed: Sequence[dict[str, Any]],
                    fixed_budget: float | None,
                    rows: Sequence[dict[str, str]] = ()) -> str:
    """The report's tables (markdown); ``rows`` (the runs) add the pairwise cost comparison."""
    best = _best_costs(rows)
    lines = ['### Cost and success vs budget (paper Fig. 6)', '',
             '| scenario | strategy | solver | budget s | runs | mean local solves | success | '
             'mean best cost | median best cost | median distinct (isolated / flat) |',
             '|---|---|---|---|---|---|---|---|---|---|']
    for s in summary:
        lines.append(
            f"| {s['scenario']} | {s['strategy']} | {s['solver']} | {s['budget_s']:g} | "
            f"{s['runs']} | {_fmt(s['mean_solves'], 1)} | {_fmt(s['success_rate'])} | "
            f"{_fmt(s['mean_best_cost'], 1)} | {_fmt(s['median_best_cost'], 1)} | "
            f"{_fmt(s['median_distinct'], 1)} ({_fmt(s['median_isolated'], 1)} / "
            f"{_fmt(s['median_flat'], 1)}) |")
    cells = {(s['scenario'], s['strategy'], s['solver'], s['budget_s']): s for s in summary}
    solvers = [v for v in LOCAL_SOLVERS if any(k[2] == v for k in cells)]
    lines += ['', "### The paper's three strategies per budget, each local solver", '',
              '| scenario | budget s | solver | lowest mean best cost | mean best cost mpm / '
              'nominal / uniform | success mpm / nominal / uniform | '
              'mean distinct mpm / nominal / uniform | P(mpm < nominal) | P(mpm < uniform) |',
              '|---|---|---|---|---|---|---|---|---|']
    for scenario, budget in sorted({(k[0], k[3]) for k in cells}):
        for solver in solvers:
            here = {k[1]: v for k, v in cells.items()
                    if k[0] == scenario and k[2] == solver and k[3] == budget
                    and k[1] in PAPER_STRATEGIES}
            if 'mpm' not in here:
                continue
            costs = {k: v['mean_best_cost'] for k, v in here.items()
                     if math.isfinite(v['mean_best_cost'])}
            lowest = min(costs, key=lambda k: costs[k]) if costs else '–'

            def triple(name: str, here: dict[str, Any] = here, digits: int = 2) -> str:
                return ' / '.join(_fmt(here[k][name], digits) if k in here else '–'
                                  for k in PAPER_STRATEGIES)

            beats = [_fmt(superiority(best.get((scenario, 'mpm', solver, budget), []),
                                      best.get((scenario, other, solver, budget), [])))
                     for other in ('nominal', 'uniform')]
            lines.append(f'| {scenario} | {budget:g} | {solver} | {lowest} | '
                         f'{triple("mean_best_cost", digits=1)} | {triple("success_rate")} | '
                         f'{triple("mean_distinct", digits=1)} | {beats[0]} | {beats[1]} |')
    goal = auto_goal(summary, rows)
    if goal:
        lines += ['', '### auto against the best of the three (goal: cost ≤ 1.05 × the best, '
                  'success ≥ the best − 0.05)', '',
                  '| scenario | budget s | lowest of the three | its mean best cost | '
                  'auto mean best cost | auto / lowest [90 % bootstrap] | cost goal | '
                  'best success of the three | auto success | success goal | '
                  f'auto starts {" / ".join(ARMS)} |',
                  '|---|---|---|---|---|---|---|---|---|---|---|']
        for g in goal:
            shares = ' / '.join(_fmt(v) for v in g['shares'])
            lines.append(
                f"| {g['scenario']} | {g['budget_s']:g} | {g['leader']} | "
                f"{_fmt(g['leader_cost'], 1)} | {_fmt(g['auto_cost'], 1)} | "
                f"{_fmt(g['ratio'])} [{_fmt(g['ratio_low'])}, {_fmt(g['ratio_high'])}] | "
                f"{'met' if g['cost_ok'] else 'missed'} | {_fmt(g['top_success'])} | "
                f"{_fmt(g['auto_success'])} | {'met' if g['success_ok'] else 'missed'} | "
                f'{shares} |')
    if fixed_budget is not None:
        fixed = [s for s in summary if math.isclose(s['budget_s'], fixed_budget)]
        radii = ' / '.join(f'{r:g}' for r in GROUP_RADII)
        lines += ['', f'### Counts, diversity and distance to the nominal at {fixed_budget:g} s',
                  '', '| scenario | strategy | solver | runs | mean solves | median certified | '
                  'median distinct | mean hits per minimum | max hits | isolated share | '
                  f'median groups at {radii} rad | distinct / s | pairwise distance rad | '
                  'distance to nominal rad | best: distance to nominal rad | '
                  'first certified s |',
                  '|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|']
        for s in fixed:
            grouped = ' / '.join(_fmt(s[f'median_{name}'], 1) for name in GROUP_FIELDS)
            lines.append(
                f"| {s['scenario']} | {s['strategy']} | {s['solver']} | {s['runs']} | "
                f"{_fmt(s['mean_solves'], 1)} | {_fmt(s['median_certified'], 1)} | "
                f"{_fmt(s['median_distinct'], 1)} | {_fmt(s['mean_hits'])} | "
                f"{_fmt(s['max_hits'], 0)} | {_fmt(s['isolated_share'])} | {grouped} | "
                f"{_fmt(s['distinct_per_s'])} | {_fmt(s['median_pairwise_distance'])} | "
                f"{_fmt(s['median_nominal_distance'])} | "
                f"{_fmt(s['median_best_nominal_distance'])} | "
                f"{_fmt(s['median_time_to_first_s'])} |")
    lines += ['', '### The best posture of each run: torques and distance to the nominal', '',
              '| scenario | strategy | solver | budget s | mean best cost | mean best Σ τ² | '
              'median distance to nominal rad | median largest joint change rad | '
              'suggestions: median of the farthest from nominal rad |',
              '|---|---|---|---|---|---|---|---|---|']
    for s in summary:
        lines.append(
            f"| {s['scenario']} | {s['strategy']} | {s['solver']} | {s['budget_s']:g} | "
            f"{_fmt(s['mean_best_cost'], 1)} | {_fmt(s['mean_best_torque_cost'], 1)} | "
            f"{_fmt(s['median_best_nominal_distance'])} | "
            f"{_fmt(s['median_best_max_deviation'])} | "
            f"{_fmt(s['median_suggestions_nominal_distance'])} |")
    if speed:
        lines += ['', '### Speed (medians over the repeats)', '',
                  '| scenario | strategy | workers | repeats | local solves/s | feasible/s | '
                  'distinct certified/s | first certified s | maximization s | '
                  'solves/s ratio to 1 worker | distinct/s ratio | load |',
                  '|---|---|---|---|---|---|---|---|---|---|---|---|']
        for s in speed:
            lines.append(
                f"| {s['scenario']} | {s['strategy']} | {s['workers']} | {s['repeats']} | "
                f"{_fmt(s['solves_per_s'], 1)} | {_fmt(s['feasible_per_s'], 1)} | "
                f"{_fmt(s['distinct_per_s'], 1)} | {_fmt(s['time_to_first_s'])} | "
                f"{_fmt(s['maximization_s'])} | {_fmt(s['solves_scaling'])} | "
                f"{_fmt(s['distinct_scaling'])} | {_fmt(s.get('load1', math.nan), 1)} |")
    return '\n'.join(lines) + '\n'


def report(out: Path, fixed_budget: float | None) -> list[Path]:
    """Summaries, tables and plots from the CSVs in ``out``; returns the files written."""
    from mpm_ros.tools import plots

    rows = read_rows(out / 'runs.csv')
    speed_rows = read_rows(out / 'speed.csv', SPEED_FIELDS)
    summary = summarize(rows)
    speed = summarize_speed(speed_rows)
    write_csv(out / 'summary.csv', SUMMARY_FIELDS, summary)
    write_csv(out / 'speed_summary.csv', SPEED_SUMMARY_FIELDS, speed)
    (out / 'tables.md').write_text(markdown_tables(summary, speed, fixed_budget, rows))
    written = [out / 'summary.csv', out / 'speed_summary.csv', out / 'tables.md']
    written += plots.write_all(summary, speed, out, fixed_budget)
    return written


# -- command line ---------------------------------------------------------------------------


def _csv_list(text: str) -> list[str]:
    return [t.strip() for t in text.split(',') if t.strip()]


def _choices(kind: str, allowed: Sequence[str]) -> Callable[[str], tuple[str, ...]]:
    def parse(text: str) -> tuple[str, ...]:
        items = _csv_list(text)
        bad = [i for i in items if i not in allowed]
        if bad or not items:
            raise argparse.ArgumentTypeError(
                f'unknown {kind} {", ".join(bad) or "(none)"}; choose from {", ".join(allowed)}')
        return tuple(items)
    return parse


def _budgets(text: str) -> tuple[float, ...]:
    try:
        values = tuple(float(t) for t in _csv_list(text))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(
            f'budgets must be seconds, e.g. 0.25,1,4: {exc}') from exc
    if not values or not all(math.isfinite(v) and 0 < v <= 3600 for v in values):
        raise argparse.ArgumentTypeError('budgets must be in (0, 3600] s')
    return values


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f'must be >= 1, got {value}')
    return value


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``mpm-bench``."""
    parser = argparse.ArgumentParser(
        prog='mpm-bench', description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--preset', choices=sorted(PRESETS), default='full',
                        help='sweep size (default full; see docs/benchmarks.md)')
    parser.add_argument('--quick', dest='preset', action='store_const', const='quick',
                        help='same as --preset quick (a few minutes on 2 cores)')
    parser.add_argument('--out', type=Path, default=Path('bench_results'),
                        help='results directory (CSV, plots, tables); reused to resume')
    parser.add_argument('--scheduler', metavar='ADDRESS',
                        help='a running Dask scheduler (tcp://host:8786); default: LocalCluster')
    parser.add_argument('--n-workers', type=_positive, default=2,
                        help='LocalCluster worker processes (one thread each), default 2')
    parser.add_argument('--scenarios', type=_choices('scenario', SCENARIOS),
                        help='override the preset, e.g. S1')
    parser.add_argument('--strategies', type=_choices('strategy', STRATEGIES),
                        help='override the preset, e.g. mpm,nominal')
    parser.add_argument('--solvers', type=_choices('local solver', LOCAL_SOLVERS),
                        help="override the preset, e.g. sqp (slsqp runs only the paper's three)")
    parser.add_argument('--nominal-weight', type=float, metavar='W',
                        help='override the preset: closeness weight, (N·m)² per rad² (0: off)')
    parser.add_argument('--budgets', type=_budgets, help='override the preset, seconds, e.g. 1,4')
    parser.add_argument('--seeds', type=_positive,
                        help='override the preset: this many seeds at every budget')
    parser.add_argument('--speed-budget', type=float, help='seconds per speed run')
    parser.add_argument('--speed-repeats', type=int, help='repeats per speed cell (0: skip)')
    parser.add_argument('--speed-only', action='store_true',
                        help='skip the sweep: only the speed experiment, then the report')
    parser.add_argument('--report-only', action='store_true',
                        help='only rebuild summaries, tables and plots from the CSVs')
    progress = parser.add_mutually_exclusive_group()
    progress.add_argument('--progress', dest='progress', action='store_true', default=None,
                          help='progress bar even when stderr is not a terminal')
    progress.add_argument('--no-progress', dest='progress', action='store_false')
    return parser


def preset_of(args: argparse.Namespace) -> Preset:
    """The preset after the command-line overrides."""
    base = PRESETS[args.preset]
    budgets = base.budgets
    if args.budgets is not None:
        seeds = args.seeds or max(n for _, n in base.budgets)
        budgets = tuple((b, seeds) for b in args.budgets)
    elif args.seeds is not None:
        budgets = tuple((b, args.seeds) for b, _ in budgets)
    budget_values = [b for b, _ in budgets]
    fixed = base.fixed_budget if base.fixed_budget in budget_values else max(budget_values)
    return Preset(
        scenarios=args.scenarios or base.scenarios, strategies=args.strategies or base.strategies,
        budgets=budgets, fixed_budget=fixed,
        speed_budget=args.speed_budget if args.speed_budget is not None else base.speed_budget,
        speed_repeats=args.speed_repeats if args.speed_repeats is not None
        else base.speed_repeats, solvers=args.solvers or base.solvers,
        reference_strategies=base.reference_strategies,
        nominal_weight=args.nominal_weight if args.nominal_weight is not None
        else base.nominal_weight)


@contextlib.contextmanager
def dask_client(scheduler: str | None, n_workers: int) -> Iterator[Any]:
    """A client of ``scheduler``, or of a LocalCluster of ``n_workers`` single-thread processes."""
    try:
        from distributed import Client, LocalCluster
    except ImportError as exc:
        raise SystemExit("mpm-bench: the sweep needs dask: pip install 'mpm_ros[bench]'") from exc

    if scheduler:
        client = Client(scheduler)
        try:
            yield client
        finally:
            client.close()
        return
    cluster = LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                           dashboard_address=None)
    client = Client(cluster)
    try:
        yield client
    finally:
        client.close()
        cluster.close()


def main(argv: Sequence[str] | None = None) -> int:
    """Run the sweep, then the speed experiment, then write the report files."""
    args = build_parser().parse_args(argv)
    preset = preset_of(args)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    progress = args.progress if args.progress is not None else sys.stderr.isatty()
    fixed = preset.fixed_budget
    if args.report_only:
        for path in report(out, fixed):
            print(path)
        return 0
    engine = engine_version()
    tasks = [] if args.speed_only else tasks_of(preset)
    try:
        todo = pending_tasks(tasks, out / 'runs.csv')
        weights = {_float(r['nominal_weight']) for r in read_rows(out / 'runs.csv')}
    except ValueError as exc:
        print(f'mpm-bench: {exc}', file=sys.stderr)
        return 2
    if tasks and weights - {preset.nominal_weight}:
        print(f'mpm-bench: {out / "runs.csv"} has runs with nominal weight '
              f'{", ".join(f"{w:g}" for w in sorted(weights))}, not {preset.nominal_weight:g}; '
              'use another --out directory', file=sys.stderr)
        return 2
    meta_path = out / 'meta.json'
    meta = json.loads(meta_path.read_text()) if meta_path.exists() else {'sessions': []}
    session = {'argv': list(sys.argv[1:] if argv is None else argv), 'engine': engine,
               'machine': machine(), 'started': _now(), 'tasks': len(tasks),
               'pending': len(todo), 'preset': preset.__dict__, 'load_start': load_average()}
    meta['sessions'].append(session)
    meta_path.write_text(json.dumps(meta, indent=2, default=str))
    workers = args.n_workers if not args.scheduler else 0
    estimate = f', about {estimate_s(todo, workers) / 60:.1f} min' if workers else ''
    print(f'mpm-bench: {len(tasks)} tasks, {len(tasks) - len(todo)} already done, '
          f'{len(todo)} to run{estimate}; engine {engine}; results in {out}')
    t0 = time.monotonic()
    if todo:
        with dask_client(args.scheduler, args.n_workers) as client:
            sweep = run_sweep(client, tasks, out / 'runs.csv', progress=progress, engine=engine)
        session['sweep_s'] = time.monotonic() - t0
        session.update(sweep_tasks=sweep.tasks, sweep_wall_s=sweep.wall_s,
                       sweep_task_s=sweep.task_s, sweep_workers=sweep.workers,
                       tasks_per_s=sweep.tasks_per_s, busy_share=sweep.busy_share)
        print(f'mpm-bench: sweep ran {sweep.tasks} tasks in {session["sweep_s"]:.0f} s on '
              f'{sweep.workers} Dask workers: {sweep.tasks_per_s:.3f} tasks/s, workers busy '
              f'{100 * sweep.busy_share:.0f} % of the time in runs')
    t1 = time.monotonic()
    if preset.speed_repeats > 0:
        ran = run_speed(out / 'speed.csv', preset.strategies, preset.speed_budget,
                        preset.speed_repeats, progress=progress, engine=engine)
        session['speed_s'] = time.monotonic() - t1
        print(f'mpm-bench: speed experiment ran {ran} runs in {session["speed_s"]:.0f} s')
    session['finished'] = _now()
    session['load_end'] = load_average()
    session['total_s'] = time.monotonic() - t0
    meta_path.write_text(json.dumps(meta, indent=2, default=str))
    written = report(out, fixed)
    print(f'mpm-bench: done in {session["total_s"]:.0f} s; wrote '
          + ', '.join(p.name for p in written))
    return 0


def _now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec='seconds')


if __name__ == '__main__':
    sys.exit(main())
