"""``mpm-bench``: the paper's evaluation (section IV) on our WAREC-1, and a speed experiment.

A sweep is one Dask task per (scenario, strategy, budget, seed); each task runs one search on a
Dask worker and returns one CSV row (counts, costs, success, times, diversity). Rows are
appended to ``runs.csv`` as tasks complete, so an interrupted sweep resumes where it stopped:
tasks whose key is already in the CSV are skipped. A LocalCluster (``--n-workers`` processes,
one thread each) is started unless ``--scheduler ADDRESS`` names a running scheduler.

After the sweep, the speed experiment runs in this process (not inside Dask, so the two do not
compete for cores): S1, each strategy with ``workers=1`` and ``workers=2``, a few repeats.
Then ``summary.csv``, ``speed_summary.csv``, ``tables.md`` and the PNG plots are written.

Scenarios (paper section IV): S1 biped stance, both arms down, no obstacle; S2 the same plus a
bar (a 6 cm square box, 60 cm long, along y) in front of the left arm at elbow height.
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

from mpm_ros.core.obstacles import Obstacle
from mpm_ros.core.problem import PostureSpec
from mpm_ros.core.robot import default_config_path
from mpm_ros.core.search import RunConfig, RunResult, Search
from mpm_ros.core.strategies import STRATEGIES

SCENARIOS: tuple[str, ...] = ('S1', 'S2')
# In front of the hanging left arm (x = 0, y = 0.40, z 0.6..1.6) at elbow height, 5 cm clear
# of the nominal posture: arm postures that swing the left arm forward must go around it.
BAR = Obstacle('bar', 'box', (0.06, 0.6, 0.06), position=(0.15, 0.55, 1.0))
TASK_FIELDS: tuple[str, ...] = ('scenario', 'strategy', 'budget_s', 'seed')
RESULT_FIELDS: tuple[str, ...] = (
    'local_solves', 'converged', 'feasible', 'distinct', 'isolated', 'flat', 'success',
    'best_cost', 'mean_cost', 'median_cost', 'time_to_first_s', 'maximization_s',
    'elapsed_s', 'pairwise_distance', 'nominal_distance', 'dropped', 'stop_reason',
    'worker', 'engine', 'error')
FIELDS: tuple[str, ...] = TASK_FIELDS + RESULT_FIELDS
SPEED_FIELDS: tuple[str, ...] = (
    'scenario', 'strategy', 'workers', 'repeat', 'budget_s', 'local_solves', 'feasible',
    'distinct', 'isolated', 'elapsed_s', 'solves_per_s', 'feasible_per_s', 'distinct_per_s',
    'time_to_first_s', 'maximization_s', 'best_cost', 'engine')
ENGINE_PATHS = ('mpm_ros/core', 'urdf')  # what the measured figures depend on
TASK_OVERHEAD_S = 0.1  # per-task cost beyond the budget (scheduling, flat directions), measured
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

    """

    scenarios: tuple[str, ...]
    strategies: tuple[str, ...]
    budgets: tuple[tuple[float, int], ...]
    fixed_budget: float
    speed_budget: float
    speed_repeats: int


PRESETS: dict[str, Preset] = {
    'quick': Preset(scenarios=SCENARIOS, strategies=STRATEGIES,
                    budgets=((0.25, 6), (1.0, 6), (4.0, 3)), fixed_budget=4.0,
                    speed_budget=3.0, speed_repeats=1),
    'full': Preset(scenarios=SCENARIOS, strategies=STRATEGIES,
                   budgets=((0.25, 50), (0.5, 50), (1.0, 50), (2.0, 40), (4.0, 25), (8.0, 12),
                            (20.0, 6)),
                   fixed_budget=20.0, speed_budget=5.0, speed_repeats=3),
}


@dataclass(frozen=True)
class Task:
    """One run of the sweep."""

    scenario: str
    strategy: str
    budget_s: float
    seed: int

    @property
    def key(self) -> tuple[str, str, str, str]:
        """The resume key, as the CSV spells it."""
        return (self.scenario, self.strategy, format_budget(self.budget_s), str(self.seed))


def format_budget(budget_s: float) -> str:
    """A budget as written in the CSV (no float noise, so keys compare as strings)."""
    return f'{budget_s:g}'


def scenario_spec(name: str) -> PostureSpec:
    """The posture problem of scenario ``name`` ('S1' or 'S2')."""
    config = str(default_config_path())
    if name == 'S1':
        return PostureSpec(config)
    if name == 'S2':
        return PostureSpec(config, obstacles=(BAR,))
    raise ValueError(f'unknown scenario {name!r}; choose from {", ".join(SCENARIOS)}')


