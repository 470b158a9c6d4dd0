"""The posture engine as a plain Python library: it imports no rclpy, matplotlib or dask.

Nothing here imports :mod:`mpm_ros.ros`, :mod:`mpm_ros.viz` or :mod:`mpm_ros.tools`. The layers
inside: ``errors`` and ``types``; the robot (``robot``, ``obstacles``, ``kinematics``,
``shapes``); the problem (``terms/`` stacked by ``problem``, its reports in ``posture``;
``generic`` for any function); the local solver (``sqp``); the search (``strategies``,
``allocator``, ``minima``, ``search``, ``workers``); and ``options``, the user-facing options of
the CLI and the node.
"""

from mpm_ros.core.certificate import Certificate, certify
from mpm_ros.core.errors import (
    ConfigError,
    InfeasibleNominalError,
    InvalidInputError,
    MpmError,
    RobotModelError,
)
from mpm_ros.core.generic import FunctionSpec
from mpm_ros.core.kinematics import Kinematics
from mpm_ros.core.minima import Minimum
from mpm_ros.core.obstacles import Obstacle, parse_obstacle
from mpm_ros.core.posture import Posture
from mpm_ros.core.problem import PostureProblem, PostureSpec, ProblemSettings
from mpm_ros.core.robot import RobotModel, default_config_path, load_robot_config
from mpm_ros.core.search import RunConfig, RunResult, RunStats, Search, run_search
from mpm_ros.core.selection import (
    Neighbourhood,
    SelectionRule,
    Suggestion,
    select_minima,
    select_suggestions,
)
from mpm_ros.core.slsqp import SlsqpSettings, SlsqpSolver
from mpm_ros.core.sqp import SqpResult, SqpSettings, SqpSolver
from mpm_ros.core.strategies import STRATEGIES, LocalSolve

__all__ = [
    'STRATEGIES', 'Certificate', 'ConfigError', 'FunctionSpec', 'InfeasibleNominalError',
    'InvalidInputError', 'Kinematics', 'LocalSolve', 'Minimum', 'MpmError', 'Neighbourhood',
    'Obstacle', 'Posture',
    'PostureProblem', 'PostureSpec', 'ProblemSettings', 'RobotModel', 'RobotModelError',
    'RunConfig', 'RunResult', 'RunStats', 'Search', 'SelectionRule', 'SlsqpSettings',
    'SlsqpSolver', 'SqpResult', 'SqpSettings', 'SqpSolver', 'Suggestion', 'certify',
    'default_config_path', 'load_robot_config', 'parse_obstacle', 'run_search', 'select_minima',
    'select_suggestions',
]
