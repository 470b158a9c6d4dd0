"""Results -> the postures as messages: trajectories, base poses, joint states.

``trajectory_msgs/JointTrajectory`` (all postures, or the chosen suggestions),
``geometry_msgs/PoseArray`` (their base poses) and ``sensor_msgs/JointState`` (one posture).
"""

from __future__ import annotations

from collections.abc import Sequence

from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import Pose, PoseArray
from sensor_msgs.msg import JointState
from std_msgs.msg import Header
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from mpm_ros.core.posture import Posture
from mpm_ros.core.selection import Suggestion


def _duration(seconds: int) -> Duration:
    return Duration(sec=seconds, nanosec=0)


def postures_to_trajectory(postures: Sequence[Posture], joint_names: Sequence[str],
                           frame_id: str, stamp: Time) -> JointTrajectory:
    """Build the ``~/postures`` message: one point per posture, best first.

    Each point has the posture's joint ``positions`` (rad), its static joint torques as
    ``effort`` (N·m) and ``time_from_start`` = its rank in seconds (1 for the best), so that the
    points are strictly increasing in time as the message definition requires.
    """
    msg = JointTrajectory(header=Header(stamp=stamp, frame_id=frame_id),
                          joint_names=list(joint_names))
    for rank, posture in enumerate(postures, start=1):
        msg.points.append(JointTrajectoryPoint(
            positions=list(posture.positions), effort=list(posture.torques),
            time_from_start=_duration(rank)))
    return msg


def _pose(posture: Posture) -> Pose:
    pose = Pose()
    pose.position.x, pose.position.y, pose.position.z = posture.base_position
    o = pose.orientation
    o.x, o.y, o.z, o.w = posture.base_orientation_xyzw
    return pose


def postures_to_pose_array(postures: Sequence[Posture], frame_id: str, stamp: Time) -> PoseArray:
    """Build ``~/posture_base_poses``: each posture's floating-base pose, same order."""
    return PoseArray(header=Header(stamp=stamp, frame_id=frame_id),
                     poses=[_pose(p) for p in postures])


def posture_to_joint_state(posture: Posture, stamp: Time, frame_id: str = '') -> JointState:
    """Convert a posture to a JointState: positions (rad), static torques as ``effort``."""
    return JointState(header=Header(stamp=stamp, frame_id=frame_id),
                      name=list(posture.joint_names), position=list(posture.positions),
                      effort=list(posture.torques))


def suggestions_to_trajectory(postures: Sequence[Posture], suggestions: Sequence[Suggestion],
                              joint_names: Sequence[str], frame_id: str,
                              stamp: Time) -> JointTrajectory:
    """Build ``~/suggestions``: the chosen postures, laid out as ``~/postures``.

    Point i has the positions and torques of posture ``suggestions[i].index`` of ``postures``
    and, as ``time_from_start``, that posture's rank in ``~/postures`` in seconds (1 = the
    best): the suggestions are sorted by cost, so the points stay strictly increasing in time.
    """
    msg = JointTrajectory(header=Header(stamp=stamp, frame_id=frame_id),
                          joint_names=list(joint_names))
    for suggestion in suggestions:
        posture = postures[suggestion.index]
        msg.points.append(JointTrajectoryPoint(
            positions=list(posture.positions), effort=list(posture.torques),
            time_from_start=_duration(suggestion.index + 1)))
    return msg

