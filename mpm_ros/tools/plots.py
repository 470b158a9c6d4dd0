"""Plots of ``mpm-bench`` results (matplotlib, Agg backend: headless, no display needed).

* ``cost_success_<scenario>.png``: like the paper's Fig. 6, the mean of the lowest cost found
  and the success rate against the budget, one line per strategy and local solver (dashed: the
  SLSQP reference on the same starts), plus the mean number of local solves per run at each
  budget (the budget expressed in solves);
* ``diversity.png``: at the fixed budget, distinct minima per run (isolated / on flat valleys),
  mean pairwise joint-space distance among them and mean distance to the nominal posture;
* ``speed.png``: local solves/s and distinct feasible minima/s with one and two workers.
"""

from __future__ import annotations

from collections.abc import Sequence
import math
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402 - the backend must be chosen first
from matplotlib.ticker import NullFormatter  # noqa: E402

COLORS = {'mpm': 'tab:red', 'nominal': 'tab:blue', 'uniform': 'tab:green',
          'auto': 'tab:purple'}
LABELS = {'mpm': 'Max-σ-Min', 'nominal': 'nominal σ=20°', 'uniform': 'uniform',
          'auto': 'auto'}
MARKERS = {'mpm': 'o', 'nominal': 's', 'uniform': '^', 'auto': 'D'}
SOLVER_LINES = {'sqp': '-', 'slsqp': '--'}


def _strategies(rows: Sequence[dict[str, Any]]) -> list[str]:
    seen: list[str] = []
    for row in rows:
        if row['strategy'] not in seen:
            seen.append(row['strategy'])
    return seen


def _configurations(rows: Sequence[dict[str, Any]]) -> list[tuple[str, str]]:
    """(strategy, solver) pairs in first-seen order (rows without a solver: the SQP)."""
    seen: list[tuple[str, str]] = []
    for row in rows:
        pair = (row['strategy'], row.get('solver') or 'sqp')
        if pair not in seen:
            seen.append(pair)
    return seen


def _label(strategy: str, solver: str) -> str:
    name = LABELS.get(strategy, strategy)
    return name if solver == 'sqp' else f'{name}, {solver.upper()}'


def _scenarios(rows: Sequence[dict[str, Any]]) -> list[str]:
    return sorted({row['scenario'] for row in rows})


def _log_if_positive(ax: Any, values: Sequence[float]) -> None:
    """Log scale when some value can be drawn on it (a run set may have found nothing)."""
    if any(math.isfinite(v) and v > 0 for v in values):
        ax.set_yscale('log')
    else:
        ax.text(0.5, 0.5, 'no feasible posture found', transform=ax.transAxes, ha='center')


