"""A robot config from a URDF (``mpm-config init``) and what a config gets wrong (``check``).

:func:`propose_config` guesses what :mod:`mpm_ros.core.robot`'s config holds:

* the feet: the two lowest links (lowest point of their collision geometry at the zero
  posture) of two mirrored chains (mirror images across the base's x-z plane), or the links
  given;
* each sole from the foot's collision geometry: the lowest face of the convex hull of its
  shapes (the facets facing down, within :data:`FACE_ANGLE_DEG` of the floor's normal at the
  zero posture, grouped by normal, the largest), the points on it (sphere bottoms included),
  their bounding rectangle; the sole frame is the rectangle's centre, z out of the floor, x the
  link's x projected on the face;
* a standing nominal: an SRDF group state if one is named (base placed so the soles lie flat on
  z = 0), else the zero posture with the knees (the middle pitch joint of each leg) bent by
  :data:`KNEE_BENDS_RAD` in turn, the legs and the base solved by a small damped least-squares
  IK (soles flat on z = 0 where the zero posture has them, COM over the middle of the soles,
  base upright), the first bend whose posture keeps the COM :data:`COM_MARGIN_M` inside the
  support polygon and brings no pair within the collision margin that is not already there at
  the zero posture;
* the skip pairs: pairs within the collision margin at the nominal or the zero posture, and
  pairs of links two joints apart that come within the margin somewhere on a
  :data:`LIMIT_GRID` × :data:`LIMIT_GRID` grid of those two joints' ranges but never overlap
  on it (what the joint limits already keep apart, as in WAREC-1's config).

:func:`check_config` loads a config and lists findings, one line each.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
import itertools
import math
import os
from pathlib import Path
import xml.etree.ElementTree as ElementTree

import coal
import numpy as np
import pinocchio as pin
from scipy.spatial import ConvexHull, QhullError

from mpm_ros.core.errors import (
    InfeasibleNominalError,
    MpmError,
    RobotModelError,
    choices_message,
)
from mpm_ros.core.kinematics import KinematicsModel
from mpm_ros.core.problem import PostureProblem, ProblemSettings
from mpm_ros.core.robot import (
    CONTINUOUS_RANGE,
    ContactSpec,
    FootSpec,
    RobotConfig,
    RobotModel,
    joints_without_limits,
    level_on_soles,
    load_robot_config,
)
from mpm_ros.core.terms.collisions import Collisions, collision_geometry
from mpm_ros.core.terms.feet import flat_targets
from mpm_ros.core.terms.support_polygon import SupportPolygon
from mpm_ros.core.types import BASE_NQ, BASE_NV, FloatArray

FACE_ANGLE_DEG = 30.0  # a sole face looks down within this at the zero posture
FACE_GROUP_DEG = 2.0  # hull facets within this of each other's normal form one face
ON_FACE_M = 1e-3  # a point within this of the sole plane touches the floor
MIN_SOLE_M = 0.01  # a sole narrower than this is a line or a point: no rectangle
SPHERE_SAMPLES = 200
CYLINDER_SAMPLES = 48
MIRROR_TOLERANCE_M = 0.02  # the two feet mirror each other within this (x, |y|, height)
FOOT_LEVEL_M = 0.05  # a foot's lowest point is within this of the robot's lowest
KNEE_BENDS_RAD = (0.3, 0.15, 0.5, 0.0)  # tried in turn; 0: straight legs
COM_MARGIN_M = 0.02  # the nominal keeps its COM this far inside the support polygon
IK_ITERATIONS = 200
IK_TOLERANCE = 1e-9  # m / rad: the feet on their targets
IK_DAMPING = 1e-4
BASE_UPRIGHT_WEIGHT = 0.3
POSTURE_WEIGHT = 0.05
LIMIT_GRID = 13  # points per joint range when looking for pairs the limits keep apart
PITCH_AXIS = 0.9  # |axis · y| above this: a pitch joint


@dataclass(frozen=True)
class Sole:
    """A sole found on a foot link: the frame's pose in the link and the rectangle."""

    link: str
    offset: pin.SE3
    half_x: float
    half_y: float
    points: int
    shapes: str

    def spec(self) -> FootSpec:
        """The config's foot: the link, the offset and the rectangle centred on the frame."""
        rpy = pin.rpy.matrixToRpy(self.offset.rotation)
        xyz = self.offset.translation
        return FootSpec(self.link + '_sole', (-self.half_x, self.half_x),
                        (-self.half_y, self.half_y), self.link,
                        (float(xyz[0]), float(xyz[1]), float(xyz[2])),
                        (float(rpy[0]), float(rpy[1]), float(rpy[2])))


@dataclass(frozen=True)
class SkipPair:
    """A link pair the config skips, and why (a comment of the config)."""

    first: str
    second: str
    reason: str


