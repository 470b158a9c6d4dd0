"""Conversions between ROS 2 messages and the mpm_ros core, with the input validation of the node.

Everything here is a pure function of its arguments (no node, no graph), so it is tested without
DDS. Inputs come from the network and are untrusted: every function refuses or caps what it
cannot use, and says why in a sentence the node logs and reports to the caller.

* ``sensor_msgs/JointState`` -> nominal joint values by name (:func:`nominal_from_joint_state`),
  or the centre of the next runs' sampling (:func:`explore_from_joint_state`, stricter).
* ``visualization_msgs/MarkerArray`` -> obstacles keyed by (ns, id), with RViz 2 semantics
  (:func:`apply_marker_array`).
* ``std_msgs/String`` robot_description -> a URDF text safe to hand to the core
  (:func:`check_robot_description`).
* Results -> ``trajectory_msgs/JointTrajectory`` (all postures, or the chosen suggestions),
  ``geometry_msgs/PoseArray``, ``sensor_msgs/JointState``, the ghost robots of
  ``~/posture_markers`` (``visualization_msgs/MarkerArray``, :func:`posture_markers`) and the
  JSON summary of the service (:func:`run_summary`, :func:`suggestion_summaries`).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping, Sequence
import json
import math
from typing import Any, TypeVar
import xml.etree.ElementTree as ElementTree

from builtin_interfaces.msg import Duration, Time
import coal
from geometry_msgs.msg import Pose, PoseArray
import numpy as np
import pinocchio as pin
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import ColorRGBA, Header
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
from visualization_msgs.msg import Marker, MarkerArray

from mpm_ros.core.errors import InvalidInputError, MpmError, RobotModelError
from mpm_ros.core.minima import Minimum
from mpm_ros.core.obstacles import Obstacle
from mpm_ros.core.options import problem_settings
from mpm_ros.core.posture import Posture
from mpm_ros.core.problem import PostureSpec
from mpm_ros.core.robot import MAX_URDF_BYTES, RobotModel
from mpm_ros.core.search import RunResult
from mpm_ros.core.selection import Suggestion
from mpm_ros.core.shapes import PlacedShapes, local_box
from mpm_ros.core.types import FloatArray

MsgT = TypeVar('MsgT')
ObstacleKey = tuple[str, int]

# Caps on untrusted input. The byte caps are checked before deserialization: rclpy turns a
# million-name JointState (20 MB) into 300 MB of Python objects, and a MarkerArray costs about
# 90 µs per marker to deserialize, so size is the only cheap early refusal.
MAX_JOINT_NAMES = 1000
MAX_JOINT_STATE_BYTES = 256 * 1024
MAX_MARKERS = 1000
MAX_OBSTACLES = 1000
MAX_MARKER_ARRAY_BYTES = 1024 * 1024
MAX_ROBOT_DESCRIPTION_BYTES = MAX_URDF_BYTES
# Beyond this a quaternion is not a rounding error away from unit length: say so when
# normalizing it.
QUATERNION_NORM_TOLERANCE = 1e-3
# Joints listed per suggestion as its largest changes from the nominal.
LARGEST_CHANGES = 3

SUPPORTED_MARKER_TYPES: dict[int, str] = {
    Marker.CUBE: 'CUBE', Marker.SPHERE: 'SPHERE', Marker.CYLINDER: 'CYLINDER'}
MARKER_TYPE_NAMES: dict[int, str] = {
    Marker.ARROW: 'ARROW', Marker.CUBE: 'CUBE', Marker.SPHERE: 'SPHERE',
    Marker.CYLINDER: 'CYLINDER', Marker.LINE_STRIP: 'LINE_STRIP', Marker.LINE_LIST: 'LINE_LIST',
    Marker.CUBE_LIST: 'CUBE_LIST', Marker.SPHERE_LIST: 'SPHERE_LIST', Marker.POINTS: 'POINTS',
    Marker.TEXT_VIEW_FACING: 'TEXT_VIEW_FACING', Marker.MESH_RESOURCE: 'MESH_RESOURCE',
    Marker.TRIANGLE_LIST: 'TRIANGLE_LIST'}


def _size(n_bytes: int) -> str:
    if n_bytes >= 1024 * 1024:
        return f'{n_bytes / (1024 * 1024):.1f} MiB'
    return f'{n_bytes / 1024:.1f} KiB'


def deserialize_bounded(data: bytes, msg_type: type[MsgT], max_bytes: int, what: str) -> MsgT:
    """Deserialize a raw (CDR) message, refusing it unread when larger than ``max_bytes``.

    Raises:
        InvalidInputError: too large, or not a valid serialization of ``msg_type``.

    """
    if len(data) > max_bytes:
        raise InvalidInputError(
            f'{what} of {_size(len(data))} ignored: larger than the {_size(max_bytes)} limit')
    try:
        return deserialize_message(data, msg_type)
    except Exception as exc:  # noqa: BLE001 - rmw raises RMWError, TypeError, ... on garbage
        raise InvalidInputError(f'{what} ignored: cannot deserialize it ({exc})') from exc


# -- JointState -> nominal posture -------------------------------------------------------------


def _checked_joint_state(msg: JointState, max_names: int) -> None:
    """Refuse a JointState that cannot be trusted as a whole (see the callers)."""
    names = msg.name
    positions = msg.position
    if len(names) > max_names:
        raise InvalidInputError(
            f'JointState with {len(names)} names ignored: more than the {max_names} allowed')
    if len(names) != len(positions):
        raise InvalidInputError(
            f'JointState ignored: {len(names)} names but {len(positions)} positions')
    if len(set(names)) != len(names):
        duplicates = sorted(n[:40] for n, count in Counter(names).items() if count > 1)
        raise InvalidInputError(f'JointState ignored: duplicate joint names {duplicates[:5]}')
    bad = [(n, p) for n, p in zip(names, positions) if not math.isfinite(p)]
    if bad:
        listed = ', '.join(f'{n!r}={p}' for n, p in bad[:5])
        raise InvalidInputError(f'JointState ignored: non-finite positions {listed}')


def _clamped(names: Sequence[str], positions: Sequence[float], index: Mapping[str, int],
             lower: FloatArray, upper: FloatArray, what: str,
             warnings: list[str]) -> dict[str, float]:
    values: dict[str, float] = {}
    for name, position in zip(names, positions):
        i = index.get(name)
        if i is None:
            continue
        value = float(position)
        clamped = min(max(value, float(lower[i])), float(upper[i]))
        if clamped != value:
            warnings.append(
                f'{what}: {name!r} = {value:.4f} rad is outside '
                f'[{float(lower[i]):.4f}, {float(upper[i]):.4f}]; clamped to {clamped:.4f}')
        values[name] = clamped
    return values


def nominal_from_joint_state(
    msg: JointState, joint_names: Sequence[str], lower: FloatArray, upper: FloatArray,
    max_names: int = MAX_JOINT_NAMES,
) -> tuple[dict[str, float], list[str]]:
    """Read the joint values of a nominal-posture JointState, matched by name.

    Unknown joints are ignored and values outside the limits are clamped, each with a warning.
    A message that cannot be trusted as a whole (too many names, names and positions of
    different lengths, duplicate names, a NaN or infinite position) is refused: applying part of
    a corrupt posture would silently move joints the operator did not choose.

    Args:
        msg: the message; ``velocity`` and ``effort`` are ignored.
        joint_names: the robot's actuated joints, in model order.
        lower: their lower limits (rad).
        upper: their upper limits (rad).
        max_names: the cap on ``len(msg.name)``.

    Returns:
        The values by joint name (only the joints the message sets) and the warnings.

    Raises:
        InvalidInputError: the message is refused (the message says why).

    """
    _checked_joint_state(msg, max_names)
    index = {name: i for i, name in enumerate(joint_names)}
    warnings: list[str] = []
    unknown = [n for n in msg.name if n not in index]
    if unknown:
        shown = ', '.join(repr(n[:40]) for n in unknown[:5])
        more = f' and {len(unknown) - 5} more' if len(unknown) > 5 else ''
        warnings.append(f'JointState: unknown joints ignored: {shown}{more}')
    values = _clamped(msg.name, msg.position, index, lower, upper, 'JointState', warnings)
    return values, warnings


def explore_from_joint_state(
    msg: JointState, joint_names: Sequence[str], lower: FloatArray, upper: FloatArray,
    max_names: int = MAX_JOINT_NAMES,
) -> tuple[dict[str, float], list[str]]:
    """Read a ``~/explore_from`` JointState: the centre of the next runs' sampling, by name.

    Stricter than the nominal: a joint the robot does not have refuses the whole message (a
    centre meant for another robot must not be half applied), as do the nominal's reasons. An
    empty message (no names) clears the centre: the runs sample around the nominal again. Values
    outside the limits are clamped with a warning; joints left out take the nominal's values.

    Returns:
        The values by joint name (empty: back to the nominal) and the warnings.

    Raises:
        InvalidInputError: the message is refused (the message says why).

    """
    _checked_joint_state(msg, max_names)
    index = {name: i for i, name in enumerate(joint_names)}
    unknown = [n for n in msg.name if n not in index]
    if unknown:
        shown = ', '.join(repr(n[:40]) for n in unknown[:5])
        more = f' and {len(unknown) - 5} more' if len(unknown) > 5 else ''
        valid = ', '.join(joint_names[:4])
        raise InvalidInputError(
            f'explore_from ignored: unknown joints {shown}{more} (the robot has '
            f'{len(joint_names)}: {valid}, ...)')
    warnings: list[str] = []
    values = _clamped(msg.name, msg.position, index, lower, upper, 'explore_from', warnings)
    return values, warnings


# -- MarkerArray -> obstacles ----------------------------------------------------------------


def obstacle_name(key: ObstacleKey) -> str:
    """Name the obstacle of marker (ns, id) as the core reports it: ``ns/id``."""
    return f'{key[0]}/{key[1]}'


def _marker_label(marker: Marker) -> str:
    return f'marker {obstacle_name((marker.ns[:60], marker.id))!r}'


def _orientation(marker: Marker, warnings: list[str]) -> tuple[float, float, float, float]:
    o = marker.pose.orientation
    quat = (float(o.x), float(o.y), float(o.z), float(o.w))
    norm = math.sqrt(sum(v * v for v in quat))
    # RViz 2 draws an all-zero quaternion (a default-constructed Pose) as the identity and
    # normalizes others; do what the operator sees.
    if norm == 0.0:
        return (0.0, 0.0, 0.0, 1.0)
    if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
        warnings.append(f'{_marker_label(marker)}: orientation of norm {norm:.4f} normalized')
    return (quat[0] / norm, quat[1] / norm, quat[2] / norm, quat[3] / norm)


def obstacle_from_marker(marker: Marker, world_frame: str) -> tuple[Obstacle, list[str]]:
    """Convert an ADD/MODIFY marker to an obstacle, with warnings about approximations.

    ``scale`` gives the dimensions: a CUBE's edge lengths; a SPHERE of diameter ``scale`` (an
    ellipsoid is replaced by the sphere around it); a CYLINDER of diameter ``scale.x`` and
    ``scale.y`` (the larger is used) and length ``scale.z``, along its local z as in RViz.
    ``lifetime`` is ignored: an obstacle stays until deleted.

    Raises:
        InvalidInputError: wrong frame, unsupported type, non-finite pose, non-positive or
            non-finite scale.

    """
    label = _marker_label(marker)
    frame = marker.header.frame_id
    if frame not in ('', world_frame):
        raise InvalidInputError(
            f'{label} ignored: frame_id {frame[:60]!r} is neither empty nor the world frame '
            f'{world_frame!r} (the node has no tf)')
    if marker.type not in SUPPORTED_MARKER_TYPES:
        type_name = MARKER_TYPE_NAMES.get(marker.type, str(marker.type))
        raise InvalidInputError(
            f'{label} ignored: type {type_name} is not an obstacle; supported: '
            f'{", ".join(SUPPORTED_MARKER_TYPES.values())}')
    scale = (float(marker.scale.x), float(marker.scale.y), float(marker.scale.z))
    if not all(math.isfinite(v) and v > 0.0 for v in scale):
        raise InvalidInputError(
            f'{label} ignored: scale must be positive and finite, got {scale}')
    p = marker.pose.position
    position = (float(p.x), float(p.y), float(p.z))
    o = marker.pose.orientation
    if not all(math.isfinite(v) for v in (*position, o.x, o.y, o.z, o.w)):
        raise InvalidInputError(f'{label} ignored: pose has NaN or infinite values')
    warnings: list[str] = []
    orientation = _orientation(marker, warnings)
    name = obstacle_name((marker.ns, marker.id))
    dimensions: tuple[float, ...]
    if marker.type == Marker.CUBE:
        shape, dimensions = 'box', scale
    elif marker.type == Marker.SPHERE:
        if max(scale) - min(scale) > 1e-9:
            warnings.append(f'{label}: ellipsoid scale {scale} replaced by the sphere of '
                            f'diameter {max(scale)} around it')
        shape, dimensions = 'sphere', (max(scale) / 2.0,)
    else:
        if abs(scale[0] - scale[1]) > 1e-9:
            warnings.append(f'{label}: elliptic cylinder scale {scale} replaced by the circular '
                            f'cylinder of diameter {max(scale[:2])} around it')
        shape, dimensions = 'cylinder', (max(scale[:2]) / 2.0, scale[2])
    try:
        obstacle = Obstacle(name=name, shape=shape,  # type: ignore[arg-type]
                            dimensions=dimensions, position=position,
                            orientation_xyzw=orientation)
    except MpmError as exc:
        raise InvalidInputError(f'{label} ignored: {exc}') from exc
    return obstacle, warnings


def apply_marker_array(
    msg: MarkerArray, obstacles: Mapping[ObstacleKey, Obstacle], world_frame: str,
    max_markers: int = MAX_MARKERS, max_obstacles: int = MAX_OBSTACLES,
) -> tuple[dict[ObstacleKey, Obstacle], list[str]]:
    """Apply a MarkerArray to an obstacle set with RViz 2 semantics, in array order.

    * ADD (= MODIFY) creates or replaces the obstacle (ns, id).
    * DELETE removes (ns, id) (nothing happens if it does not exist).
    * DELETEALL removes every obstacle, or only those of its ``ns`` when that is not empty.

    A marker that cannot be used is skipped with a warning and leaves the obstacle (ns, id) as
    it was; only the first ``max_markers`` markers are read, and ADDs that would grow the set
    beyond ``max_obstacles`` are refused.

    Returns:
        The new obstacle set (the input mapping is not modified) and the warnings.

    """
    result = dict(obstacles)
    warnings: list[str] = []
    markers = msg.markers
    if len(markers) > max_markers:
        warnings.append(f'MarkerArray of {len(markers)} markers: only the first {max_markers} '
                        f'were read')
        markers = markers[:max_markers]
    refused_full = 0
    for marker in markers:
        key = (marker.ns, int(marker.id))
        if marker.action == Marker.DELETEALL:
            if marker.ns:
                result = {k: v for k, v in result.items() if k[0] != marker.ns}
            else:
                result.clear()
        elif marker.action == Marker.DELETE:
            result.pop(key, None)
        elif marker.action == Marker.ADD:
            if key not in result and len(result) >= max_obstacles:
                refused_full += 1
                continue
            try:
                obstacle, notes = obstacle_from_marker(marker, world_frame)
            except InvalidInputError as exc:
                warnings.append(str(exc))
                continue
            warnings.extend(notes)
            result[key] = obstacle
        else:
            warnings.append(f'{_marker_label(marker)} ignored: unknown action {marker.action} '
                            f'(ADD/MODIFY=0, DELETE=2, DELETEALL=3)')
    if refused_full:
        warnings.append(f'{refused_full} new markers ignored: the node keeps at most '
                        f'{max_obstacles} obstacles')
    return result, warnings


# -- robot_description -----------------------------------------------------------------------


def _unsafe_resource(filename: str) -> str | None:
    """Why a URDF resource path may point outside the package, or None when it cannot."""
    if '\x00' in filename:
        return 'contains a NUL byte'
    if filename.startswith('package://'):
        path = filename[len('package://'):]
    elif '://' in filename:
        return 'only package:// URIs and relative paths are allowed'
    else:
        path = filename
    if path.startswith(('/', '\\', '~')) or (len(path) > 1 and path[1] == ':'):
        return 'is an absolute path'
    if any(part == '..' for part in path.replace('\\', '/').split('/')):
        return "climbs out of its package with '..'"
    return None


def check_robot_description(text: str, max_bytes: int = MAX_ROBOT_DESCRIPTION_BYTES) -> None:
    """Refuse a robot_description that is too large, not XML, or reads files outside a package.

    Mesh and texture paths are checked before pinocchio sees the URDF: a robot_description comes
    from the network, and an absolute or ``..`` path would make the node read any file.

    Raises:
        RobotModelError: the reason.

    """
    size = len(text.encode('utf-8', errors='surrogatepass'))
    if size > max_bytes:
        raise RobotModelError(
            f'robot_description of {_size(size)} refused: larger than {_size(max_bytes)}')
    try:
        root = ElementTree.fromstring(text)
    except ElementTree.ParseError as exc:
        raise RobotModelError(f'robot_description refused: not well-formed XML ({exc})') from exc
    if root.tag != 'robot':
        raise RobotModelError(
            f'robot_description refused: the root element is <{root.tag[:40]}>, not <robot>')
    for element in root.iter():
        filename = element.get('filename')
        if filename is None:
            continue
        reason = _unsafe_resource(filename)
        if reason is not None:
            raise RobotModelError(
                f'robot_description refused: <{element.tag}> filename {filename[:80]!r} '
                f'{reason}')


# -- the inputs of a request -> the problem ---------------------------------------------------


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


# -- results -> messages ---------------------------------------------------------------------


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


def largest_changes(posture: Posture, nominal: Posture,
                    count: int = LARGEST_CHANGES) -> list[tuple[str, float]]:
    """The ``count`` joints that move most from the nominal: (name, change in rad), largest first.

    Joints are matched by name; ties keep the model order.
    """
    reference = dict(zip(nominal.joint_names, nominal.positions))
    changes = [(name, float(value) - reference[name])
               for name, value in zip(posture.joint_names, posture.positions)
               if name in reference]
    changes.sort(key=lambda change: -abs(change[1]))
    return changes[:count]


# Fields of Posture.to_json() that ~/suggestions already carries (the rest are details).
_CARRIED_BY_TRAJECTORY = ('joint_names', 'positions', 'torques')


def suggestion_summaries(postures: Sequence[Posture], suggestions: Sequence[Suggestion],
                         nominal: Posture, detailed: bool = False,
                         minima: Sequence[Minimum] = ()) -> list[dict[str, Any]]:
    """Describe the suggestions for the JSON summary, in the order of ``~/suggestions``.

    Each item: ``rank`` (its entry in ``~/postures``, 1 = the best), ``cost`` ((N·m)²),
    ``nominal_share`` (cost / the nominal's cost), ``min_distance_m`` (the closest checked
    pair), ``com_margin_m``, ``cell_size`` (minima it stands for), ``nearest_rad`` (joint-space
    distance to the nearest other suggestion) and ``largest_changes`` ([joint, rad] from the
    nominal, largest first); for the neighbours of a chosen posture also ``from_centre_rad``
    (joint-space distance to it); with ``minima`` (the run's, in the order of ``postures``) also
    ``kkt_residual`` (the certificate's relative first-order residual). With ``detailed`` also
    ``posture``: every other field of the posture's JSON (base pose, feet, ...), whatever the
    core reports.
    """
    out = []
    for suggestion in suggestions:
        posture = postures[suggestion.index]
        share = posture.cost / nominal.cost if nominal.cost > 0.0 else None
        item: dict[str, Any] = {
            'rank': suggestion.index + 1,
            'cost': _rounded(posture.cost, 3),
            'nominal_share': _rounded(share, 6),
            'min_distance_m': _rounded(posture.min_distance, 5),
            'com_margin_m': _rounded(posture.com_margin, 5),
            'cell_size': suggestion.cell_size,
            'nearest_rad': _rounded(suggestion.nearest),
            'largest_changes': [[name, _rounded(change)]
                                for name, change in largest_changes(posture, nominal)],
        }
        if suggestion.from_centre is not None:
            item['from_centre_rad'] = _rounded(suggestion.from_centre)
        if suggestion.index < len(minima):
            item['kkt_residual'] = _rounded(minima[suggestion.index].kkt_residual, 9)
        if detailed:
            item['posture'] = {k: v for k, v in posture.to_json().items()
                               if k not in _CARRIED_BY_TRAJECTORY}
        out.append(item)
    return out


def obstacle_to_json(obstacle: Obstacle) -> dict[str, Any]:
    """An obstacle as JSON: name, shape, dimensions (m), position (m), orientation_xyzw."""
    return {'name': obstacle.name, 'shape': obstacle.shape,
            'dimensions': list(obstacle.dimensions), 'position': list(obstacle.position),
            'orientation_xyzw': list(obstacle.orientation_xyzw)}


# -- results -> ghost robots (~/posture_markers) ---------------------------------------------

# Posture k (1 = the cheapest) is drawn at its base pose shifted by (k - 1) * spacing along the
# world y axis; WAREC-1 is about 1.1 m wide with its arms down.
POSTURE_MARKER_SPACING_M = 1.5
MAX_MARKER_POSTURES = 10
POSTURE_MARKER_ALPHA = 0.5
LABEL_NS = 'labels'
STATUS_NS = 'status'
LABEL_HEIGHT_M = 0.08
LABEL_CLEARANCE_M = 0.15


def posture_marker_ns(rank: int) -> str:
    """Namespace of the ghost of posture ``rank`` (1 = the cheapest): ``posture_<rank>``."""
    return f'posture_{rank}'


def cost_color(fraction: float, alpha: float = POSTURE_MARKER_ALPHA) -> ColorRGBA:
    """Green (0, the cheapest) through yellow to red (1, the most expensive)."""
    t = min(max(float(fraction), 0.0), 1.0)
    return ColorRGBA(r=min(1.0, 2.0 * t), g=min(1.0, 2.0 * (1.0 - t)), b=0.0, a=alpha)


def geometry_marker(geometry: Any, placement: pin.SE3) -> Marker | None:
    """A CUBE/CYLINDER/SPHERE marker of one visual geometry at its world placement.

    Boxes, spheres, cylinders and ellipsoids are drawn as they are, a capsule as the cylinder
    around it; anything else (meshes, cones, convex hulls) as its local bounding box.
    """
    marker = Marker(action=Marker.ADD)
    center = np.zeros(3)
    if isinstance(geometry, coal.Box):
        marker.type = Marker.CUBE
        scale = 2.0 * np.asarray(geometry.halfSide, dtype=float)
    elif isinstance(geometry, coal.Sphere):
        marker.type = Marker.SPHERE
        scale = np.full(3, 2.0 * float(geometry.radius))
    elif isinstance(geometry, coal.Ellipsoid):
        marker.type = Marker.SPHERE
        scale = 2.0 * np.asarray(geometry.radii, dtype=float)
    elif isinstance(geometry, (coal.Cylinder, coal.Capsule)):
        marker.type = Marker.CYLINDER
        radius, half = float(geometry.radius), float(geometry.halfLength)
        if isinstance(geometry, coal.Capsule):
            half += radius
        scale = np.array([2.0 * radius, 2.0 * radius, 2.0 * half])
    else:
        box = local_box(geometry)
        if box is None:
            return None
        low, high = box
        marker.type = Marker.CUBE
        center = (low + high) / 2.0
        scale = high - low
    if not (np.all(np.isfinite(scale)) and np.all(scale > 0.0)):
        return None
    marker.scale.x, marker.scale.y, marker.scale.z = (float(v) for v in scale)
    position = placement.translation + placement.rotation @ center
    marker.pose.position.x, marker.pose.position.y, marker.pose.position.z = (
        float(v) for v in position)
    quat = pin.Quaternion(placement.rotation)
    o = marker.pose.orientation
    o.x, o.y, o.z, o.w = float(quat.x), float(quat.y), float(quat.z), float(quat.w)
    return marker


def posture_markers(postures: Sequence[Posture], robot: RobotModel, frame_id: str, stamp: Time,
                    spacing: float = POSTURE_MARKER_SPACING_M,
                    max_postures: int = MAX_MARKER_POSTURES,
                    alpha: float = POSTURE_MARKER_ALPHA,
                    status: str | None = None) -> MarkerArray:
    """Build ``~/posture_markers``: a ghost robot per posture, side by side, with labels.

    The array starts with a DELETEALL marker (empty ``ns``), so that a display keeps nothing of
    an earlier result, then for each of the first ``max_postures`` postures (best first, rank
    k = 1, 2, ...):

    * namespace ``posture_<k>``: one CUBE/CYLINDER/SPHERE marker per geometry of the robot's
      visual model, id = the geometry's index in that model, placed by forward kinematics at
      the posture's base pose shifted by (k - 1) * ``spacing`` along the world y axis, coloured
      by rank from green (the cheapest) to red (the most expensive), alpha ``alpha``;
    * namespace ``labels``, id k: a TEXT_VIEW_FACING ``#k  <cost> (N·m)²`` above the ghost.

    With ``status`` a TEXT_VIEW_FACING line (namespace ``status``, id 0) floats above the
    first ghost (or the origin when there is none). Every marker is in ``frame_id`` with
    ``stamp`` and no lifetime (it stays until the next array deletes it).
    """
    header = Header(stamp=stamp, frame_id=frame_id)
    out = MarkerArray(markers=[Marker(header=header, action=Marker.DELETEALL)])
    shown = list(postures[:max(0, max_postures)])
    shapes = PlacedShapes(robot.model, robot.visual_model)
    top = 0.0
    first_xy = (0.0, 0.0)
    for rank, posture in enumerate(shown, start=1):
        offset = (rank - 1) * spacing
        q = np.concatenate([posture.base_position, posture.base_orientation_xyzw,
                            posture.positions]).astype(float)
        q[1] += offset
        color = cost_color((rank - 1) / (len(shown) - 1) if len(shown) > 1 else 0.0, alpha)
        ns = posture_marker_ns(rank)
        highest = float(q[2])
        for index, geometry_object, placement in shapes.at(q):
            marker = geometry_marker(geometry_object.geometry, placement)
            if marker is None:
                continue
            marker.header = header
            marker.ns, marker.id, marker.color = ns, index, color
            out.markers.append(marker)
            highest = max(highest, marker.pose.position.z + max(
                marker.scale.x, marker.scale.y, marker.scale.z) / 2.0)
        label = Marker(header=header, ns=LABEL_NS, id=rank, type=Marker.TEXT_VIEW_FACING,
                       action=Marker.ADD, text=f'#{rank}  {posture.cost:.0f} (N·m)²',
                       color=ColorRGBA(r=color.r, g=color.g, b=color.b, a=1.0))
        label.pose.position.x, label.pose.position.y = float(q[0]), float(q[1])
        label.pose.position.z = highest + LABEL_CLEARANCE_M
        label.pose.orientation.w = 1.0
        label.scale.z = LABEL_HEIGHT_M
        out.markers.append(label)
        top = max(top, highest)
        if rank == 1:
            first_xy = (float(q[0]), float(q[1]))
    if status is not None:
        line = Marker(header=header, ns=STATUS_NS, id=0, type=Marker.TEXT_VIEW_FACING,
                      action=Marker.ADD, text=status,
                      color=ColorRGBA(r=1.0, g=1.0, b=1.0, a=1.0))
        line.pose.position.x, line.pose.position.y = first_xy
        line.pose.position.z = top + LABEL_CLEARANCE_M + 3.0 * LABEL_HEIGHT_M
        line.pose.orientation.w = 1.0
        line.scale.z = LABEL_HEIGHT_M
        out.markers.append(line)
    return out


def _rounded(value: float | None, digits: int = 4) -> float | None:
    if value is None or not math.isfinite(value):
        return None
    return round(float(value), digits)


def posture_loads(posture: Posture) -> dict[str, Any]:
    """What holding a posture takes, for the summary (same order as ``costs``).

    ``max_torque_nm`` and its joint, ``effort_ratio`` (largest |τ| / the URDF's effort limit)
    and its joint, ``over_effort_limit``; ``max_deviation_rad`` from the nominal and its
    joint; per foot ``wrench`` (force N then moment N·m, sole frame), ``normal_force_n``,
    ``cop_margin_m`` (inside the sole; null when it would pull) and ``friction_use``
    (|f_t| / μ f_z).
    """
    return {
        'max_torque_nm': _rounded(posture.max_torque, 2),
        'max_torque_joint': posture.max_torque_joint,
        'effort_ratio': _rounded(posture.effort_ratio, 4),
        'effort_ratio_joint': posture.effort_ratio_joint,
        'over_effort_limit': posture.over_effort_limit,
        'max_deviation_rad': _rounded(posture.max_deviation, 4),
        'max_deviation_joint': posture.max_deviation_joint,
        'feet': [{'wrench': [_rounded(w, 3) for w in f.wrench],
                  'normal_force_n': _rounded(f.normal_force, 2),
                  'cop_margin_m': _rounded(f.cop_margin, 5),
                  'friction_use': _rounded(f.friction_use, 4)} for f in posture.feet],
    }


def run_summary(result: RunResult, postures: Sequence[Posture], nominal: Posture,
                obstacle_names: Sequence[str], nominal_overrides: int,
                input_warnings: Sequence[str], budget_s: float) -> dict[str, Any]:
    """Summarize a request for the service's ``message`` (a JSON object)."""
    stats = result.stats
    return {
        'postures': len(postures),
        'best_cost': _rounded(postures[0].cost, 3) if postures else None,
        'costs': [_rounded(p.cost, 3) for p in postures],
        'loads': [posture_loads(p) for p in postures],
        'nominal_cost': _rounded(nominal.cost, 3),
        'strategy': result.strategy,
        'seed': result.seed,
        'sigma_rad': _rounded(result.sigma),
        'budget_s': budget_s,
        'stop_reason': result.stop_reason,
        'elapsed_s': _rounded(stats.elapsed_s),
        'time_to_first_s': _rounded(stats.time_to_first_s),
        'maximization_s': _rounded(stats.maximization_s),
        'local_solves': stats.local_solves,
        'converged': stats.converged,
        'stalled': stats.stalled,
        'feasible': stats.feasible,
        'certified': stats.certified,
        'kkt_residuals': [_rounded(m.kkt_residual, 9) for m in result.minima],
        'explore_from': dict(result.explore_from) if result.explore_from else None,
        'returned': stats.returned,
        'distinct': stats.distinct,
        'isolated': stats.isolated,
        'dropped': stats.dropped,
        'worker_failures': stats.worker_failures,
        'workers': stats.workers,
        'arm_solves': dict(stats.arm_solves),
        'obstacles': list(obstacle_names),
        'nominal_overrides': nominal_overrides,
        'warnings': list(result.warnings),
        'input_warnings': list(input_warnings),
    }


def to_json(document: Mapping[str, Any]) -> str:
    """Compact JSON; non-finite numbers become null so any JSON parser reads it."""
    def clean(value: Any) -> Any:
        if isinstance(value, float) and not math.isfinite(value):
            return None
        if isinstance(value, Mapping):
            return {str(k): clean(v) for k, v in value.items()}
        if isinstance(value, (list, tuple)):
            return [clean(v) for v in value]
        return value
    return json.dumps(clean(document), separators=(',', ':'), allow_nan=False)


__all__ = [
    'MAX_JOINT_NAMES', 'MAX_JOINT_STATE_BYTES', 'MAX_MARKER_ARRAY_BYTES', 'MAX_MARKERS',
    'MAX_OBSTACLES', 'MAX_ROBOT_DESCRIPTION_BYTES', 'apply_marker_array',
    'check_robot_description', 'cost_color', 'deserialize_bounded', 'explore_from_joint_state',
    'geometry_marker', 'largest_changes', 'nominal_from_joint_state', 'obstacle_from_marker',
    'obstacle_name', 'obstacle_to_json', 'posture_loads', 'posture_marker_ns', 'posture_markers',
    'posture_to_joint_state', 'postures_to_pose_array', 'postures_to_trajectory',
    'request_spec', 'run_summary', 'suggestion_summaries', 'suggestions_to_trajectory',
    'to_json',
]