def tasks_of(preset: Preset) -> list[Task]:
    """Every task of a preset, seed-major, so an interrupted sweep has every cell partly done."""
    tasks = []
    max_seeds = max(n for _, n in preset.budgets)
    for seed in range(max_seeds):
        for scenario, strategy, (budget, seeds) in itertools.product(
                preset.scenarios, preset.strategies, preset.budgets):
            if seed < seeds:
                tasks.append(Task(scenario, strategy, budget, seed))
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


def record(task: Task, result: RunResult, nominal: np.ndarray, engine: str) -> dict[str, Any]:
    """The CSV row of one finished run."""
    s = result.stats
    costs = [m.cost for m in result.minima]
    pairwise, to_nominal = diversity([m.coordinates for m in result.minima], nominal)
    return {
        'scenario': task.scenario, 'strategy': task.strategy,
        'budget_s': format_budget(task.budget_s), 'seed': task.seed,
        'local_solves': s.local_solves, 'converged': s.converged, 'feasible': s.feasible,
        'distinct': s.distinct, 'isolated': s.isolated, 'flat': s.distinct - s.isolated,
        'success': int(s.distinct > 0),
        'best_cost': min(costs) if costs else math.nan,
        'mean_cost': statistics.fmean(costs) if costs else math.nan,
        'median_cost': statistics.median(costs) if costs else math.nan,
        'time_to_first_s': s.time_to_first_s if s.time_to_first_s is not None else math.nan,
        'maximization_s': s.maximization_s if s.maximization_s is not None else math.nan,
        'elapsed_s': s.elapsed_s, 'pairwise_distance': pairwise,
        'nominal_distance': to_nominal, 'dropped': s.dropped, 'stop_reason': result.stop_reason,
        'worker': f'{platform.node()}:{os.getpid()}', 'engine': engine, 'error': '',
    }


def run_task(task: Task, engine: str = 'unknown') -> dict[str, Any]:
    """Run one task in this process (a Dask worker), reusing its cached robot and problems.

    A failing run is returned as a row with ``error`` set, so the sweep goes on and the
    failure is visible in the CSV (delete the row to retry it).
    """
    try:
        spec = scenario_spec(task.scenario)
        search = _search()
        problem, _ = search.problem(spec)
        result = search.run(spec, RunConfig(strategy=task.strategy, budget_s=task.budget_s,
                                            seed=task.seed, workers=1))
        return record(task, result, np.asarray(problem.coordinates(result.nominal_x)), engine)
    except Exception as exc:  # noqa: BLE001 - one failing run must not end the sweep
        row: dict[str, Any] = dict.fromkeys(FIELDS, '')
        row.update(scenario=task.scenario, strategy=task.strategy,
                   budget_s=format_budget(task.budget_s), seed=task.seed, engine=engine,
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


def run_sweep(client: Any, tasks: Sequence[Task], csv_path: Path, progress: bool = False,
              engine: str = 'unknown') -> int:
    """Run the tasks not yet in ``csv_path`` on a Dask client, appending rows as they finish.

    Returns:
        The number of tasks run.

    """
    from distributed import as_completed

    todo = pending_tasks(tasks, csv_path)
    if not todo:
        return 0
    writer = CsvAppender(csv_path, FIELDS)
    bar = Progress(len(todo), progress)
    futures = [client.submit(run_task, task, engine, pure=False, key=f'mpm-bench-{i}-'
                             f'{"-".join(task.key)}-{os.getpid()}-{time.monotonic_ns()}')
               for i, task in enumerate(todo)]
    try:
        for future in as_completed(futures):
            writer.write(future.result())
            future.release()
            bar.update()
    finally:
        bar.close()
        writer.close()
        for future in futures:
            future.cancel()
    return len(todo)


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
                'engine': engine})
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
    'scenario', 'strategy', 'budget_s', 'runs', 'errors', 'mean_solves', 'success_rate',
    'mean_best_cost', 'median_best_cost', 'mean_mean_cost', 'median_distinct',
    'mean_distinct', 'median_isolated', 'median_flat', 'median_feasible',
    'median_time_to_first_s', 'median_maximization_s', 'median_pairwise_distance',
    'median_nominal_distance', 'distinct_per_s')


def _grouped(rows: Sequence[dict[str, str]], third: str, kind: Callable[[str], Any]
             ) -> list[tuple[tuple[str, str, Any], list[dict[str, str]]]]:
    """Rows grouped by (scenario, strategy, kind(row[third])), in scenario/strategy order."""
    groups: dict[tuple[str, str, Any], list[dict[str, str]]] = {}
    for row in rows:
        groups.setdefault((row['scenario'], row['strategy'], kind(row[third])), []).append(row)
    order = {s: i for i, s in enumerate(STRATEGIES)}
    return sorted(groups.items(),
                  key=lambda kv: (kv[0][0], order.get(kv[0][1], 99), kv[0][2]))