@dataclass(frozen=True)
class Proposal:
    """What :func:`propose_config` guessed, and the config's text.

    Attributes:
        text: the TOML config.
        feet: the two soles.
        nominal_q: the nominal configuration written (nq).
        skip_pairs: the pairs skipped, with their reasons.
        notes: what was guessed and what to check, one line each.
        feet_found: the feet were found (not given).
        joint_names: the robot's joints, in the order of ``nominal_q[7:]``.

    """

    text: str
    feet: tuple[Sole, Sole]
    nominal_q: FloatArray
    skip_pairs: tuple[SkipPair, ...]
    notes: tuple[str, ...]
    feet_found: bool
    joint_names: tuple[str, ...]


# -- geometry ------------------------------------------------------------------------------


def _fibonacci_sphere(count: int) -> FloatArray:
    index = np.arange(count) + 0.5
    polar = np.arccos(1.0 - 2.0 * index / count)
    azimuth = math.pi * (1.0 + 5.0 ** 0.5) * index
    return np.stack([np.cos(azimuth) * np.sin(polar), np.sin(azimuth) * np.sin(polar),
                     np.cos(polar)], axis=1)


def shape_points(shape: coal.CollisionGeometry) -> tuple[FloatArray, FloatArray, float]:
    """Points of a shape's surface in its frame, and the centre and radius if a sphere.

    Boxes give their corners, cylinders and capsules their rims (and a capsule's caps),
    convex meshes their vertices, spheres a Fibonacci sample. Returns (points, centre, radius)
    with radius 0 for everything but a sphere.

    Raises:
        RobotModelError: a shape of a kind a sole cannot be found on.

    """
    if isinstance(shape, coal.Box):
        half = np.asarray(shape.halfSide, dtype=float)
        corners = np.array(list(itertools.product((-1.0, 1.0), repeat=3)))
        return corners * half, np.zeros(3), 0.0
    if isinstance(shape, coal.Sphere):
        radius = float(shape.radius)
        return radius * _fibonacci_sphere(SPHERE_SAMPLES), np.zeros(3), radius
    if isinstance(shape, (coal.Cylinder, coal.Capsule)):
        radius, length = float(shape.radius), float(shape.halfLength)
        angles = np.linspace(0.0, 2.0 * math.pi, CYLINDER_SAMPLES, endpoint=False)
        ring = np.stack([radius * np.cos(angles), radius * np.sin(angles),
                         np.zeros_like(angles)], axis=1)
        rims = [ring + [0.0, 0.0, -length], ring + [0.0, 0.0, length]]
        if isinstance(shape, coal.Capsule):
            cap = radius * _fibonacci_sphere(SPHERE_SAMPLES)
            rims += [cap + [0.0, 0.0, -length], cap + [0.0, 0.0, length]]
        return np.concatenate(rims), np.zeros(3), 0.0
    if isinstance(shape, coal.ConvexBase):
        return np.asarray(shape.points(), dtype=float).reshape(-1, 3), np.zeros(3), 0.0
    raise RobotModelError(f'a foot shape of type {type(shape).__name__} is not supported for '
                          'finding a sole (box, sphere, cylinder, capsule, mesh are)')


def find_sole(robot: RobotModel, link: str, q: FloatArray) -> Sole:
    """The sole of ``link`` from its joint's collision geometry (module docstring).

    ``q`` (nq) defines down: the world's -z at q, in the link's frame.

    Raises:
        RobotModelError: no collision geometry, no face looking down, a line or point contact.

    """
    model = robot.model
    if not model.existFrame(link, pin.FrameType.BODY):
        names = [f.name for f in model.frames if f.type == pin.FrameType.BODY]
        raise RobotModelError(choices_message('foot link', link, names))
    frame = model.frames[model.getFrameId(link, pin.FrameType.BODY)]
    joint = frame.parentJoint
    in_link = frame.placement.inverse()  # joint frame -> link frame
    points, solids, spheres, kinds = [], [], [], []
    for geom in robot.collision_model.geometryObjects:
        if geom.parentJoint != joint:
            continue
        local, centre, radius = shape_points(geom.geometry)
        placement = in_link * geom.placement
        rotation, translation = np.asarray(placement.rotation), np.asarray(placement.translation)
        points.append(local @ rotation.T + translation)
        if radius > 0.0:
            spheres.append((rotation @ centre + translation, radius))
        else:
            solids.append(points[-1])
        kind = type(geom.geometry).__name__
        kinds.append('mesh' if isinstance(geom.geometry, coal.ConvexBase) else kind.lower())
    if not points:
        raise RobotModelError(f'foot link {link!r} has no collision geometry to find its '
                              'sole on; give the sole by hand (frame or link + offset, sole_x, '
                              'sole_y)')
    cloud = np.concatenate(points)
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    world_link = data.oMi[joint] * frame.placement
    down = np.asarray(world_link.rotation).T @ np.array([0.0, 0.0, -1.0])
    normal = _lowest_face_normal(cloud, down, link)
    # A sphere touches a plane at one point: its bottom, not the samples around it.
    candidates = np.concatenate(solids + [np.array([c + r * normal for c, r in spheres])
                                          .reshape(-1, 3)])
    height = float((candidates @ normal).max())
    touching = candidates[candidates @ normal > height - ON_FACE_M]
    up = -normal
    forward = np.array([1.0, 0.0, 0.0]) - up[0] * up
    if np.linalg.norm(forward) < 1e-6:
        forward = np.cross([0.0, 1.0, 0.0], up)
    forward /= np.linalg.norm(forward)
    left = np.cross(up, forward)
    u, v = touching @ forward, touching @ left
    half_x, half_y = 0.5 * float(u.max() - u.min()), 0.5 * float(v.max() - v.min())
    if 2.0 * min(half_x, half_y) < MIN_SOLE_M:
        raise RobotModelError(
            f'foot link {link!r} touches the floor along a line or at a point '
            f'({2000 * half_x:.0f} x {2000 * half_y:.0f} mm); give its sole by hand (sole_x, '
            'sole_y)')
    centre = 0.5 * (u.max() + u.min()) * forward + 0.5 * (v.max() + v.min()) * left - \
        height * up
    rotation = np.column_stack([forward, left, up])
    return Sole(link, pin.SE3(rotation, centre), half_x, half_y, len(touching),
                ', '.join(sorted(set(kinds))))


