"""``mpm-speed``: the local solver against the SLSQP reference, or against an earlier engine.

A benchmark (never a test). For each strategy and seed, runs the same search once per local
solver — the project's SQP, scipy's SLSQP (:mod:`mpm_ros.core.slsqp`) — same problem, same
starts (same seed, and Max-σ-Min's local maximum found by the project's solver in both), same
budget, one worker, back to back so that the machine's load weighs on all alike. Every minimum
is certified the same way (:mod:`mpm_ros.core.certificate`).

``--baseline DIR`` also runs every (seed, strategy, solver) on a frozen copy of an earlier
engine (``git archive <commit> | tar -x -C DIR``), in a child process of the same venv with
``PYTHONPATH=DIR`` (:mod:`mpm_ros.tools.speed_child`), this checkout's engine in another child,
alternating which goes first; a 3-million-step Python loop (the machine probe) is timed before
and after.

Prints, per strategy, the medians over the seeds of: certified minima per second, distinct
certified minima, best and median cost, time to the first certified minimum (from the call,
maximization included), dropped solves, and the ratios of the rates to SLSQP's and to the
baseline's; ``--json`` writes every run.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
import json
import math
import os
from pathlib import Path
import statistics
import subprocess
import sys
from typing import Any

from mpm_ros.core.search import Search
from mpm_ros.core.strategies import LOCAL_SOLVERS, STRATEGIES
from mpm_ros.tools import iteration_costs, speed_child
from mpm_ros.tools.speed_child import SCENARIOS, SOLVERS, scenario_spec


def _median(rows: Sequence[dict[str, Any]], key: str) -> float:
    values = [float(v) for r in rows if isinstance(v := r[key], (int, float))]
    return statistics.median(values) if values else math.nan


def _ratio(value: float, reference: float) -> str:
    return f'{value / reference:.1f}×' if reference > 0 and math.isfinite(value) else '—'


def summary(rows: Sequence[dict[str, Any]], strategies: Sequence[str],
            solvers: Sequence[str], engines: Sequence[str] = ('current',)) -> str:
    """The table of medians (markdown), one line per strategy, engine and solver."""
    lines = ['| strategy | engine | solver | certified minima / s | rate vs slsqp | '
             'rate vs baseline | distinct certified | best cost | median cost | '
             'first certified (s) | dropped |',
             '|---|---|---|---|---|---|---|---|---|---|---|']

    def rate(strategy: str, engine: str, solver: str) -> float:
        return _median([r for r in rows if r['strategy'] == strategy and
                        r['engine'] == engine and r['solver'] == solver], 'certified_per_s')

    for strategy in strategies:
        for engine in engines:
            for solver in solvers:
                mine = [r for r in rows if r['strategy'] == strategy and
                        r['engine'] == engine and r['solver'] == solver]
                value = rate(strategy, engine, solver)
                vs_slsqp = _ratio(value, rate(strategy, engine, 'slsqp')) \
                    if 'slsqp' in solvers else '—'
                vs_baseline = _ratio(value, rate(strategy, 'baseline', solver)) \
                    if 'baseline' in engines else '—'
                lines.append(
                    f'| {strategy} | {engine} | {solver} | {value:.2f} | {vs_slsqp} | '
                    f'{vs_baseline} | {_median(mine, "distinct"):.0f} | '
                    f'{_median(mine, "best"):.1f} | {_median(mine, "median"):.1f} | '
                    f'{_median(mine, "first_s"):.2f} | {sum(int(r["dropped"]) for r in mine)} |')
    return '\n'.join(lines)


class ChildEngine:
    """An engine's tree served by a child process (:mod:`mpm_ros.tools.speed_child`)."""

    def __init__(self, name: str, tree: Path) -> None:
        """Start ``python speed_child.py`` with ``PYTHONPATH=tree``."""
        self.name = name
        env = dict(os.environ, PYTHONPATH=str(tree))
        self._process = subprocess.Popen(
            # -P: run by path without its folder first on sys.path (tools/ is no package root)
            [sys.executable, '-P', str(Path(speed_child.__file__).resolve())], env=env,
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)

    def request(self, job: dict[str, Any]) -> dict[str, Any]:
        """Send one request, wait for its answer."""
        assert self._process.stdin is not None and self._process.stdout is not None
        self._process.stdin.write(json.dumps(job) + '\n')
        self._process.stdin.flush()
        answer = self._process.stdout.readline()
        if not answer:
            raise RuntimeError(f"the {self.name} engine's process ended (exit code "
                               f'{self._process.wait()})')
        return dict(json.loads(answer))

    def close(self) -> None:
        """End the child."""
        if self._process.stdin is not None:
            self._process.stdin.close()
        self._process.wait(timeout=60)