def summarize(rows: Sequence[dict[str, str]]) -> list[dict[str, Any]]:
    """One line per (scenario, strategy, budget): means, medians and the success rate.

    ``mean_best_cost`` is the paper's Fig. 6 figure: the average over the successful runs of the
    lowest cost found (a run without a feasible posture has no cost).
    """
    out = []
    for (scenario, strategy, budget), group in _grouped(rows, 'budget_s', float):
        ok = [r for r in group if not r['error']]

        def col(name: str, rows_: Sequence[dict[str, str]] = ok) -> list[float]:
            return [_float(r[name]) for r in rows_]

        out.append({
            'scenario': scenario, 'strategy': strategy, 'budget_s': budget, 'runs': len(ok),
            'errors': len(group) - len(ok), 'mean_solves': _mean(col('local_solves')),
            'success_rate': _mean(col('success')),
            'mean_best_cost': _mean(col('best_cost')),
            'median_best_cost': _median(col('best_cost')),
            'mean_mean_cost': _mean(col('mean_cost')),
            'median_distinct': _median(col('distinct')), 'mean_distinct': _mean(col('distinct')),
            'median_isolated': _median(col('isolated')), 'median_flat': _median(col('flat')),
            'median_feasible': _median(col('feasible')),
            'median_time_to_first_s': _median(col('time_to_first_s')),
            'median_maximization_s': _median(col('maximization_s')),
            'median_pairwise_distance': _median(col('pairwise_distance')),
            'median_nominal_distance': _median(col('nominal_distance')),
            'distinct_per_s': _mean(col('distinct')) / budget,
        })
    return out


SPEED_SUMMARY_FIELDS: tuple[str, ...] = (
    'scenario', 'strategy', 'workers', 'repeats', 'solves_per_s', 'feasible_per_s',
    'distinct_per_s', 'time_to_first_s', 'maximization_s', 'solves_scaling',
    'distinct_scaling')


def summarize_speed(rows: Sequence[dict[str, str]]) -> list[dict[str, Any]]:
    """Medians per (scenario, strategy, workers), and the rate ratio to one worker."""
    grouped = _grouped(rows, 'workers', int)
    groups = dict(grouped)
    out = []
    for (scenario, strategy, workers), group in grouped:
        line: dict[str, Any] = {
            'scenario': scenario, 'strategy': strategy, 'workers': workers,
            'repeats': len(group)}
        for name in ('solves_per_s', 'feasible_per_s', 'distinct_per_s', 'time_to_first_s',
                     'maximization_s'):
            line[name] = _median(_float(r[name]) for r in group)
        one = groups.get((scenario, strategy, 1))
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