def _lowest_face_normal(cloud: FloatArray, down: FloatArray, link: str) -> FloatArray:
    """The outward normal of the largest face of the hull looking down (unit, link frame)."""
    try:
        hull = ConvexHull(cloud)
    except (QhullError, ValueError) as exc:
        raise RobotModelError(f'foot link {link!r}: its collision geometry is flat or '
                              f'degenerate, no sole face found ({exc.__class__.__name__})') \
            from exc
    normals = hull.equations[:, :3]
    facing = normals @ down > math.cos(math.radians(FACE_ANGLE_DEG))
    if not facing.any():
        raise RobotModelError(f'foot link {link!r}: no face of its collision geometry looks '
                              f'down (within {FACE_ANGLE_DEG:g} deg) at the zero posture')
    corners = cloud[hull.simplices[facing]]
    areas = 0.5 * np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0],
                                          corners[:, 2] - corners[:, 0]), axis=1)
    candidates = normals[facing]
    same = candidates @ candidates.T > math.cos(math.radians(FACE_GROUP_DEG))
    totals = same @ areas
    best = int(np.argmax(totals))
    grouped = (candidates[same[best]] * areas[same[best], None]).sum(axis=0)
    return np.asarray(grouped / np.linalg.norm(grouped))


# -- feet ----------------------------------------------------------------------------------


def zero_posture(robot: RobotModel) -> FloatArray:
    """Base at the origin, upright; every joint at 0 clamped into its bounds."""
    q = pin.neutral(robot.model)
    q[BASE_NQ:] = np.clip(np.zeros(len(robot.lower)), robot.lower, robot.upper)
    return np.asarray(q, dtype=float)


def _child_link(model: pin.Model, joint: int) -> str:
    """The link a joint moves (its first body frame)."""
    for frame in model.frames:
        if frame.type == pin.FrameType.BODY and frame.parentJoint == joint:
            return str(frame.name)
    return str(model.names[joint])


def find_feet(robot: RobotModel) -> tuple[str, str]:
    """The two lowest links of two mirrored chains, left (y > 0) first (module docstring).

    Raises:
        RobotModelError: no two links mirror each other among the lowest (one leg?).

    """
    model = robot.model
    q = zero_posture(robot)
    kin = KinematicsModel(model, robot.collision_model, ()).at(q)
    lowest: dict[int, float] = {}
    for geom, placement in zip(robot.collision_model.geometryObjects, kin.geometry_placements):
        local, _, _ = shape_points(geom.geometry) if _supported(geom.geometry) else \
            (np.zeros((1, 3)), None, 0.0)
        z = float((local @ np.asarray(placement.rotation).T
                   + np.asarray(placement.translation))[:, 2].min())
        lowest[geom.parentJoint] = min(lowest.get(geom.parentJoint, math.inf), z)
    data = model.createData()
    pin.forwardKinematics(model, data, q)
    joints = sorted((j for j in lowest if j > 1), key=lambda j: lowest[j])
    floor = lowest[joints[0]] if joints else 0.0
    for first in (j for j in joints if lowest[j] < floor + FOOT_LEVEL_M):
        p = data.oMi[first].translation
        for second in joints:
            if second == first or first in model.supports[second] or \
                    second in model.supports[first]:
                continue
            r = data.oMi[second].translation
            if abs(p[1]) > MIRROR_TOLERANCE_M / 2 and abs(p[0] - r[0]) < MIRROR_TOLERANCE_M \
                    and abs(p[1] + r[1]) < MIRROR_TOLERANCE_M \
                    and abs(lowest[first] - lowest[second]) < MIRROR_TOLERANCE_M:
                pair = (first, second) if p[1] > 0 else (second, first)
                return _child_link(model, pair[0]), _child_link(model, pair[1])
    name = _child_link(model, joints[0]) if joints else '(none)'
    raise RobotModelError(f'cannot find two feet: the lowest link {name!r} has no mirror image '
                          'in another chain (a robot with one leg?); name them with '
                          '--feet LEFT,RIGHT')


