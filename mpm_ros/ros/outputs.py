"""What the node publishes: its result topics, each built from core results and sent.

One publisher per topic, all reliable, transient local, depth 1 (:data:`RESULT_QOS`), so a
display that starts late still gets the last result. The messages themselves are made by
:mod:`mpm_ros.ros.conversions`; this class only stamps and sends them.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseArray
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Header, String
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

from mpm_ros.core.posture import Posture
from mpm_ros.core.robot import RobotModel
from mpm_ros.core.selection import Suggestion
from mpm_ros.ros.conversions import (
    posture_markers,
    posture_to_joint_state,
    postures_to_pose_array,
    postures_to_trajectory,
    suggestions_to_trajectory,
    to_json,
)

RESULT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)


def stamp_json(stamp: Time) -> dict[str, int]:
    """A message stamp as JSON (the ``stamp`` of ~/summary and of anytime suggestions)."""
    return {'sec': int(stamp.sec), 'nanosec': int(stamp.nanosec)}


class Outputs:
    """The node's result publishers (``~/postures`` … ``~/robot_description``)."""

    def __init__(self, node: Node, marker_settings: Callable[[], tuple[float, int]]) -> None:
        """Create the publishers on ``node``.

        Args:
            node: the node that publishes.
            marker_settings: the ghost robots' spacing (m) and how many are drawn, read at each
                publication (the parameters ``marker_spacing`` and ``marker_postures``).

        """
        self._node = node
        self._marker_settings = marker_settings
        self._postures = node.create_publisher(JointTrajectory, '~/postures', RESULT_QOS)
        self._poses = node.create_publisher(PoseArray, '~/posture_base_poses', RESULT_QOS)
        self._suggestions = node.create_publisher(JointTrajectory, '~/suggestions', RESULT_QOS)
        self._suggestion_poses = node.create_publisher(PoseArray, '~/suggestion_base_poses',
                                                       RESULT_QOS)
        self._nominal = node.create_publisher(JointState, '~/nominal', RESULT_QOS)
        self._maximum = node.create_publisher(JointState, '~/local_maximum', RESULT_QOS)
        self._exploring = node.create_publisher(JointState, '~/exploring_from', RESULT_QOS)
        self._markers = node.create_publisher(MarkerArray, '~/posture_markers', RESULT_QOS)
        self._summary = node.create_publisher(String, '~/summary', RESULT_QOS)
        self._status = node.create_publisher(String, '~/status', RESULT_QOS)
        self._description = node.create_publisher(String, '~/robot_description', RESULT_QOS)
        self._described: RobotModel | None = None

    def _now(self) -> Time:
        return self._node.get_clock().now().to_msg()

    def postures(self, postures: Sequence[Posture], frame_id: str, robot: RobotModel) -> Time:
        """Publish ``~/postures`` and ``~/posture_base_poses`` (best first); their stamp."""
        stamp = self._now()
        names = postures[0].joint_names if postures else robot.joint_names
        self._postures.publish(postures_to_trajectory(postures, names, frame_id, stamp))
        self._poses.publish(postures_to_pose_array(postures, frame_id, stamp))
        return stamp

    def suggestions(self, postures: Sequence[Posture], suggestions: Sequence[Suggestion],
                    frame_id: str, robot: RobotModel) -> Time:
        """Publish ``~/suggestions`` and ``~/suggestion_base_poses``; returns their stamp."""
        stamp = self._now()
        names = postures[0].joint_names if postures else robot.joint_names
        chosen = [postures[s.index] for s in suggestions]
        self._suggestions.publish(
            suggestions_to_trajectory(postures, suggestions, names, frame_id, stamp))
        self._suggestion_poses.publish(postures_to_pose_array(chosen, frame_id, stamp))
        return stamp

    def markers(self, postures: Sequence[Posture], frame_id: str, robot: RobotModel,
                status: str | None = None) -> None:
        """Publish ``~/posture_markers``: DELETEALL, then the ghosts of ``postures``."""
        spacing, shown = self._marker_settings()
        self._markers.publish(posture_markers(postures, robot, frame_id, self._now(),
                                              spacing=spacing, max_postures=shown,
                                              status=status))

    def withdraw(self, frame_id: str, robot: RobotModel) -> Time:
        """Publish no postures and no suggestions (they may collide with the new input)."""
        self.postures([], frame_id, robot)
        self.markers([], frame_id, robot, 'unusable input: no suggestions')
        return self.suggestions([], [], frame_id, robot)

    def nominal(self, posture: Posture, frame_id: str) -> None:
        """Publish ``~/nominal``: the request's nominal posture."""
        self._nominal.publish(posture_to_joint_state(posture, self._now(), frame_id))

    def local_maximum(self, posture: Posture, frame_id: str) -> None:
        """Publish ``~/local_maximum``: where Max-σ-Min's maximization ended."""
        self._maximum.publish(posture_to_joint_state(posture, self._now(), frame_id))

    def exploring_from(self, values: Mapping[str, float]) -> None:
        """Publish ``~/exploring_from``: the centre of the next runs' sampling (empty: nominal)."""
        self._exploring.publish(JointState(header=Header(stamp=self._now()), name=list(values),
                                           position=list(values.values())))

    def status(self, document: Mapping[str, Any]) -> None:
        """Publish ``~/status``: the progress of the running request, or the last outcome."""
        self._status.publish(String(data=to_json(document)))

    def summary(self, document: Mapping[str, Any], scene: Mapping[str, Any]) -> None:
        """Publish ``~/summary``: the request's ``document`` with what a display draws."""
        try:
            text = to_json({**document, **scene})
        except (TypeError, ValueError) as exc:
            text = to_json({'error': f'cannot encode the summary: {exc}', 'run': scene['run']})
        self._summary.publish(String(data=text))

    def robot_description(self, robot: RobotModel, description: str | None) -> None:
        """Publish ``~/robot_description``: the URDF of the model results are for (once each)."""
        if robot is self._described:
            return
        try:
            text = description if description is not None else robot.config.urdf_path.read_text()
        except (OSError, UnicodeDecodeError) as exc:
            self._node.get_logger().warning(f'~/robot_description not published: {exc}')
            return
        self._described = robot
        self._description.publish(String(data=text))
