"""The node's parameters: one table, their descriptors, and the check of a change.

The search's options come from :mod:`mpm_ros.core.options` (one table for the CLI and the
node); the node adds its own (:data:`NODE_OPTIONS`). A parameter change is checked here as a
whole against the values in force (:func:`checked_values`): finite numbers, bounded strings,
known choices, a non-empty ``world_frame``, options the core accepts. Whether the robot it
names loads is the robot loader's question (:mod:`mpm_ros.ros.robot_loads`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
import math
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.parameter import Parameter

from mpm_ros.core.errors import ConfigError
from mpm_ros.core.options import OPTIONS, Option, from_parameters, problem_settings, run_config
from mpm_ros.ros.conversions import MAX_MARKER_POSTURES, POSTURE_MARKER_SPACING_M

MAX_STRING_PARAMETER = 4096

# The node's own parameters; those of the search come from mpm_ros.core.options.
NODE_OPTIONS: tuple[Option, ...] = (
    Option('use_robot_description', None, bool, False,
           'take the URDF from the robot_description topic instead of urdf_path (set at '
           'start-up only)'),
    Option('world_frame', None, str, 'world',
           'frame of the obstacles and of the published poses; markers in any other non-empty '
           'frame are refused'),
    Option('marker_spacing', None, float, POSTURE_MARKER_SPACING_M,
           'distance along world y between the ghost robots of ~/posture_markers (0 overlays '
           'them at their own poses)', unit='m', low=0.0, high=20.0),
    Option('marker_postures', None, int, MAX_MARKER_POSTURES,
           'ghost robots drawn on ~/posture_markers, the cheapest first (0: only the status '
           'line)', low=0, high=100),
)
PARAMETERS: dict[str, Option] = {o.name: o for o in NODE_OPTIONS[:1] + OPTIONS + NODE_OPTIONS[1:]
                                 if o.node}
READ_ONLY = ('use_robot_description',)
# The parameters that name the robot: a change loads it (mpm_ros.ros.robot_loads).
ROBOT_PARAMETERS = ('robot_config', 'urdf_path')


def defaults() -> dict[str, Any]:
    """Every parameter's value before any override, by name."""
    return {name: option.parameter_default for name, option in PARAMETERS.items()}


def descriptor(option: Option) -> ParameterDescriptor:
    """The ParameterDescriptor of ``option``: its description, choices, range, read-only."""
    constraints = f'one of: {", ".join(option.choices)}' if option.choices else ''
    described = ParameterDescriptor(name=option.name,
                                    description=option.parameter_description(),
                                    additional_constraints=constraints,
                                    read_only=option.name in READ_ONLY)
    if option.low is not None and option.high is not None:
        if isinstance(option.parameter_default, float):
            described.floating_point_range = [FloatingPointRange(
                from_value=float(option.low), to_value=float(option.high), step=0.0)]
        else:
            described.integer_range = [IntegerRange(
                from_value=int(option.low), to_value=int(option.high), step=1)]
    return described


def checked_values(current: Mapping[str, Any],
                   parameters: Sequence[Parameter]) -> dict[str, Any]:
    """The values in force once ``parameters`` are set on ``current``, checked as a whole.

    Parameters the node does not own (``qos_overrides.*`` and others rclpy declares) are
    passed over.

    Raises:
        ConfigError: a value the node refuses (the reason names the parameter).

    """
    merged = dict(current)
    for parameter in parameters:
        option = PARAMETERS.get(parameter.name)
        if option is None:
            continue
        value = parameter.value
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f'{parameter.name} must be finite, got {value}')
        if isinstance(value, str) and len(value) > MAX_STRING_PARAMETER:
            raise ConfigError(f'{parameter.name} longer than {MAX_STRING_PARAMETER} characters')
        if option.choices and value not in option.choices:
            raise ConfigError(f'unknown {parameter.name} {value!r}; valid: '
                              f'{", ".join(option.choices)}')
        merged[parameter.name] = value
    if not merged['world_frame']:
        raise ConfigError('world_frame must not be empty')
    run_config(from_parameters(merged))
    problem_settings(from_parameters(merged))
    return merged


def robot_changed(before: Mapping[str, Any], after: Mapping[str, Any]) -> bool:
    """Whether ``after`` names another robot than ``before``."""
    return any(after[name] != before[name] for name in ROBOT_PARAMETERS)
