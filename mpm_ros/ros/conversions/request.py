"""The inputs of a request (options, nominal, obstacles, robot_description) -> its problem."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from mpm_ros.core.obstacles import Obstacle
from mpm_ros.core.options import problem_settings
from mpm_ros.core.problem import PostureSpec
from mpm_ros.ros.conversions.markers import ObstacleKey, obstacle_name


def request_spec(options: Mapping[str, Any], nominal: Mapping[str, float],
                 obstacles: Mapping[ObstacleKey, Obstacle], robot_description: str | None,
                 joint_names: Sequence[str]) -> tuple[PostureSpec, list[str]]:
    """The problem of a request, and the names of its obstacles in the problem's order.

    Args:
        options: option values by name (:mod:`mpm_ros.core.options`, unset: None), with the
            node's ``use_robot_description``.
        nominal: the joint values received, by name; those the robot does not have are left
            out (a message may name joints of another robot).
        obstacles: the obstacles received, by (ns, id); sorted by key, so the same inputs give
            the same problem whatever order they arrived in.
        robot_description: the URDF received, used with ``use_robot_description``.
        joint_names: the robot's actuated joints.

    Raises:
        ConfigError: a setting out of range.

    """
    known = set(joint_names)
    keys = sorted(obstacles)
    spec = PostureSpec(
        config_path=options['robot_config'], urdf_path=options['urdf_path'],
        urdf_xml=robot_description if options['use_robot_description'] else None,
        nominal_joints=tuple(sorted((k, v) for k, v in nominal.items() if k in known)),
        obstacles=tuple(obstacles[k] for k in keys), settings=problem_settings(options))
    return spec, [obstacle_name(k) for k in keys]

