"""``mpm-suggest``: run a strategy on a robot from the command line and print the postures.

With no arguments it runs Max-σ-Min on the default robot (our WAREC-1, biped stance, arms down)
for a few seconds.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
import json
import logging
import math
from pathlib import Path
import sys
import time
from typing import TextIO

from mpm_ros.core.errors import MpmError
from mpm_ros.core.minima import Minimum
from mpm_ros.core.obstacles import parse_obstacle
from mpm_ros.core.options import OPTIONS, Option, from_parameters, problem_settings, run_config
from mpm_ros.core.problem import PostureProblem, PostureSpec
from mpm_ros.core.report import run_document
from mpm_ros.core.search import RunResult, Search
from mpm_ros.core.selection import SelectionRule, Suggestion, select_minima
from mpm_ros.core.strategies import LocalSolve
from mpm_ros.tools.entry import exit_with


def _finite_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f'{text!r} is not a number') from exc
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f'{text!r} is not finite')
    return value


def add_option(parser: argparse.ArgumentParser, option: Option) -> None:
    """Add one option of :data:`mpm_ros.core.options.OPTIONS` to ``parser``."""
    assert option.flag is not None
    default = option.command_line_default
    if option.kind is bool:
        # A switch that turns a default-on check off: --no-<name>.
        parser.add_argument(option.flag, dest=option.name, default=default,
                            action='store_false' if default else 'store_true',
                            help=('do not ' if default else '') + option.cli_help())
        return
    kind = _finite_float if option.kind is float else option.kind
    metavar = None if option.choices else option.flag.lstrip('-').replace('-', '_').upper()
    parser.add_argument(option.flag, dest=option.name, type=kind, default=default,
                        choices=option.choices or None, metavar=metavar, help=option.cli_help())


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Defaults in the help, except the True of a --no-... switch (it reads as on)."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        if action.nargs == 0 and action.default is True:
            return action.help
        return super()._get_help_string(action)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (shared with the docs)."""
    parser = argparse.ArgumentParser(
        prog='mpm-suggest', description=__doc__,
        formatter_class=_HelpFormatter)
    for option in OPTIONS:
        if option.flag is not None:
            add_option(parser, option)
    parser.add_argument('--obstacle', action='append', default=[],
                        metavar='SHAPE:x,y,z,DIMS',
                        help='box:x,y,z,sx,sy,sz | sphere:x,y,z,r | cylinder:x,y,z,r,length '
                             '(world frame, metres); repeatable')
    parser.add_argument('--json', metavar='OUT', default=None, help='write the result as JSON')
    parser.add_argument('--png', metavar='OUT', default=None,
                        help='render the postures found to a PNG gallery')
    parser.add_argument('--top', type=int, default=10, help='table rows printed')
    parser.add_argument('--quiet', action='store_true', help='no progress line')
    return parser


class _Progress:
    """A live progress line on a terminal; silent otherwise."""

    def __init__(self, stream: TextIO, budget_s: float, enabled: bool) -> None:
        self.stream = stream
        self.budget_s = budget_s
        self.enabled = enabled and stream.isatty()
        self.start = time.monotonic()
        self.last = 0.0

    def __call__(self, solve: LocalSolve, minima: tuple[Minimum, ...], is_new: bool) -> None:
        now = time.monotonic()
        if not self.enabled or now - self.last < 0.1:
            return
        self.last = now
        best = f'{minima[0].cost:.1f}' if minima else '-'
        left = max(0.0, self.budget_s - (now - self.start))
        self.stream.write(f'\r  {len(minima)} postures, best cost {best} (N·m)², '
                          f'{left:4.1f} s left ')
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self.stream.write('\r' + ' ' * 60 + '\r')
            self.stream.flush()


def suggest(args: argparse.Namespace, problem: PostureProblem,
            result: RunResult) -> tuple[Suggestion, ...]:
    """The run's suggestions under ``--suggestions`` and ``--suggestion-cost-factor``."""
    rule = SelectionRule.for_nominal(problem.cost(result.nominal_x), k=args.suggestions,
                                     cost_factor=args.suggestion_cost_factor)
    return select_minima(result.minima, rule)


def result_json(args: argparse.Namespace, problem: PostureProblem, result: RunResult,
                suggestions: Sequence[Suggestion] = ()) -> dict[str, object]:
    """The documented JSON document of a run (README; the run part from the core)."""
    return dict({
        'robot': problem.robot.config.name,
        'urdf': str(problem.robot.config.urdf_path),
        'config': str(args.robot_config),
        'budget_s': args.time_budget,
        'local_solver': args.local_solver,
    }, **run_document(problem, result), suggestions=[
        {'rank': s.index + 1, 'cell_size': s.cell_size,
         'nearest_rad': s.nearest if math.isfinite(s.nearest) else None}
        for s in suggestions])


