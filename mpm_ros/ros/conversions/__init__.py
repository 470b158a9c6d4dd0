"""Conversions between ROS 2 messages and the mpm_ros core, with the input validation of the node.

Everything here is a pure function of its arguments (no node, no graph), so it is tested without
DDS. Inputs come from the network and are untrusted: every function refuses or caps what it
cannot use, and says why in a sentence the node logs and reports to the caller. One module per
message family:

* :mod:`~.serialized`: raw (CDR) messages, deserialized only under a byte cap
  (:func:`deserialize_bounded`);
* :mod:`~.joint_states`: ``sensor_msgs/JointState`` -> nominal joint values by name
  (:func:`nominal_from_joint_state`), or the centre of the next runs' sampling
  (:func:`explore_from_joint_state`, stricter);
* :mod:`~.markers`: ``visualization_msgs/MarkerArray`` -> obstacles keyed by (ns, id), with
  RViz 2 semantics (:func:`apply_marker_array`);
* :mod:`~.robot_description`: ``std_msgs/String`` robot_description -> a URDF text safe to hand
  to the core (:func:`check_robot_description`);
* :mod:`~.request`: those inputs and the options -> the problem of a request
  (:func:`request_spec`);
* :mod:`~.postures`: results -> ``trajectory_msgs/JointTrajectory`` (all postures, or the chosen
  suggestions), ``geometry_msgs/PoseArray`` and ``sensor_msgs/JointState``;
* :mod:`~.ghosts`: results -> the ghost robots of ``~/posture_markers``
  (``visualization_msgs/MarkerArray``, :func:`posture_markers`);
* :mod:`~.summary`: results -> the JSON summary of the service (:func:`run_summary`,
  :func:`suggestion_summaries`).

The names below are the ones the node and the tests use: import them from here.
"""

from mpm_ros.ros.conversions.ghosts import (
    LABEL_CLEARANCE_M,
    LABEL_HEIGHT_M,
    LABEL_NS,
    MAX_MARKER_POSTURES,
    POSTURE_MARKER_ALPHA,
    POSTURE_MARKER_SPACING_M,
    STATUS_NS,
    cost_color,
    geometry_marker,
    posture_marker_ns,
    posture_markers,
)
from mpm_ros.ros.conversions.joint_states import (
    MAX_JOINT_NAMES,
    MAX_JOINT_STATE_BYTES,
    explore_from_joint_state,
    nominal_from_joint_state,
)
from mpm_ros.ros.conversions.markers import (
    MARKER_TYPE_NAMES,
    MAX_MARKER_ARRAY_BYTES,
    MAX_MARKERS,
    MAX_OBSTACLES,
    QUATERNION_NORM_TOLERANCE,
    SUPPORTED_MARKER_TYPES,
    ObstacleKey,
    apply_marker_array,
    obstacle_from_marker,
    obstacle_name,
)
from mpm_ros.ros.conversions.postures import (
    posture_to_joint_state,
    postures_to_pose_array,
    postures_to_trajectory,
    suggestions_to_trajectory,
)
from mpm_ros.ros.conversions.request import request_spec
from mpm_ros.ros.conversions.robot_description import (
    MAX_ROBOT_DESCRIPTION_BYTES,
    check_robot_description,
)
from mpm_ros.ros.conversions.serialized import deserialize_bounded
from mpm_ros.ros.conversions.summary import (
    LARGEST_CHANGES,
    largest_changes,
    obstacle_to_json,
    posture_loads,
    run_summary,
    suggestion_summaries,
    to_json,
)

__all__ = [
    'LABEL_CLEARANCE_M', 'LABEL_HEIGHT_M', 'LABEL_NS', 'LARGEST_CHANGES', 'MARKER_TYPE_NAMES',
    'MAX_JOINT_NAMES', 'MAX_JOINT_STATE_BYTES', 'MAX_MARKER_ARRAY_BYTES', 'MAX_MARKERS',
    'MAX_MARKER_POSTURES', 'MAX_OBSTACLES', 'MAX_ROBOT_DESCRIPTION_BYTES',
    'POSTURE_MARKER_ALPHA', 'POSTURE_MARKER_SPACING_M', 'QUATERNION_NORM_TOLERANCE',
    'STATUS_NS', 'SUPPORTED_MARKER_TYPES', 'ObstacleKey', 'apply_marker_array',
    'check_robot_description', 'cost_color', 'deserialize_bounded', 'explore_from_joint_state',
    'geometry_marker', 'largest_changes', 'nominal_from_joint_state', 'obstacle_from_marker',
    'obstacle_name', 'obstacle_to_json', 'posture_loads', 'posture_marker_ns', 'posture_markers',
    'posture_to_joint_state', 'postures_to_pose_array', 'postures_to_trajectory',
    'request_spec', 'run_summary', 'suggestion_summaries',
    'suggestions_to_trajectory', 'to_json',
]
