"""Signed distances keep their margin: margin − d_k(q) <= 0 on the closest checked pairs.

The checked pairs are the robot's self pairs (unless switched off) and every robot geometry
against every obstacle. Each linearization keeps a fixed number of rows (the SQP's QP has a
fixed sparsity pattern): the pairs within margin + activation distance, the closest first, up
to ``max_active_pairs``; unused rows hold :data:`INACTIVE_ROW`. A bounding-sphere test discards
far pairs before any exact query.
"""

from __future__ import annotations

from collections.abc import Sequence
import warnings

import coal
import numpy as np
import numpy.typing as npt
import pinocchio as pin

from mpm_ros.core.kinematics import Kinematics
from mpm_ros.core.obstacles import Obstacle
from mpm_ros.core.robot import RobotModel
from mpm_ros.core.types import FloatArray

INACTIVE_ROW = -1.0
OBSTACLE_PREFIX = 'obstacle:'


def collision_geometry(robot: RobotModel, obstacles: Sequence[Obstacle],
                       self_collision: bool) -> tuple[pin.GeometryModel, list[tuple[int, int]]]:
    """The robot's collision model with the obstacles added, and the pairs to check."""
    geom_model = robot.collision_model.copy()
    robot_geoms = len(geom_model.geometryObjects)
    pairs = list(robot.self_collision_pairs) if self_collision else []
    for obstacle in obstacles:
        obj = pin.GeometryObject(f'{OBSTACLE_PREFIX}{obstacle.name}', 0, 0,
                                 obstacle.placement(), obstacle.geometry())
        gid = geom_model.addGeometryObject(obj)
        # Obstacles sit on the universe joint, the floating base's parent: pair them with
        # every robot geometry explicitly rather than through a parent-child filter.
        pairs.extend((g, gid) for g in range(robot_geoms))
    geom_model.removeAllCollisionPairs()
    for a, b in pairs:
        geom_model.addCollisionPair(pin.CollisionPair(a, b))
    return geom_model, pairs


