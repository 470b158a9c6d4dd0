"""Results -> ``~/posture_markers``: a ghost robot per posture, side by side, with labels."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from builtin_interfaces.msg import Time
import coal
import numpy as np
import pinocchio as pin
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from mpm_ros.core.posture import Posture
from mpm_ros.core.robot import RobotModel
from mpm_ros.core.shapes import PlacedShapes, local_box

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

