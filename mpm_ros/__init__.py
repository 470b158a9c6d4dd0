"""mpm_ros: Max-sigma-Min posture suggestions for legged robots.

The layers, each a subpackage: :mod:`mpm_ros.core` (the engine, a plain Python library that
imports no rclpy), :mod:`mpm_ros.ros` (the ROS 2 node and its message conversions),
:mod:`mpm_ros.viz` (pictures, the ``[viz]`` extra) and :mod:`mpm_ros.tools` (the command-line
tools). The names below are the core's public API::

    from mpm_ros import PostureSpec, RunConfig, Search

They are imported on first use (:func:`__getattr__`): a program run as ``python -m
mpm_ros.ros.node`` imports this package first, and the node re-executes itself (with SIGINT
blocked, :mod:`mpm_ros.ros.sigint`) before it imports the engine, so the engine's imports
(scipy among them, about a second of CPU) are paid once, not twice.
"""

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from mpm_ros.core import (
        STRATEGIES,
        Certificate,
        ConfigError,
        FunctionSpec,
        InfeasibleNominalError,
        InvalidInputError,
        Kinematics,
        LocalSolve,
        Minimum,
        MpmError,
        Neighbourhood,
        Obstacle,
        Posture,
        PostureProblem,
        PostureSpec,
        ProblemSettings,
        RobotModel,
        RobotModelError,
        RunConfig,
        RunResult,
        RunStats,
        Search,
        SelectionRule,
        SlsqpSettings,
        SlsqpSolver,
        SqpResult,
        SqpSettings,
        SqpSolver,
        Suggestion,
        certify,
        default_config_path,
        load_robot_config,
        parse_obstacle,
        run_search,
        select_minima,
        select_suggestions,
    )

__version__ = '0.1.0'

__all__ = [
    'STRATEGIES', 'Certificate', 'ConfigError', 'FunctionSpec', 'InfeasibleNominalError',
    'InvalidInputError', 'Kinematics', 'LocalSolve', 'Minimum', 'MpmError', 'Neighbourhood',
    'Obstacle', 'Posture',
    'PostureProblem', 'PostureSpec', 'ProblemSettings', 'RobotModel', 'RobotModelError',
    'RunConfig', 'RunResult', 'RunStats', 'Search', 'SelectionRule', 'SlsqpSettings',
    'SlsqpSolver', 'SqpResult', 'SqpSettings', 'SqpSolver', 'Suggestion', '__version__', 'certify',
    'default_config_path', 'load_robot_config', 'parse_obstacle', 'run_search', 'select_minima',
    'select_suggestions',
]


def __getattr__(name: str) -> Any:
    """The core's public name ``name``, imported on first use."""
    if name in __all__ and name != '__version__':
        import mpm_ros.core

        return getattr(mpm_ros.core, name)
    raise AttributeError(f'module {__name__!r} has no attribute {name!r}')


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
