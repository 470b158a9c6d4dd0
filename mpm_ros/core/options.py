"""The user-facing options of a posture search, in one table for the CLI and the ROS node.

Each :class:`Option` has one name (the node's parameter; the CLI's dest), its CLI flag, its
default taken from ``RunConfig()`` / ``ProblemSettings()``, a description and unit, its choices
or the range the node declares. ``mpm-suggest`` builds its argparse options from
:data:`OPTIONS`, the ``posture_suggester`` node its ParameterDescriptors, and both turn the
values into a run with :func:`run_config` and :func:`problem_settings` (None: unset).

ROS parameters cannot be None: where the core's default is None the node declares the option's
``unset`` value instead (0 postures, 0°, seed −1, ...), read back as None by
:meth:`Option.from_parameter`. One default differs between the interfaces, written out here
rather than retyped: the CLI's worker count (``cli_default``; a terminal run has the machine to
itself, the node shares it). The CLI checks values through the core's settings (which give the
reason), not through the node's ranges, which are narrower where a ROS parameter needs a bound.
Both read the ``unset`` values the same way (:func:`from_parameters`): ``--seed -1`` is a fresh
seed per run and ``--workers 0`` every core, as on the node.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
import math
from typing import Any

from mpm_ros.core.problem import ProblemSettings
from mpm_ros.core.robot import default_config_path
from mpm_ros.core.search import EXPLORE_MODES, MAX_BUDGET_S, RunConfig
from mpm_ros.core.selection import DEFAULT_COST_FACTOR, DEFAULT_SUGGESTIONS, MAX_SUGGESTIONS
from mpm_ros.core.strategies import LOCAL_SOLVERS, STRATEGIES
from mpm_ros.core.terms.static_torque import COST_MODES
from mpm_ros.core.workers import WORKERS_PER_CORE, max_workers

_NOT_GIVEN = object()
# The node's bounds where ROS parameters need one: budget (s). Its worker range is the core's
# rule for this machine (:func:`~mpm_ros.core.workers.max_workers`).
MIN_NODE_BUDGET_S = 0.1
MAX_NODE_BUDGET_S = min(600.0, MAX_BUDGET_S)


@dataclass(frozen=True)
class Option:
    """One option of a run (module docstring).

    Attributes:
        name: parameter name of the node and dest of the CLI.
        flag: the CLI flag; None for an option the CLI does not have.
        kind: str, int, float or bool.
        default: the core's default (None: unset).
        description: what it does, a sentence fragment without the unit.
        unit: 's', 'm', 'deg' or ''.
        choices: the valid values of a string option.
        low, high: the range the node declares for a number.
        unset: the parameter value that stands for None (ROS parameters have no None).
        unset_means: what an unset option does.
        node: the node declares it as a parameter.
        cli_default: the CLI's own default, when it differs from the core's.

    """

    name: str
    flag: str | None
    kind: type
    default: Any
    description: str
    unit: str = ''
    choices: tuple[str, ...] = ()
    low: float | None = None
    high: float | None = None
    unset: Any = None
    unset_means: str = ''
    node: bool = True
    cli_default: Any = _NOT_GIVEN

    @property
    def parameter_default(self) -> Any:
        """The default the node declares (never None)."""
        return self.unset if self.default is None else self.default

    @property
    def command_line_default(self) -> Any:
        """The default of the CLI (None: unset)."""
        return self.default if self.cli_default is _NOT_GIVEN else self.cli_default

    def cli_help(self) -> str:
        """The CLI's help: description, unit, and what the unset default does."""
        text = f'{self.description}, {_UNIT_WORDS[self.unit]}' if self.unit else \
            self.description
        if self.command_line_default is None and self.unset_means:
            text += f'; default: {self.unset_means}'
        return text.replace('%', '%%')  # argparse formats help strings with %

    def parameter_description(self) -> str:
        """The node's description: a sentence with the unit and what ``unset`` does."""
        text = self.description[0].upper() + self.description[1:]
        if self.unit:
            text += f', {_NODE_UNITS.get(self.unit, self.unit)}'
        if self.unset is not None and self.unset_means:
            shown = 'empty' if self.unset == '' else \
                f'{self.unset:g}' if isinstance(self.unset, float) else str(self.unset)
            text += f'; {shown}: {self.unset_means}'
        return text + '.'

    def from_parameter(self, value: Any) -> Any:
        """A parameter value as an option value: the ``unset`` value becomes None."""
        return None if self.unset is not None and value == self.unset else value


_UNIT_WORDS = {'s': 'seconds', 'm': 'metres', 'deg': 'degrees'}
_NODE_UNITS = {'deg': 'degrees'}
_RUN = RunConfig()
_PROBLEM = ProblemSettings()