class InProcessEngine:
    """This checkout's engine in this process."""

    name = 'current'

    def __init__(self) -> None:
        """Own a search (and its worker)."""
        self._search = Search()

    def request(self, job: dict[str, Any]) -> dict[str, Any]:
        """Run one request here."""
        if job.get('probe'):
            return {'probe_s': speed_child.machine_probe()}
        return speed_child.run_job(self._search, job)

    def close(self) -> None:
        """Close the search."""
        self._search.close()


def main(argv: Sequence[str] | None = None) -> None:
    """Parse, run every (seed, strategy, solver, engine), print each run and the medians."""
    parser = argparse.ArgumentParser(prog='mpm-speed', description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--strategies', default=','.join(STRATEGIES),
                        help='comma-separated, from: ' + ', '.join(STRATEGIES))
    parser.add_argument('--solvers', default=','.join(LOCAL_SOLVERS),
                        help='comma-separated, from: ' + ', '.join(SOLVERS) + " (the SQP's "
                        "variants find Max-σ-Min's maximum with their own settings)")
    parser.add_argument('--budget', type=float, default=10.0, help='seconds per run')
    parser.add_argument('--seeds', type=int, default=3)
    parser.add_argument('--scenario', choices=SCENARIOS, default='S1')
    parser.add_argument('--baseline', type=Path, metavar='DIR',
                        help='also run each case on the engine in DIR (a source tree of this '
                        'project, e.g. from git archive), alternating with this checkout')
    parser.add_argument('--parts', type=int, metavar='N',
                        help="instead: where one iteration's time goes, on N starts of each "
                        'strategy, compiled kernel against the Python reference')
    parser.add_argument('--json', type=Path, help='write every run here')
    args = parser.parse_args(argv)
    if args.parts is not None:
        probe = speed_child.machine_probe()
        print(f'{args.scenario}, {args.parts} starts per strategy; machine probe (3-million-'
              f'step Python loop) {probe:.2f} s\n')
        print(iteration_costs.table(iteration_costs.run(scenario_spec(args.scenario),
                                                        args.parts)))
        return
    strategies = [s for s in args.strategies.split(',') if s]
    solvers = [s for s in args.solvers.split(',') if s]
    for name, chosen, valid in (('strategy', strategies, STRATEGIES),
                                ('solver', solvers, tuple(SOLVERS))):
        unknown = [c for c in chosen if c not in valid]
        if unknown:
            parser.error(f'unknown {name} {unknown[0]!r}; valid: {", ".join(valid)}')
    if args.baseline is not None and not (args.baseline / 'mpm_ros' / 'core').is_dir():
        parser.error(f'--baseline {args.baseline}: not a source tree of mpm_ros '
                     '(no mpm_ros/core in it)')
    engines: list[ChildEngine | InProcessEngine]
    if args.baseline is None:
        engines = [InProcessEngine()]
    else:
        here = Path(__file__).resolve().parents[2]
        engines = [ChildEngine('baseline', args.baseline.resolve()),
                   ChildEngine('current', here)]
    rows = []
    probes = []
    try:
        probes.append(engines[0].request({'probe': True})['probe_s'])
        for seed in range(args.seeds):
            for strategy in strategies:
                for solver in solvers:
                    # Alternate which engine goes first, so that load weighs on both alike.
                    order = engines if (seed + strategies.index(strategy)) % 2 == 0 \
                        else engines[::-1]
                    for engine in order:
                        row = engine.request({
                            'scenario': args.scenario, 'strategy': strategy,
                            'solver': solver, 'seed': seed, 'budget_s': args.budget,
                            'engine': engine.name})
                        rows.append(row)
                        print(f'{strategy:8s} {engine.name:8s} {solver:16s} seed {seed}: '
                              f'{row["certified"]} certified ({row["certified_per_s"]:.2f}/s) '
                              f'of {row["local_solves"]} solves, {row["distinct"]} distinct, '
                              f'best {row["best"]}, first {row["first_s"]}', flush=True)
        probes.append(engines[0].request({'probe': True})['probe_s'])
    finally:
        for engine in engines:
            engine.close()
    load = os.getloadavg()[0] if hasattr(os, 'getloadavg') else math.nan
    names = [e.name for e in engines]
    print(f'\n{args.scenario}, {args.budget:g} s per run, one worker, {args.seeds} seeds, '
          f'medians; machine probe (3-million-step Python loop) {probes[0]:.2f} s before, '
          f'{probes[-1]:.2f} s after; load average at the end {load:.2f}\n')
    print(summary(rows, strategies, solvers, names))
    if args.json:
        args.json.write_text(json.dumps({
            'scenario': args.scenario, 'budget_s': args.budget, 'load_average': load,
            'probe_s': probes, 'baseline': str(args.baseline) if args.baseline else None,
            'runs': rows}, indent=1))


if __name__ == '__main__':
    main()
