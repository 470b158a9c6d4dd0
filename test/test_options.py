"""One table of options: the CLI and the node take their defaults and mapping from the core."""

import math
from pathlib import Path
import re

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


def test_node_defaults_are_the_cores():
    values = from_parameters({name: option.parameter_default
                              for name, option in PARAMETERS.items()})
    assert problem_settings(values) == ProblemSettings()
    assert run_config(values) == RunConfig()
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


def test_the_node_docs_list_every_parameter_with_its_default():
    text = (Path(__file__).parents[1] / 'docs' / 'ros_node.md').read_text()
    table = text.split('## Parameters', 1)[1].split('\n## ', 1)[0]
    rows = [[cell.strip() for cell in line.strip('|').split('|')]
            for line in table.splitlines() if line.startswith('| `')]
    names_and_default = [(re.findall(r'`(\w+)`', row[0]), row[1]) for row in rows]
    assert {n for names, _ in names_and_default for n in names} == set(PARAMETERS)
    for names, shown in names_and_default:
        defaults = [PARAMETERS[name].parameter_default for name in names]
        # A row may list several parameters with their defaults in order ('0.01, 0.02 m').
        values = shown.replace(',', ' ').split()[:len(names)] if len(names) > 1 else \
            [shown.split()[0]]
        for name, default, value in zip(names, defaults, values):
            if isinstance(default, bool):
                assert value == str(default).lower(), name
            elif isinstance(default, (int, float)):
                assert float(value) == default, name
            elif default:  # a path or name; '' is shown as a description
                assert value == default or name == 'robot_config', name
