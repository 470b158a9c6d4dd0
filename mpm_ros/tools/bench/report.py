"""The report of a sweep: summaries per cell, the verdicts, the tables and the plots.

:func:`summarize` makes one line per (scenario, strategy, solver, budget) of ``runs.csv`` and
:func:`summarize_speed` one per (scenario, strategy, workers) of ``speed.csv``; the verdicts
compare strategies (:func:`superiority`, :func:`ratio_interval`) and judge ``auto`` against the
best of the paper's three (:func:`auto_goal`); :func:`markdown_tables` writes them as
``tables.md`` and :func:`report` writes every report file.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
import math
from pathlib import Path
import statistics
from typing import Any

import numpy as np

from mpm_ros.core.allocator import ARMS
from mpm_ros.core.strategies import LOCAL_SOLVERS, PAPER_STRATEGIES, STRATEGIES
from mpm_ros.tools.bench.results import (
    GROUP_FIELDS,
    GROUP_RADII,
    SPEED_FIELDS,
    parse_arm_solves,
    parse_float,
    read_rows,
    write_csv,
)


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
            return [parse_float(r.get(name, '')) for r in rows_]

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
            line[name] = _median(parse_float(r.get(name, '')) for r in group)
        one = groups_.get((scenario, strategy, 1))
        for name, rate in (('solves_scaling', 'solves_per_s'),
                           ('distinct_scaling', 'distinct_per_s')):
            base = _median(parse_float(r[rate]) for r in one) if one else math.nan
            line[name] = line[rate] / base if base and math.isfinite(base) else math.nan
        out.append(line)
    return out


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
                             float(row['budget_s'])), []).append(parse_float(row['best_cost']))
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