def format_table(problem: PostureProblem, result: RunResult, top: int,
                 suggestions: Sequence[Suggestion] = ()) -> str:
    """The printed table and summary line; suggested rows are marked with an asterisk."""
    nominal_cost = problem.cost(result.nominal_x)
    suggested = {s.index for s in suggestions}
    lines = [f'{"rank":>5} {"cost (N·m)²":>12} {"max |τ| N·m":>11} {"min dist mm":>11} '
             f'{"COM margin mm":>13} {"KKT":>7} {"hits":>4}  valley']
    for rank, minimum in enumerate(result.minima[:top], start=1):
        posture = problem.posture(minimum.x)
        mark = '*' if rank - 1 in suggested else ' '
        lines.append(
            f'{mark}{rank:>4} {posture.cost:>12.1f} {posture.max_torque:>11.1f} '
            f'{posture.min_distance * 1000:>11.1f} {posture.com_margin * 1000:>13.1f} '
            f'{minimum.kkt_residual:>7.1e} {minimum.hits:>4}  '
            f'{"isolated" if minimum.isolated else "flat"}'
            f'{"  " + posture.effort_warning if posture.effort_warning else ""}')
    if len(result.minima) > top:
        lines.append(f'  ... {len(result.minima) - top} more (use --top or --json)')
    if suggestions:
        lines.append(f'  * suggested: {", ".join(str(s.index + 1) for s in suggestions)} '
                     f'(cheap and far apart in joint space, --suggestions)')
    s = result.stats
    first = f'{s.time_to_first_s:.3f} s' if s.time_to_first_s is not None else 'none'
    best = f'{result.minima[0].cost:.1f}' if result.minima else 'n/a'
    maximization = f', maximization {s.maximization_s:.3f} s' if s.maximization_s else ''
    lines.append(
        f'{result.strategy}: {s.distinct} distinct certified minima ({s.isolated} isolated) '
        f'from {s.local_solves} local solves ({s.certified} certified, {s.stalled} stalled) '
        f'in {s.elapsed_s:.2f} s ({s.distinct / max(s.elapsed_s, 1e-9):.1f}/s, {s.workers} '
        f'worker(s)); best cost {best} vs nominal {nominal_cost:.1f} (N·m)²; first certified at '
        f'{first}{maximization}; stopped by {result.stop_reason}; seed {result.seed}')
    return '\n'.join(lines)


def run(argv: Sequence[str] | None = None) -> int:
    """Parse, run, print; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format='mpm-suggest: warning: %(message)s')
    if args.png:
        try:
            from mpm_ros.viz import render_result
        except ImportError as exc:
            print(f"mpm-suggest: error: --png needs matplotlib: pip install 'mpm_ros[viz]' "
                  f'({exc})', file=sys.stderr)
            return 2
    try:
        obstacles = tuple(parse_obstacle(text, name=f'{text.partition(":")[0]}{i}')
                          for i, text in enumerate(args.obstacle))
        values = from_parameters(vars(args))  # --seed -1, --workers 0, ...: as on the node
        settings = problem_settings(values)
        config = run_config(values)
        # Refused before the run, not after it.
        SelectionRule(k=args.suggestions, cost_factor=args.suggestion_cost_factor)
        # Absolute, not resolved: a refusal names the file as given (and where a link leads).
        spec = PostureSpec(config_path=str(Path(args.robot_config).absolute()),
                           urdf_path=str(Path(args.urdf_path).absolute()) if args.urdf_path
                           else None,
                           obstacles=obstacles, settings=settings)
        search = Search()
        try:
            problem, _ = search.problem(spec)
            progress = _Progress(sys.stderr, args.time_budget, enabled=not args.quiet)
            result = search.run(spec, config, on_solve=progress)
            progress.close()
        finally:
            search.close()
        suggestions = suggest(args, problem, result)
        print(format_table(problem, result, args.top, suggestions))
        if result.stop_reason == 'failed':
            logging.warning(next((w for w in result.warnings if w.startswith('stopped:')),
                                 'every start failed'))
        if args.json:
            Path(args.json).write_text(json.dumps(
                result_json(args, problem, result, suggestions), indent=1))
        if args.png:
            render_result(problem, result, args.png)
    except MpmError as exc:
        print(f'mpm-suggest: error: {exc}', file=sys.stderr)
        return 2
    except OSError as exc:
        print(f'mpm-suggest: error: {exc}', file=sys.stderr)
        return 2
    return 0 if result.minima else 1


def main(argv: Sequence[str] | None = None) -> None:
    """Console-script entry point."""
    exit_with(run, argv)


if __name__ == '__main__':
    main()