def markdown_tables(summary: Sequence[dict[str, Any]], speed: Sequence[dict[str, Any]],
                    fixed_budget: float | None,
                    rows: Sequence[dict[str, str]] = ()) -> str:
    """The report's tables (markdown); ``rows`` (the runs) add the pairwise cost comparison."""
    best: dict[tuple[str, str, float], list[float]] = {}
    for row in rows:
        if not row['error']:
            best.setdefault((row['scenario'], row['strategy'], float(row['budget_s'])),
                            []).append(_float(row['best_cost']))
    lines = ['### Cost and success vs budget (paper Fig. 6)', '',
             '| scenario | strategy | budget s | runs | mean local solves | success | '
             'mean best cost | median best cost | median distinct (isolated / flat) |',
             '|---|---|---|---|---|---|---|---|---|']
    for s in summary:
        lines.append(
            f"| {s['scenario']} | {s['strategy']} | {s['budget_s']:g} | {s['runs']} | "
            f"{_fmt(s['mean_solves'], 1)} | {_fmt(s['success_rate'])} | "
            f"{_fmt(s['mean_best_cost'], 1)} | {_fmt(s['median_best_cost'], 1)} | "
            f"{_fmt(s['median_distinct'], 1)} ({_fmt(s['median_isolated'], 1)} / "
            f"{_fmt(s['median_flat'], 1)}) |")
    lines += ['', '### Max-σ-Min against the baselines, per budget', '',
              '| scenario | budget s | lowest mean best cost | mpm / nominal cost | '
              'mpm / uniform cost | success mpm / nominal / uniform | '
              'mean distinct mpm / nominal / uniform | P(mpm < nominal) | P(mpm < uniform) |',
              '|---|---|---|---|---|---|---|---|---|']
    cells = {(s['scenario'], s['strategy'], s['budget_s']): s for s in summary}
    for scenario, budget in sorted({(s['scenario'], s['budget_s']) for s in summary}):
        here = {k[1]: v for k, v in cells.items() if k[0] == scenario and k[2] == budget}
        if 'mpm' not in here:
            continue
        costs = {k: v['mean_best_cost'] for k, v in here.items()
                 if math.isfinite(v['mean_best_cost'])}
        lowest = min(costs, key=lambda k: costs[k]) if costs else '–'

        def ratio(other: str, here: dict[str, Any] = here) -> str:
            if other not in here:
                return '–'
            return _fmt(here['mpm']['mean_best_cost'] / here[other]['mean_best_cost'])

        def triple(name: str, here: dict[str, Any] = here, digits: int = 2) -> str:
            return ' / '.join(_fmt(here[k][name], digits) if k in here else '–'
                              for k in STRATEGIES)

        beats = [_fmt(superiority(best.get((scenario, 'mpm', budget), []),
                                  best.get((scenario, other, budget), [])))
                 for other in ('nominal', 'uniform')]
        lines.append(f'| {scenario} | {budget:g} | {lowest} | {ratio("nominal")} | '
                     f'{ratio("uniform")} | {triple("success_rate")} | '
                     f'{triple("mean_distinct", digits=1)} | {beats[0]} | {beats[1]} |')
    if fixed_budget is not None:
        fixed = [s for s in summary if math.isclose(s['budget_s'], fixed_budget)]
        lines += ['', f'### Counts and diversity at {fixed_budget:g} s', '',
                  '| scenario | strategy | runs | mean solves | median feasible | '
                  'median distinct | isolated | flat | distinct / s | '
                  'pairwise distance rad | distance to nominal rad | first feasible s |',
                  '|---|---|---|---|---|---|---|---|---|---|---|---|']
        for s in fixed:
            lines.append(
                f"| {s['scenario']} | {s['strategy']} | {s['runs']} | "
                f"{_fmt(s['mean_solves'], 1)} | {_fmt(s['median_feasible'], 1)} | "
                f"{_fmt(s['median_distinct'], 1)} | {_fmt(s['median_isolated'], 1)} | "
                f"{_fmt(s['median_flat'], 1)} | {_fmt(s['distinct_per_s'])} | "
                f"{_fmt(s['median_pairwise_distance'])} | "
                f"{_fmt(s['median_nominal_distance'])} | "
                f"{_fmt(s['median_time_to_first_s'])} |")
    if speed:
        lines += ['', '### Speed (medians over the repeats)', '',
                  '| scenario | strategy | workers | repeats | local solves/s | feasible/s | '
                  'distinct feasible/s | first feasible s | maximization s | '
                  'solves/s ratio to 1 worker | distinct/s ratio |',
                  '|---|---|---|---|---|---|---|---|---|---|---|']
        for s in speed:
            lines.append(
                f"| {s['scenario']} | {s['strategy']} | {s['workers']} | {s['repeats']} | "
                f"{_fmt(s['solves_per_s'], 1)} | {_fmt(s['feasible_per_s'], 1)} | "
                f"{_fmt(s['distinct_per_s'], 1)} | {_fmt(s['time_to_first_s'])} | "
                f"{_fmt(s['maximization_s'])} | {_fmt(s['solves_scaling'])} | "
                f"{_fmt(s['distinct_scaling'])} |")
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
                        help='same as --preset quick (under 5 minutes on 2 cores)')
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
        else base.speed_repeats)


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
    except ValueError as exc:
        print(f'mpm-bench: {exc}', file=sys.stderr)
        return 2
    meta_path = out / 'meta.json'
    meta = json.loads(meta_path.read_text()) if meta_path.exists() else {'sessions': []}
    session = {'argv': list(sys.argv[1:] if argv is None else argv), 'engine': engine,
               'machine': machine(), 'started': _now(), 'tasks': len(tasks),
               'pending': len(todo), 'preset': preset.__dict__}
    meta['sessions'].append(session)
    meta_path.write_text(json.dumps(meta, indent=2, default=str))
    workers = args.n_workers if not args.scheduler else 0
    estimate = f', about {estimate_s(todo, workers) / 60:.1f} min' if workers else ''
    print(f'mpm-bench: {len(tasks)} tasks, {len(tasks) - len(todo)} already done, '
          f'{len(todo)} to run{estimate}; engine {engine}; results in {out}')
    t0 = time.monotonic()
    if todo:
        with dask_client(args.scheduler, args.n_workers) as client:
            ran = run_sweep(client, tasks, out / 'runs.csv', progress=progress, engine=engine)
        session['sweep_s'] = time.monotonic() - t0
        print(f'mpm-bench: sweep ran {ran} tasks in {session["sweep_s"]:.0f} s')
    t1 = time.monotonic()
    if preset.speed_repeats > 0:
        ran = run_speed(out / 'speed.csv', preset.strategies, preset.speed_budget,
                        preset.speed_repeats, progress=progress, engine=engine)
        session['speed_s'] = time.monotonic() - t1
        print(f'mpm-bench: speed experiment ran {ran} runs in {session["speed_s"]:.0f} s')
    session['finished'] = _now()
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