OPTIONS: tuple[Option, ...] = (
    Option('robot_config', '--config', str, str(default_config_path()),
           'robot config (TOML: feet, soles, nominal posture, skipped collision pairs) beside '
           'its URDF; default: the shipped WAREC-1'),
    Option('urdf_path', '--urdf', str, None, "URDF file overriding the config's", unset='',
           unset_means="the config's"),
    Option('strategy', '--strategy', str, _RUN.strategy, 'search strategy', choices=STRATEGIES),
    Option('time_budget', '--budget', float, _RUN.budget_s,
           'wall-clock budget of a search, maximization included (on the node: of each '
           '~/suggest_postures request)',
           unit='s', low=MIN_NODE_BUDGET_S, high=MAX_NODE_BUDGET_S),
    Option('max_postures', '--max-postures', int, _RUN.max_postures,
           'stop after this many distinct feasible postures', unset=0, unset_means='no cap',
           low=0, high=10000),
    Option('max_solves', '--max-solves', int, _RUN.max_solves,
           'stop after this many local solves (reproducible with --seed)', node=False),
    Option('sigma_deg', '--sigma-deg', float, None, 'perturbation standard deviation', unit='deg',
           unset=0.0, low=0.0, high=90.0,
           unset_means='the strategy default (5 for mpm, 20 for nominal; auto: each arm its own)'),
    Option('seed', '--seed', int, _RUN.seed, 'seed of the start sequence', unset=-1,
           unset_means='a fresh one per run', low=-1, high=2 ** 31 - 1),
    # A terminal run has the machine to itself; the node shares it.
    Option('workers', '--workers', int, _RUN.workers,
           f'processes solving, the caller included; at most {WORKERS_PER_CORE} per core '
           f'({max_workers()} here)', unset=0, unset_means='every core', low=0,
           high=max_workers(), cli_default=None),
    Option('cost', '--cost', str, _PROBLEM.cost,
           'cost mode; contact: torques with feet wrenches the soles can hold (pushing, centre '
           'of pressure inside, within friction); unconstrained-wrench: least-squares wrenches '
           'under the equilibrium only; gravity: generalized gravity only', choices=COST_MODES),
    Option('nominal_weight', '--nominal-weight', float, _PROBLEM.nominal_weight,
           'weight w of the closeness term w Σ (q_i − q_nom,i)², (N·m)² per rad² (0: off)',
           low=0.0, high=1e9),
    Option('max_deviation_deg', '--max-deviation-deg', float, _PROBLEM.max_deviation_deg,
           'largest change of any joint from its nominal angle', unit='deg', unset=0.0,
           unset_means='the joint limits only', low=0.0, high=360.0),
    Option('local_solver', '--local-solver', str, _RUN.local_solver,
           "local solver; sqp: the project's (certified stopping test); slsqp: scipy's SLSQP, "
           'the reference', choices=LOCAL_SOLVERS),
    Option('collision_margin', '--collision-margin', float, _PROBLEM.collision_margin,
           'distance kept from obstacles and between links', unit='m', low=0.0, high=0.5),
    Option('com_margin', '--com-margin', float, _PROBLEM.com_margin,
           'distance the COM projection keeps inside the support polygon', unit='m', low=0.0,
           high=0.5),
    Option('self_collision', '--no-self-collision', bool, _PROBLEM.self_collision,
           'check robot-robot collision pairs'),
    Option('explore_mode', None, str, _RUN.explore_mode,
           'what a centre set on ~/explore_from does (more like this); local: its '
           'neighbours whatever the strategy (starts around it, the centre itself left out, the '
           'nearest others within the cost band of it suggested); strategy: the strategy run '
           'from it', choices=EXPLORE_MODES),
    Option('suggestions', '--suggestions', int, DEFAULT_SUGGESTIONS,
           'postures suggested among those found: the cheapest, then the farthest apart in '
           'joint space', low=1, high=MAX_SUGGESTIONS),
    Option('suggestion_cost_factor', '--suggestion-cost-factor', float, DEFAULT_COST_FACTOR,
           'postures costing more than this times the best (plus 5 % of the nominal cost) '
           'are never suggested', low=1.0, high=100.0),
)
BY_NAME: dict[str, Option] = {o.name: o for o in OPTIONS}


def from_parameters(values: Mapping[str, Any]) -> dict[str, Any]:
    """Node parameter values (by name) as option values: ``unset`` values become None."""
    return {name: BY_NAME[name].from_parameter(value) if name in BY_NAME else value
            for name, value in values.items()}


def run_config(values: Mapping[str, Any]) -> RunConfig:
    """The run of option values by name (None: unset); ConfigError when out of range."""
    sigma_deg = values.get('sigma_deg')
    return RunConfig(
        strategy=values['strategy'], budget_s=float(values['time_budget']),
        max_postures=values.get('max_postures'),
        sigma=math.radians(sigma_deg) if sigma_deg is not None else None,
        seed=values.get('seed'), workers=values.get('workers'),
        max_solves=values.get('max_solves'),
        local_solver=values.get('local_solver') or _RUN.local_solver,
        explore_mode=values.get('explore_mode') or _RUN.explore_mode)


def problem_settings(values: Mapping[str, Any]) -> ProblemSettings:
    """The problem settings of option values by name; ConfigError when out of range."""
    return ProblemSettings(cost=values['cost'], collision_margin=values['collision_margin'],
                           com_margin=values['com_margin'],
                           self_collision=values['self_collision'],
                           nominal_weight=values.get('nominal_weight') or 0.0,
                           max_deviation_deg=values.get('max_deviation_deg'))


__all__ = ['BY_NAME', 'OPTIONS', 'Option', 'from_parameters', 'problem_settings', 'run_config']
