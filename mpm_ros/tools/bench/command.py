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
from collections.abc import Callable, Sequence
import datetime
import json
import math
from pathlib import Path
import sys
import time

from mpm_ros.core.strategies import LOCAL_SOLVERS, STRATEGIES
from mpm_ros.tools.bench.presets import PRESETS, SCENARIOS, Preset, estimate_s, tasks_of
from mpm_ros.tools.bench.report import report
from mpm_ros.tools.bench.results import parse_float, read_rows
from mpm_ros.tools.bench.sweep import (
    dask_client,
    engine_version,
    load_average,
    machine,
    pending_tasks,
    run_speed,
    run_sweep,
)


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
        weights = {parse_float(r['nominal_weight']) for r in read_rows(out / 'runs.csv')}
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