def _supported(shape: coal.CollisionGeometry) -> bool:
    return isinstance(shape, (coal.Box, coal.Sphere, coal.Cylinder, coal.Capsule,
                              coal.ConvexBase))


# -- the standing nominal ------------------------------------------------------------------


def _world_axes(model: pin.Model, data: pin.Data, q: FloatArray) -> FloatArray:
    """Each velocity column's world angular axis (3 × nv) at q."""
    pin.computeJointJacobians(model, data, q)
    return np.asarray(data.J, dtype=float)[3:]


def knees(robot: RobotModel, feet: Sequence[int], q: FloatArray) -> list[tuple[int, float]]:
    """Each leg's knee (velocity index) and the sign that bends it (the foot moves back).

    A leg's knee is its middle pitch joint (axis along the base's y) when it has three or
    more; a leg with fewer has none.
    """
    model = robot.model
    data = model.createData()
    axes = _world_axes(model, data, q)
    pin.framesForwardKinematics(model, data, q)
    found = []
    for frame_id in feet:
        foot = data.oMf[frame_id].translation
        chain = [j for j in model.supports[model.frames[frame_id].parentJoint] if j > 1]
        pitch = [j for j in chain if model.nvs[j] == 1
                 and abs(axes[1, model.idx_vs[j]]) > PITCH_AXIS
                 and model.joints[j].shortname().startswith('JointModelR')]  # revolute
        if len(pitch) < 3:
            continue
        middle = pitch[len(pitch) // 2]
        column = model.idx_vs[middle]
        velocity = np.cross(axes[:, column], foot - data.oMi[middle].translation)
        sign = -1.0 if velocity[0] > 0.0 else 1.0
        index = column - BASE_NV
        lower, upper = robot.lower[index], robot.upper[index]
        if not lower <= sign * min(b for b in KNEE_BENDS_RAD if b > 0.0) <= upper:
            sign = -sign  # the limits bend this knee the other way
        found.append((column, sign))
    return found


@dataclass(frozen=True)
class _Targets:
    feet: tuple[int, int]
    poses: list[pin.SE3]
    com_xy: FloatArray


def _ik(robot: RobotModel, q: FloatArray, free: FloatArray, targets: _Targets) -> FloatArray:
    """Damped Gauss-Newton: feet on their targets, COM xy, base upright, joints near q."""
    model = robot.model
    data = model.createData()
    start = q.copy()
    lower = np.concatenate([np.full(BASE_NQ, -np.inf), robot.lower])
    upper = np.concatenate([np.full(BASE_NQ, np.inf), robot.upper])
    columns = np.flatnonzero(free)
    for _ in range(IK_ITERATIONS):
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        rows, jacobians = [], []
        for frame, target in zip(targets.feet, targets.poses):
            error = pin.log6(target.actInv(data.oMf[frame])).vector
            jacobian = pin.Jlog6(target.actInv(data.oMf[frame])) @ pin.getFrameJacobian(
                model, data, frame, pin.ReferenceFrame.LOCAL)
            rows.append(error)
            jacobians.append(jacobian)
        feet_error = float(np.linalg.norm(np.concatenate(rows)))
        com = pin.centerOfMass(model, data, q, False)
        com_jacobian = pin.jacobianCenterOfMass(model, data, q, False)
        rows.append(com[:2] - targets.com_xy)
        jacobians.append(com_jacobian[:2])
        base_rotation = pin.XYZQUATToSE3(q[:BASE_NQ]).rotation
        base_rows = np.zeros((3, model.nv))
        base_rows[:, 3:6] = pin.Jlog3(base_rotation)
        rows.append(BASE_UPRIGHT_WEIGHT * pin.log3(base_rotation))
        jacobians.append(BASE_UPRIGHT_WEIGHT * base_rows)
        posture = pin.difference(model, start, q)
        rows.append(POSTURE_WEIGHT * posture)
        jacobians.append(POSTURE_WEIGHT * np.eye(model.nv))
        residual = np.concatenate(rows)
        jacobian = np.concatenate(jacobians)[:, columns]
        # The feet first: their rows weigh 1e3 times the others'.
        weights = np.ones(len(residual))
        weights[:12] = 1e3
        a = jacobian * weights[:, None]
        step = np.zeros(model.nv)
        step[columns] = -np.linalg.solve(a.T @ a + IK_DAMPING * np.eye(len(columns)),
                                         a.T @ (weights * residual))
        q = np.clip(pin.integrate(model, q, step), lower, upper)
        if feet_error < IK_TOLERANCE and np.linalg.norm(step) < 1e-10:
            break
    return np.asarray(q, dtype=float)


def _feet_error(robot: RobotModel, q: FloatArray, targets: _Targets) -> float:
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    return max(float(np.linalg.norm(pin.log6(t.actInv(data.oMf[f])).vector))
               for f, t in zip(targets.feet, targets.poses))


def standing_nominal(robot: RobotModel, margin: float, near_at_zero: set[str],
                     collisions: _Distances) -> tuple[FloatArray, float, list[str]]:
    """The IK nominal (module docstring): q, the knee bend used (rad) and notes.

    Raises:
        RobotModelError: no bend puts both soles flat on z = 0 with the COM inside.

    """
    model = robot.model
    feet = robot.foot_frame_ids
    zero = level_on_soles(model, zero_posture(robot), feet)
    data = model.createData()
    pin.framesForwardKinematics(model, data, zero)
    poses = flat_targets([data.oMf[f] for f in feet])
    polygon = SupportPolygon.under_feet(poses, robot.config.feet, 0.0)
    centre = np.mean([p.translation[:2] for p in poses], axis=0)
    targets = _Targets((feet[0], feet[1]), poses, centre)
    bends = knees(robot, feet, zero)
    legs = set()
    for frame in feet:
        legs |= {j for j in model.supports[model.frames[frame].parentJoint] if j > 1}
    free = np.zeros(model.nv, dtype=bool)
    free[:BASE_NV] = True
    for joint in legs:
        free[model.idx_vs[joint]:model.idx_vs[joint] + model.nvs[joint]] = True
    notes: list[str] = []
    if not bends:
        notes.append('no knee found (a leg with fewer than three pitch joints): straight legs')
    else:
        names = [robot.joint_names[column - BASE_NV] for column, _ in bends]
        notes.append(f'knees: {", ".join(names)} (the middle pitch joint of each leg)')
    failures = []
    for bend in KNEE_BENDS_RAD if bends else (0.0,):
        q = zero.copy()
        leg_free = free.copy()
        for column, sign in bends:
            index = column - BASE_NV
            q[BASE_NQ + index] = np.clip(sign * bend, robot.lower[index], robot.upper[index])
            leg_free[column] = False
        q = _ik(robot, q, leg_free, targets)
        error = _feet_error(robot, q, targets)
        if error > 1e-6:
            failures.append(f'bend {bend:g} rad: feet {error * 1000:.1f} mm off')
            continue
        kin = KinematicsModel(model, robot.collision_model, ()).at(q)
        inside = float(np.min(polygon.offsets - polygon.normals @ kin.com[:2]))
        if inside < COM_MARGIN_M:
            failures.append(f'bend {bend:g} rad: COM {inside * 1000:.0f} mm inside')
            continue
        new = {' / '.join(links) for links, _ in collisions.near(q, margin)} - near_at_zero
        if new:
            failures.append(f'bend {bend:g} rad: {sorted(new)[0]} within the margin')
            continue
        return q, bend, notes
    raise RobotModelError(
        'no standing posture found: the feet cannot both rest flat on z = 0 with the COM '
        f'{COM_MARGIN_M * 1000:.0f} mm inside the support polygon ({"; ".join(failures)}); '
        'check the feet, or write [nominal] by hand')


# -- skip pairs ----------------------------------------------------------------------------


class _Distances:
    """Every self pair of a robot (no skips but the SRDF's), its distances at q."""

    def __init__(self, robot: RobotModel) -> None:
        self.model = robot.model
        self.geom_model, self.pairs = collision_geometry(robot, (), True, ground=False)
        self.collisions = Collisions(robot.model, self.geom_model, self.pairs, 0.0, 1.0, 1e-3)
        self.kinematics = KinematicsModel(robot.model, self.geom_model, ())
        objects = self.geom_model.geometryObjects
        self.links = [(str(robot.model.frames[objects[a].parentFrame].name),
                       str(robot.model.frames[objects[b].parentFrame].name))
                      for a, b in self.pairs]

    def at(self, q: FloatArray) -> FloatArray:
        return self.collisions.distances(self.kinematics.at(q))

    def near(self, q: FloatArray, margin: float) -> list[tuple[tuple[str, str], float]]:
        """((link, link), distance) of the link pairs within ``margin`` at q."""
        distances = self.at(q)
        closest: dict[tuple[str, str], float] = {}
        for k in np.flatnonzero(distances < margin):
            closest[self.links[k]] = min(closest.get(self.links[k], math.inf),
                                         float(distances[k]))
        return sorted(closest.items())


def limit_pairs(robot: RobotModel, distances: _Distances, margin: float,
                q: FloatArray) -> list[SkipPair]:
    """Pairs two joints apart that the joint limits keep apart (module docstring)."""
    model = robot.model
    geoms = distances.geom_model.geometryObjects
    by_joints: dict[tuple[int, int], list[int]] = {}
    for k, (a, b) in enumerate(distances.pairs):
        ja, jb = geoms[a].parentJoint, geoms[b].parentJoint
        for top, bottom in ((ja, jb), (jb, ja)):
            middle = model.parents[bottom]
            if middle > 1 and model.parents[middle] == top and model.nvs[middle] == 1 \
                    and model.nvs[bottom] == 1:
                by_joints.setdefault((middle, bottom), []).append(k)
    found = []
    data = model.createData()
    geom_data = pin.GeometryData(distances.geom_model)
    for (first, second), pairs in sorted(by_joints.items()):
        i, j = model.idx_qs[first], model.idx_qs[second]
        grid_i = np.linspace(model.lowerPositionLimit[i], model.upperPositionLimit[i], LIMIT_GRID)
        grid_j = np.linspace(model.lowerPositionLimit[j], model.upperPositionLimit[j], LIMIT_GRID)
        closest = np.full(len(pairs), np.inf)
        for a, b in itertools.product(grid_i, grid_j):
            x = q.copy()
            x[i], x[j] = a, b
            pin.forwardKinematics(model, data, x)
            pin.updateGeometryPlacements(model, data, distances.geom_model, geom_data)
            for n, k in enumerate(pairs):
                closest[n] = min(closest[n], pin.computeDistance(
                    distances.geom_model, geom_data, k).min_distance)
        names = f'{model.names[first]}, {model.names[second]}'
        seen = set()
        for k in pairs:
            link_a, link_b = distances.links[k]
            if (link_a, link_b) in seen:
                continue
            group = [m for m, kk in enumerate(pairs) if distances.links[kk] == (link_a, link_b)]
            low = float(closest[group].min())
            seen.add((link_a, link_b))
            if 0.0 <= low < margin:
                found.append(SkipPair(link_a, link_b, f'near only at limits of {names} '
                                      f'({low * 1000:.1f} mm), never overlapping'))
    return found


def _apart(distance: float) -> str:
    return f'{distance * 1000:.1f} mm apart' if distance >= 0.0 else \
        f'overlapping by {-distance * 1000:.1f} mm'


def _merge(pairs: Sequence[SkipPair]) -> tuple[SkipPair, ...]:
    """One entry per link pair (the first reason), in order."""
    seen: dict[frozenset[str], SkipPair] = {}
    for pair in pairs:
        seen.setdefault(frozenset((pair.first, pair.second)), pair)
    return tuple(seen.values())


# -- the proposal --------------------------------------------------------------------------


def bare_robot(name: str, urdf: Path, srdf: Path | None = None,
               limits: Sequence[tuple[str, float, float]] = ()) -> RobotModel:
    """The robot before its feet are known: the universe frame stands in for both feet."""
    placeholder = FootSpec('universe', (-0.1, 0.1), (-0.1, 0.1))
    config = RobotConfig(name=name, urdf_path=urdf.resolve(), feet=(placeholder, placeholder),
                         base_position=(0.0, 0.0, 0.0),
                         base_orientation_xyzw=(0.0, 0.0, 0.0, 1.0), nominal_joints=(),
                         skip_pairs=(), srdf_path=srdf.resolve() if srdf else None,
                         joint_limits=tuple(limits))
    return RobotModel(config)


def propose_config(urdf: Path, out: Path, srdf: Path | None = None,
                   feet: tuple[str, str] | None = None, srdf_state: str | None = None,
                   settings: ProblemSettings | None = None) -> Proposal:
    """Guess a config for ``urdf`` (module docstring), to be written at ``out``.

    Raises:
        RobotModelError: the URDF or SRDF does not load, no feet, a sole or no standing
            posture found (one line each).

    """
    settings = settings or ProblemSettings()
    margin = settings.collision_margin
    name = urdf.stem
    unlimited = _unlimited_joints(urdf)
    limits = [(joint, *CONTINUOUS_RANGE) for joint in unlimited]
    bare = bare_robot(name, urdf, srdf, limits)
    name = str(bare.model.name) or name  # the URDF's <robot name>
    notes: list[str] = []
    if unlimited:
        notes.append(f'no limits in the URDF for {", ".join(unlimited)}: bounded to [-pi, pi] '
                     'in [limits]; write their real ranges there')
    found = feet is None
    if feet is None:
        feet = find_feet(bare)
        notes.append(f'feet: {feet[0]} and {feet[1]}, the lowest links of two mirrored chains '
                     '(--feet LEFT,RIGHT to choose others)')
    if feet[0] == feet[1]:
        raise RobotModelError(f'the two feet must be different links, got {feet[0]!r} twice')
    zero = zero_posture(bare)
    soles = (find_sole(bare, feet[0], zero), find_sole(bare, feet[1], zero))
    for sole in soles:
        notes.append(f'sole of {sole.link}: {2000 * sole.half_x:.0f} x {2000 * sole.half_y:.0f}'
                     f' mm from {sole.points} points on the lowest face of its {sole.shapes}')
    if srdf is not None and srdf_state is None and bare.srdf is not None and bare.srdf.states:
        srdf_state = next(iter(bare.srdf.states))
    config = replace(bare.config, name=name, feet=(soles[0].spec(), soles[1].spec()),
                     srdf_state=srdf_state, level_base=srdf_state is not None)
    robot = RobotModel(config)
    distances = _Distances(robot)
    zero = zero_posture(robot)
    at_zero = distances.near(zero, margin)
    if srdf_state is not None:
        nominal = robot.nominal_configuration()
        notes.append(f'nominal: the SRDF state {srdf_state!r}, the base placed so the soles '
                     'lie flat on z = 0')
    else:
        touching = {' / '.join(links) for links, _ in at_zero}
        nominal, bend, more = standing_nominal(robot, margin, touching, distances)
        notes += more
        notes.append(f'nominal: the zero posture with the knees bent {bend:g} rad, legs and '
                     'base by IK (soles flat on z = 0, COM over the middle of the soles)')
    skips = [SkipPair(a, b, f'{_apart(d)} at the zero posture') for (a, b), d in at_zero]
    skips += [SkipPair(a, b, f'{_apart(d)} at the nominal')
              for (a, b), d in distances.near(nominal, margin)]
    skips += limit_pairs(robot, distances, margin, zero)
    skip_pairs = _merge(skips)
    text = config_text(robot, urdf, out, soles, nominal, skip_pairs, srdf, srdf_state,
                       unlimited)
    return Proposal(text, soles, nominal, skip_pairs, tuple(notes), found, robot.joint_names)


def _unlimited_joints(urdf: Path) -> tuple[str, ...]:
    """The revolute joints of the URDF without limits (init bounds them to one turn).

    Raises:
        RobotModelError: the file cannot be read or parsed, or a prismatic joint has no
            limits (no range to guess).

    """
    try:
        text = urdf.read_text()
    except FileNotFoundError as exc:
        raise RobotModelError(f'URDF not found: {urdf}') from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise RobotModelError(f'cannot read URDF {urdf}: {exc}') from exc
    try:
        missing = joints_without_limits(text)
    except ElementTree.ParseError as exc:
        raise RobotModelError(f'URDF {urdf} is not well-formed XML: {exc}') from exc
    for joint, kind in missing:
        if kind == 'prismatic':
            raise RobotModelError(f'URDF {urdf}: prismatic joint {joint!r} has no limits; '
                                  'write its range (metres) in the config: '
                                  f'[limits] {joint} = [lower, upper]')
    return tuple(joint for joint, _ in missing)


def _relative(path: Path, start: Path) -> str:
    return os.path.relpath(path.resolve(), start.resolve())


def _number(value: float) -> str:
    # Below a nanometre or nanoradian is the IK's rounding: written as 0.
    return f'{value:.6g}' if abs(value) > 1e-9 else '0.0'


def config_text(robot: RobotModel, urdf: Path, out: Path, soles: Sequence[Sole],
                nominal: FloatArray, skip_pairs: Sequence[SkipPair], srdf: Path | None,
                srdf_state: str | None, unlimited: Sequence[str] = ()) -> str:
    """The commented TOML of a proposal."""
    folder = out.parent
    lines = [f'# Robot config for mpm_ros, written by mpm-config init from {urdf.name}.',
             '# Check it with: mpm-config check ' + out.name, '',
             '[robot]', f"name = '{robot.config.name}'",
             f"urdf = '{_relative(urdf, folder)}'  # relative to this file", '']
    for sole in soles:
        spec = sole.spec()
        lines += [
            f'# The sole of {sole.link}: the lowest face of its collision geometry '
            f'({sole.shapes}), {sole.points} points on it;',
            '# the frame (z out of the floor, x forward) at the centre of their bounding '
            'rectangle.',
            '[[feet]]', f"link = '{sole.link}'",
            f'offset = {{ xyz = [{", ".join(_number(v) for v in spec.offset_xyz)}], '
            f'rpy = [{", ".join(_number(v) for v in spec.offset_rpy)}] }}',
            f'sole_x = [{_number(spec.sole_x[0])}, {_number(spec.sole_x[1])}]  # metres',
            f'sole_y = [{_number(spec.sole_y[0])}, {_number(spec.sole_y[1])}]', '']
    position, orientation = nominal[:3], nominal[3:BASE_NQ]
    lines += ['# The standing nominal: the base placed so both soles lie flat on z = 0.',
              '[nominal]']
    if srdf_state is not None:
        lines.append(f"srdf_state = '{srdf_state}'  # the joints of this SRDF group state")
    else:
        lines += [f'base_position = [{", ".join(_number(v) for v in position)}]',
                  f'base_orientation_xyzw = [{", ".join(_number(v) for v in orientation)}]',
                  '', '[nominal.joints]  # radians']
        lines += [f'{name} = {_number(float(v))}' for name, v in
                  zip(robot.joint_names, nominal[BASE_NQ:])]
    lines.append('')
    if robot.continuous_defaulted or unlimited:
        lines += ["# Joint bounds over the URDF's, radians. Continuous joints are bounded to",
                  '# [-pi, pi] by default: narrow them here.', '[limits]']
        lines += [f'{name} = [-3.14159, 3.14159]  # no limits in the URDF: write its range'
                  for name in unlimited]
        lines += [f'# {name} = [-3.14159, 3.14159]' for name in robot.continuous_defaulted]
        lines.append('')
    lines += ['[collision]']
    if srdf is not None:
        lines.append(f"srdf = '{_relative(srdf, folder)}'  # its disable_collisions are skipped")
    lines.append('# Link pairs never checked (parent-child links are skipped anyway).')
    lines.append('skip_pairs = [')
    for pair in skip_pairs:
        lines.append(f"    ['{pair.first}', '{pair.second}'],  # {pair.reason}")
    lines += [']', '', '[contact]  # the defaults, written out to be changed',
              f'friction = {ContactSpec().friction}',
              f'min_normal_force = {ContactSpec().min_normal_force}  # share of the weight', '']
    return '\n'.join(lines)


# -- check ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class Finding:
    """One line of ``mpm-config check``: 'ok', 'warn' or 'fail', and what."""

    level: str
    text: str

    def line(self) -> str:
        return f'{self.level.upper():>4}  {self.text}'


def check_config(path: Path, settings: ProblemSettings | None = None) -> list[Finding]:
    """Load a config and explain it (module docstring of :mod:`mpm_ros.tools.config_tool`).

    Raises:
        RobotModelError: the config or its URDF does not load.

    """
    settings = settings or ProblemSettings()
    robot = RobotModel(load_robot_config(path))
    model = robot.model
    findings = []
    kinds: dict[str, int] = {}
    for geom in robot.collision_model.geometryObjects:
        kind = 'mesh' if isinstance(geom.geometry, coal.ConvexBase) else \
            type(geom.geometry).__name__.lower()
        kinds[kind] = kinds.get(kind, 0) + 1
    summary = ', '.join(f'{n} {k}' for k, n in sorted(kinds.items()))
    findings.append(Finding('ok', f'{robot.config.name}: {robot.total_mass:.1f} kg, '
                                  f'{len(robot.joint_names)} joints, '
                                  f'{len(robot.collision_model.geometryObjects)} collision '
                                  f'shapes ({summary}; {robot.meshes_converted} meshes as '
                                  f'convex hulls), {len(robot.self_collision_pairs)} self pairs '
                                  f'checked, {len(robot.skip_pairs)} skipped'))
    if not robot.collision_model.geometryObjects:
        findings.append(Finding('warn', 'no collision geometry: no pair is checked'))
    for name in robot.continuous_defaulted:
        findings.append(Finding('warn', f'continuous joint {name!r} bounded to [-pi, pi] by '
                                        f'default (set [limits] {name} = [lower, upper])'))
    zero_range = [n for n, lo, hi in zip(robot.joint_names, robot.lower, robot.upper)
                  if hi - lo < 1e-6]
    for name in zero_range:
        findings.append(Finding('warn', f'joint {name!r} has an empty range'))
    q = robot.nominal_configuration()
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    q[2] -= float(np.mean([data.oMf[f].translation[2] for f in robot.foot_frame_ids]))
    pin.framesForwardKinematics(model, data, q)
    flat = True
    for foot, frame in zip(robot.config.feet, robot.foot_frame_ids):
        placement = data.oMf[frame]
        tilt = math.degrees(math.acos(max(-1.0, min(1.0, float(placement.rotation[2, 2])))))
        height = float(placement.translation[2])
        ok = tilt <= math.degrees(settings.nominal_foot_tolerance) and \
            abs(height) <= settings.nominal_foot_tolerance
        flat &= ok
        length, width = foot.sole_x[1] - foot.sole_x[0], foot.sole_y[1] - foot.sole_y[0]
        findings.append(Finding('ok' if ok else 'fail',
                                f'sole {foot.frame}: {1000 * length:.0f} x {1000 * width:.0f} mm, '
                                f'{height * 1000:+.1f} mm off z = 0, tilted {tilt:.2f} deg at '
                                'the nominal'))
    try:
        problem = PostureProblem(robot, settings=settings)
    except InfeasibleNominalError as exc:
        findings.append(Finding('fail', f'nominal: {exc}'))
        return findings
    except MpmError as exc:
        findings.append(Finding('fail', f'problem: {exc}'))
        return findings
    kin = problem.kinematics.at(problem.nominal_x, derivatives=True)
    com = problem.support.com_margin(kin)
    findings.append(Finding('ok' if com >= settings.com_margin else 'warn',
                            f'nominal COM {com * 1000:.0f} mm inside the support polygon '
                            f'(the problem keeps {settings.com_margin * 1000:.0f} mm)'))
    torque = problem.static_torque.evaluate(kin)
    findings.append(Finding('ok', f'nominal holdable (the wrench QP): cost '
                                  f'{problem.cost(problem.nominal_x):.1f} (N·m)², max |tau| '
                                  f'{float(np.abs(torque.torques).max(initial=0.0)):.1f} N·m'))
    distances = problem.distances(problem.nominal_x)
    near = np.flatnonzero(distances < settings.collision_margin)
    for k in near[np.argsort(distances[near])]:
        findings.append(Finding('warn', f'{problem.collisions.labels[k]}: '
                                        f'{distances[k] * 1000:.1f} mm apart at the nominal, '
                                        f'within the {settings.collision_margin * 1000:.0f} mm '
                                        'margin (skip the pair if they touch by design)'))
    if not near.size:
        findings.append(Finding('ok', f'no pair within the {settings.collision_margin * 1000:.0f}'
                                      ' mm margin at the nominal'))
    return findings