def cost_success(summary: Sequence[dict[str, Any]], scenario: str, path: Path) -> Path:
    """Fig. 6 of the paper for one scenario: cost, success and local solves vs budget."""
    rows = [r for r in summary if r['scenario'] == scenario]
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    for strategy, solver in _configurations(rows):
        line = sorted((r for r in rows if r['strategy'] == strategy
                       and (r.get('solver') or 'sqp') == solver), key=lambda r: r['budget_s'])
        budgets = [r['budget_s'] for r in line]
        style = dict(color=COLORS.get(strategy), marker=MARKERS.get(strategy, 'x'),
                     linestyle=SOLVER_LINES.get(solver, ':'), label=_label(strategy, solver),
                     alpha=1.0 if solver == 'sqp' else 0.7)
        axes[0].plot(budgets, [r['mean_best_cost'] for r in line], **style)
        axes[1].plot(budgets, [r['success_rate'] for r in line], **style)
        axes[2].plot(budgets, [r['mean_solves'] for r in line], **style)
    axes[0].set_ylabel('mean lowest cost found, (N·m)²')
    _log_if_positive(axes[0], [r['mean_best_cost'] for r in rows])
    axes[1].set_ylabel('success rate (a feasible posture)')
    axes[1].set_ylim(-0.03, 1.03)
    axes[2].set_ylabel('mean local solves per run')
    _log_if_positive(axes[2], [r['mean_solves'] for r in rows])
    runs = sorted({r['runs'] for r in rows})
    ticks = sorted({r['budget_s'] for r in rows})
    for ax in axes:
        ax.set_xscale('log')
        ax.set_xticks(ticks)
        ax.set_xticklabels([f'{t:g}' for t in ticks])
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.yaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel('budget, s')
        ax.grid(True, which='both', alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(f'{scenario}: cost and success vs budget ({runs[0]}–{runs[-1]} seeds per point)'
                 if runs else scenario)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def diversity(summary: Sequence[dict[str, Any]], fixed_budget: float, path: Path) -> Path:
    """Counts (isolated / flat) and diversity bars per scenario and strategy at one budget."""
    rows = [r for r in summary if math.isclose(r['budget_s'], fixed_budget)]
    scenarios = _scenarios(rows)
    configurations = _configurations(rows)
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.6))
    width = 0.8 / max(1, len(configurations))
    for k, (strategy, solver) in enumerate(configurations):
        xs = [i + (k - (len(configurations) - 1) / 2) * width for i in range(len(scenarios))]
        pick = [next((r for r in rows if r['scenario'] == s and r['strategy'] == strategy
                      and (r.get('solver') or 'sqp') == solver), None) for s in scenarios]

        def value(row: dict[str, Any] | None, name: str) -> float:
            return float(row[name]) if row is not None else math.nan

        color = COLORS.get(strategy)
        label = _label(strategy, solver)
        hatch = None if solver == 'sqp' else '//'

        isolated = [value(r, 'median_isolated') for r in pick]
        flat = [value(r, 'median_flat') for r in pick]
        axes[0].bar(xs, isolated, width, color=color, hatch=hatch, label=f'{label}, isolated')
        axes[0].bar(xs, flat, width, bottom=isolated, color=color, alpha=0.45, hatch=hatch,
                    label=f'{label}, flat valley')
        axes[1].bar(xs, [value(r, 'median_pairwise_distance') for r in pick], width,
                    color=color, hatch=hatch, label=label)
        axes[2].bar(xs, [value(r, 'median_nominal_distance') for r in pick], width,
                    color=color, hatch=hatch, label=label)
    titles = ('distinct certified minima per run', 'mean pairwise distance, rad',
              'mean distance to nominal, rad')
    for ax, title in zip(axes, titles):
        ax.set_xticks(range(len(scenarios)))
        ax.set_xticklabels(scenarios)
        ax.set_title(title)
        ax.grid(True, axis='y', alpha=0.3)
    axes[0].legend(fontsize=6, loc='upper center', bbox_to_anchor=(0.5, -0.12), ncol=2)
    axes[1].legend(fontsize=6, loc='upper center', bbox_to_anchor=(0.5, -0.12), ncol=2)
    fig.suptitle(f'medians over the runs at {fixed_budget:g} s (pale: minima on flat valleys)')
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def speed(speed_summary: Sequence[dict[str, Any]], path: Path) -> Path:
    """Rates with one and two workers, per strategy."""
    strategies = _strategies(speed_summary)
    workers = sorted({int(r['workers']) for r in speed_summary})
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    width = 0.8 / max(1, len(workers))
    for k, n in enumerate(workers):
        xs = [i + (k - (len(workers) - 1) / 2) * width for i in range(len(strategies))]
        for ax, name in zip(axes, ('solves_per_s', 'distinct_per_s')):
            values = [next((float(r[name]) for r in speed_summary
                            if r['strategy'] == s and int(r['workers']) == n), math.nan)
                      for s in strategies]
            ax.bar(xs, values, width, label=f'{n} worker{"s" if n > 1 else ""}',
                   alpha=1.0 if n == 1 else 0.6)
    for ax, title in zip(axes, ('local solves / s', 'distinct feasible minima / s')):
        ax.set_xticks(range(len(strategies)))
        ax.set_xticklabels([LABELS.get(s, s) for s in strategies])
        ax.set_title(title)
        ax.grid(True, axis='y', alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def write_all(summary: Sequence[dict[str, Any]], speed_summary: Sequence[dict[str, Any]],
              out: Path, fixed_budget: float | None) -> list[Path]:
    """Every plot that the data allow; returns the files written."""
    written = [cost_success(summary, s, out / f'cost_success_{s}.png')
               for s in _scenarios(summary)]
    if summary and fixed_budget is not None:
        written.append(diversity(summary, fixed_budget, out / 'diversity.png'))
    if speed_summary:
        written.append(speed(speed_summary, out / 'speed.png'))
    return written