class Collisions:
    """The collision rows of the problem and the distance queries behind them."""

    def __init__(self, model: pin.Model, geom_model: pin.GeometryModel,
                 pairs: Sequence[tuple[int, int]], margin: float, activation_distance: float,
                 max_active_pairs: int) -> None:
        """Check ``pairs`` of ``geom_model`` (its collision pairs, in that order).

        Args:
            model: the robot's kinematic model.
            geom_model: the collision geometry, obstacles included.
            pairs: the geometry index pairs, as added to ``geom_model``.
            margin: the signed distance kept on every pair, metres.
            activation_distance: pairs closer than margin + this are linearized, metres.
            max_active_pairs: cap on linearized pairs (the closest are kept).

        """
        self.model = model
        self.geom_model = geom_model
        self.margin = margin
        self.activation_distance = activation_distance
        self.max_active_pairs = max_active_pairs
        self._geom_data = pin.GeometryData(geom_model)
        for request in self._geom_data.distanceRequests:
            request.enable_signed_distance = True
            # Repeatable distances: no GJK guess carried over from the previous query.
            request.gjk_initial_guess = coal.GJKInitialGuess.DefaultGuess
            with warnings.catch_warnings():
                # Deprecated in coal 3, but still defaults to True and still overrides the
                # initial-guess setting: switched off explicitly, or results drift by ~1e-7.
                warnings.simplefilter('ignore', DeprecationWarning)
                request.enable_cached_gjk_guess = False
            # 1e-6 m (the default) makes distance differences noisy; below 1e-8 GJK can fail.
            request.gjk_tolerance = 1e-7
            request.epa_tolerance = 1e-7
        objects = geom_model.geometryObjects
        self.pairs = np.array(pairs, dtype=int).reshape(-1, 2)
        self._pair_joints = np.array(
            [[objects[a].parentJoint, objects[b].parentJoint] for a, b in pairs],
            dtype=int).reshape(-1, 2)
        self.labels = [self._label(a) + ' / ' + self._label(b) for a, b in pairs]
        centers, radii = [], []
        for geom in objects:
            geom.geometry.computeLocalAABB()
            centers.append(np.asarray(geom.geometry.aabb_center, dtype=float).copy())
            radii.append(float(geom.geometry.aabb_radius))
        self._geom_centers = centers
        radius = np.array(radii)
        self._pair_radii = radius[self.pairs[:, 0]] + radius[self.pairs[:, 1]] if pairs else \
            np.zeros(0)
        # Row j: the velocity columns that move joint j (its support chain); universe: none.
        masks = np.zeros((model.njoints, model.nv))
        for joint in range(1, model.njoints):
            for ancestor in model.supports[joint]:
                if ancestor > 0:
                    start = model.idx_vs[ancestor]
                    masks[joint, start:start + model.nvs[ancestor]] = 1.0
        self._support_masks = masks

    def _label(self, gid: int) -> str:
        geom = self.geom_model.geometryObjects[gid]
        if geom.name.startswith(OBSTACLE_PREFIX):
            return f"obstacle '{geom.name.removeprefix(OBSTACLE_PREFIX)}'"
        return str(self.model.frames[geom.parentFrame].name)

    @property
    def dim(self) -> int:
        """``max_active_pairs`` rows, whatever the number of pairs near contact."""
        return self.max_active_pairs

    def _place(self, kin: Kinematics) -> None:
        """Put the query geometries where ``kin`` has them (one copy of the whole vector)."""
        self._geom_data.oMg = kin.geometry_placements

    def distances(self, kin: Kinematics) -> FloatArray:
        """Signed distances of every checked pair, metres."""
        self._place(kin)
        pin.computeDistances(self.geom_model, self._geom_data)
        return np.array([r.min_distance for r in self._geom_data.distanceResults])

    def near_pairs(self, kin: Kinematics) -> tuple[npt.NDArray[np.intp], FloatArray,
                                                   list[coal.DistanceResult]]:
        """Pairs within margin + activation distance: (pair indices, distances, results).

        The closest ``max_active_pairs`` at most; each pair that passes the bounding-sphere
        test gets one exact signed-distance query.
        """
        oMg = kin.geometry_placements
        centers = np.array([oMg[g].act(c) for g, c in enumerate(self._geom_centers)])
        gap = np.linalg.norm(centers[self.pairs[:, 0]] - centers[self.pairs[:, 1]], axis=1)
        gap -= self._pair_radii
        reach = self.margin + self.activation_distance
        candidates = np.flatnonzero(gap < reach)
        self._place(kin)
        results = [pin.computeDistance(self.geom_model, self._geom_data, int(k))
                   for k in candidates]
        dist = np.array([r.min_distance for r in results])
        keep = np.flatnonzero(dist < reach)
        if keep.size > self.max_active_pairs:
            keep = keep[np.argsort(dist[keep])[:self.max_active_pairs]]
        return candidates[keep], dist[keep], [results[i] for i in keep]

    def distance_gradients(self, kin: Kinematics, pairs: npt.NDArray[np.intp],
                           results: Sequence[coal.DistanceResult]) -> FloatArray:
        """∂d/∂v = nᵀ (J_b(p_b) − J_a(p_a)) per pair, n from a to b.

        With the world-frame joint Jacobians (spatial velocity at the world origin, columns of
        each joint's support), a point p moves at v_p = v_O + ω × p, so
        nᵀ v_p = nᵀ J_lin + (p × n)ᵀ J_ang on the support columns.
        """
        jac = kin.world_jacobians()
        normals = np.array([r.normal for r in results])
        grads = np.zeros((len(results), self.model.nv))
        for side, sign in ((0, -1.0), (1, 1.0)):
            points = np.array([r.getNearestPoint1() if side == 0 else r.getNearestPoint2()
                               for r in results])
            rows = normals @ jac[:3] + np.cross(points, normals) @ jac[3:]
            grads += sign * rows * self._support_masks[self._pair_joints[pairs, side]]
        return grads

    def values(self, kin: Kinematics) -> FloatArray:
        """Margin − d_k on the closest pairs, then :data:`INACTIVE_ROW` (metres)."""
        values = np.full(self.max_active_pairs, INACTIVE_ROW)
        if len(self.pairs):
            near, dist, _ = self.near_pairs(kin)
            values[:near.size] = self.margin - dist
        return values

    def linearize(self, kin: Kinematics) -> tuple[FloatArray, FloatArray]:
        """The rows and −∂d_k/∂v (zero rows where inactive)."""
        values = np.full(self.max_active_pairs, INACTIVE_ROW)
        jacobian = np.zeros((self.max_active_pairs, self.model.nv))
        if not len(self.pairs):
            return values, jacobian
        near, dist, results = self.near_pairs(kin)
        values[:near.size] = self.margin - dist
        if near.size:
            jacobian[:near.size] = -self.distance_gradients(kin, near, results)
        return values, jacobian
