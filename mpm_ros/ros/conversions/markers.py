"""``visualization_msgs/MarkerArray`` -> obstacles keyed by (ns, id), with RViz 2 semantics."""

from __future__ import annotations

from collections.abc import Mapping
import math

from visualization_msgs.msg import Marker, MarkerArray

from mpm_ros.core.errors import InvalidInputError, MpmError
from mpm_ros.core.obstacles import Obstacle

ObstacleKey = tuple[str, int]
MAX_MARKERS = 1000
MAX_OBSTACLES = 1000
# Deserializing a marker costs about 90 µs: an array is refused unread beyond this size.
MAX_MARKER_ARRAY_BYTES = 1024 * 1024
# Beyond this a quaternion is not a rounding error away from unit length: say so when
# normalizing it.
QUATERNION_NORM_TOLERANCE = 1e-3
SUPPORTED_MARKER_TYPES: dict[int, str] = {
    Marker.CUBE: 'CUBE', Marker.SPHERE: 'SPHERE', Marker.CYLINDER: 'CYLINDER'}
MARKER_TYPE_NAMES: dict[int, str] = {
    Marker.ARROW: 'ARROW', Marker.CUBE: 'CUBE', Marker.SPHERE: 'SPHERE',
    Marker.CYLINDER: 'CYLINDER', Marker.LINE_STRIP: 'LINE_STRIP', Marker.LINE_LIST: 'LINE_LIST',
    Marker.CUBE_LIST: 'CUBE_LIST', Marker.SPHERE_LIST: 'SPHERE_LIST', Marker.POINTS: 'POINTS',
    Marker.TEXT_VIEW_FACING: 'TEXT_VIEW_FACING', Marker.MESH_RESOURCE: 'MESH_RESOURCE',
    Marker.TRIANGLE_LIST: 'TRIANGLE_LIST'}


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

