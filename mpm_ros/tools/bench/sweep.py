"""Running a sweep: each task a search on a Dask worker, its row appended as it finishes.

:func:`run_sweep` submits the tasks not yet in ``runs.csv`` (so an interrupted sweep resumes
where it stopped) and appends each finished task's row (:func:`record`: counts, costs, success,
times, diversity, closeness to the nominal). :func:`run_speed` is the speed experiment, run in
this process (not inside Dask, so the two do not compete for cores). :func:`dask_client` starts
a LocalCluster unless a running scheduler is named.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
import contextlib
from dataclasses import dataclass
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

from mpm_ros.core.problem import PostureProblem
from mpm_ros.core.search import RunConfig, RunResult, Search
from mpm_ros.core.selection import SelectionRule, select_minima
from mpm_ros.tools.bench.presets import Task, scenario_spec
from mpm_ros.tools.bench.results import (
    FIELDS,
    GROUP_FIELDS,
    GROUP_RADII,
    SPEED_FIELDS,
    TASK_FIELDS,
    CsvAppender,
    format_arm_solves,
    format_budget,
    parse_float,
    read_rows,
)

ENGINE_PATHS = ('mpm_ros/core', 'urdf')  # what the measured figures depend on
_SEARCH: dict[str, Search] = {}  # one per process, so a Dask worker loads the robot once


def engine_version() -> str:
    """The engine measured: ``$MPM_BENCH_ENGINE`` if set, else the package's git commit.

    ``+dirty`` is added when an engine file has uncommitted changes.
    """
    label = os.environ.get('MPM_BENCH_ENGINE')
    if label:
        return label
    root = Path(__file__).resolve().parents[3]  # the checkout: bench/ in tools/ in mpm_ros/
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


def load_average() -> float:
    """The 1-minute load average (NaN where the OS has none)."""
    try:
        return os.getloadavg()[0]
    except (AttributeError, OSError):
        return math.nan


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
            elapsed = parse_float(str(row.get('elapsed_s', '')))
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

