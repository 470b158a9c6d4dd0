"""The pieces the node wires, without a node: its parameters' checks and its robot loads."""

import pytest
from rclpy.parameter import Parameter

from mpm_ros.core.errors import CancelledError, ConfigError, MpmError
from mpm_ros.core.robot import default_config_path
from mpm_ros.ros.parameters import (
    MAX_STRING_PARAMETER,
    PARAMETERS,
    READ_ONLY,
    checked_values,
    defaults,
    descriptor,
    robot_changed,
)
from mpm_ros.ros.robot_loads import RobotLoads


def test_a_change_is_checked_as_a_whole_against_the_values_in_force():
    current = defaults()
    merged = checked_values(current, [Parameter('time_budget', value=3.0),
                                      Parameter('strategy', value='nominal'),
                                      Parameter('qos_overrides./obstacles.depth', value=5)])
    assert merged['time_budget'] == 3.0 and merged['strategy'] == 'nominal'
    assert 'qos_overrides./obstacles.depth' not in merged  # not the node's: passed over
    assert current == defaults()  # the values in force are not changed
    refusals = {
        'time_budget must be finite, got nan': [Parameter('time_budget', value=float('nan'))],
        f'world_frame longer than {MAX_STRING_PARAMETER} characters':
            [Parameter('world_frame', value='w' * (MAX_STRING_PARAMETER + 1))],
        'world_frame must not be empty': [Parameter('world_frame', value='')],
    }
    for reason, parameters in refusals.items():
        with pytest.raises(ConfigError) as refused:
            checked_values(current, parameters)
        assert str(refused.value) == reason
    with pytest.raises(ConfigError, match=r"unknown strategy 'best'; valid: .*mpm"):
        checked_values(current, [Parameter('strategy', value='best')])
    # What the core refuses of the values together (here: a run without any budget).
    with pytest.raises(MpmError):
        checked_values(current, [Parameter('time_budget', value=-1.0)])


def test_descriptors_carry_ranges_choices_and_read_only():
    budget = descriptor(PARAMETERS['time_budget'])
    assert budget.floating_point_range and not budget.integer_range
    assert budget.floating_point_range[0].to_value == PARAMETERS['time_budget'].high
    markers = descriptor(PARAMETERS['marker_postures'])
    assert markers.integer_range[0].from_value == 0 and not markers.floating_point_range
    strategy = descriptor(PARAMETERS['strategy'])
    assert strategy.additional_constraints.startswith('one of: ') and 'mpm' in \
        strategy.additional_constraints
    assert [name for name in PARAMETERS if descriptor(PARAMETERS[name]).read_only] == \
        list(READ_ONLY)


def test_only_the_robot_parameters_make_another_robot():
    values = defaults()
    assert not robot_changed(values, dict(values, time_budget=1.0, world_frame='map'))
    assert robot_changed(values, dict(values, urdf_path='/elsewhere.urdf'))
    assert robot_changed(values, dict(values, robot_config='other.toml'))


def test_a_robot_load_is_checked_in_a_child_and_refused_after_close():
    logged: list[str] = []
    loads = RobotLoads(logged.append)
    values = defaults()
    robot = loads.load(values)
    assert robot.config.name == 'WAREC-1' and len(logged) == 1
    assert 'robot checked in a child process' in logged[0] and loads.loading() is None
    # Parameters that name the same robot keep it, without a load.
    assert loads.after_change(values, dict(values, time_budget=1.0), None, robot) is robot
    assert len(logged) == 1
    # With use_robot_description the robot waits for a description: the config is checked.
    described = dict(values, use_robot_description=True)
    changed = dict(described, robot_config=str(default_config_path()), urdf_path='x.urdf')
    assert loads.after_change(described, changed, None, robot) is robot
    with pytest.raises(MpmError):
        loads.after_change(described, dict(described, robot_config='/no/such.toml'), None,
                           robot)
    assert not loads.cancel()  # nothing is loading

    # (A cancel stopping a load in the child: test_node.py, through ~/cancel.)
    loads.close()
    with pytest.raises(CancelledError, match='shutting down'):
        loads.load(values)
    assert loads.loading() is None
