"""mpm_ros: Max-sigma-Min posture suggestions for legged robots.

The layers, each a subpackage: :mod:`mpm_ros.core` (the engine, a plain Python library that
imports no rclpy), :mod:`mpm_ros.ros` (the ROS 2 node and its message conversions),
:mod:`mpm_ros.viz` (pictures, the ``[viz]`` extra) and :mod:`mpm_ros.tools` (the command-line
tools). The names below are the core's public API::

    from mpm_ros import PostureSpec, RunConfig, Search
"""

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
