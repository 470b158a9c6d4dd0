"""One table of options: the CLI and the node take their defaults and mapping from the core."""

import math

from mpm_ros.core.options import BY_NAME, OPTIONS, from_parameters, problem_settings, run_config
from mpm_ros.core.problem import ProblemSettings
from mpm_ros.core.search import RunConfig
from mpm_ros.ros.node import PARAMETERS
from mpm_ros.tools.cli import build_parser


def test_cli_defaults_are_the_cores_but_for_the_worker_count():
    values = vars(build_parser().parse_args([]))
    assert problem_settings(values) == ProblemSettings()
    assert run_config(values) == RunConfig(workers=None)  # a terminal run: every core
    assert {o.name for o in OPTIONS if o.flag} <= set(values)


def test_node_defaults_are_the_cores_but_for_the_budget():
    values = from_parameters({name: option.parameter_default
                              for name, option in PARAMETERS.items()})
    assert problem_settings(values) == ProblemSettings()
    assert run_config(values) == RunConfig(budget_s=2.0)  # a service call: shorter
    assert all(option.parameter_default is not None for option in PARAMETERS.values())
    assert 'max_solves' not in PARAMETERS and 'world_frame' in PARAMETERS


def test_unset_parameter_values_mean_none():
    values = from_parameters({'seed': -1, 'sigma_deg': 0.0, 'max_postures': 0, 'workers': 0,
                              'urdf_path': '', 'world_frame': 'map'})
    assert values == {'seed': None, 'sigma_deg': None, 'max_postures': None, 'workers': None,
                      'urdf_path': None, 'world_frame': 'map'}
    assert from_parameters({'seed': 7, 'sigma_deg': 20.0})['seed'] == 7
    config = run_config(dict(values, strategy='nominal', time_budget=1.0, sigma_deg=20.0))
    assert config.sigma == math.radians(20.0) and config.seed is None
    assert BY_NAME['time_budget'].unit == 's'
    assert BY_NAME['cost'].choices == ('contact', 'unconstrained-wrench', 'gravity')
