"""The posture problem (paper eq. 1) on a floating-base robot standing on two feet.

Decision variable: the whole configuration q (floating base + joints); steps dx live in the
tangent space (nv = 6 + n_joints), so the base quaternion never needs a norm constraint.

    optimize  f(q) = Σ_i τ_i(q)²          (actuated joints, static torques, (N·m)²)
    subject to  lower <= q_joints <= upper
                log6(T_f⁻¹ · oMf(q)) = 0        for both feet f (6D pose equalities)
                A c_xy(q) <= b − com_margin     (COM ground projection in the support polygon)
                d_k(q) >= collision_margin      (signed distance, self pairs and obstacles)

Cost modes:
    * ``contact`` (default): τ = S (g(q) − J_c(q)ᵀ λ*) where the feet wrenches λ* ∈ R¹² minimize
      Σ τ² subject to the floating-base equilibrium B (g − J_cᵀ λ) = 0. With w = [ν; 2τ] (ν the
      multipliers of the equilibrium), the envelope theorem gives the exact gradient
      ∇f = (∂r/∂q)ᵀ w, r(q, λ) = g(q) − J_c(q)ᵀ λ at fixed λ = λ* (pinocchio's static-torque
      derivatives).
    * ``gravity``: τ = S g(q), contacts ignored (TrajOpt's humanoid ``static_torque`` term).

Internally the cost is divided by ``cost_scale`` = (m g · 0.1 m)² so that the SQP's penalties and
tolerances are robot independent; every reported cost is in (N·m)².
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
import logging
import math
from typing import Literal
import warnings

import coal
import numpy as np
import numpy.typing as npt
import pinocchio as pin

from mpm_ros.core.errors import (
    ConfigError,
    InfeasibleNominalError,
    InvalidInputError,
    choices_message,
)
from mpm_ros.core.minima import reduced_flat_directions
from mpm_ros.core.obstacles import Obstacle
from mpm_ros.core.robot import RobotModel, load_robot_config
from mpm_ros.core.sqp import Evaluation, Linearization
from mpm_ros.core.types import FloatArray

CostMode = Literal['contact', 'gravity']
COST_MODES = ('contact', 'gravity')
GRAVITY = 9.81
INACTIVE_ROW = -1.0
logger = logging.getLogger('mpm_ros')


@dataclass(frozen=True)
class ProblemSettings:
    """Constraints and cost of the posture problem.

    Attributes:
        cost: 'contact' or 'gravity' (module docstring).
        collision_margin: signed distance the optimizer keeps on every checked pair, metres.
        com_margin: distance the COM projection keeps inside the support polygon, metres.
        self_collision: check robot-robot pairs (obstacle pairs are always checked).
        activation_distance: pairs closer than margin + this are linearized each iteration, m.
        max_active_pairs: cap on linearized pairs per iteration (the closest are kept).
        foot_position_tolerance: feasibility check on each foot's position error, metres.
        foot_rotation_tolerance: feasibility check on each foot's rotation error, radians.
        nominal_foot_tolerance: how far off the ground / tilted (m, rad) a nominal foot may be.

    """

    cost: CostMode = 'contact'
    collision_margin: float = 0.01
    com_margin: float = 0.02
    self_collision: bool = True
    activation_distance: float = 0.08
    max_active_pairs: int = 16
    foot_position_tolerance: float = 1e-3
    foot_rotation_tolerance: float = 0.01
    nominal_foot_tolerance: float = 0.02

    def __post_init__(self) -> None:
        """Refuse unknown cost modes and out-of-range margins."""
        if self.cost not in COST_MODES:
            raise ConfigError(choices_message('cost mode', self.cost, COST_MODES))
        for name in ('collision_margin', 'com_margin'):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 <= value <= 0.5):
                raise ConfigError(f'{name} must be in [0, 0.5] m, got {value!r}')
        if not (math.isfinite(self.activation_distance) and self.activation_distance > 0):
            raise ConfigError('activation_distance must be > 0 m')
        if self.max_active_pairs < 1:
            raise ConfigError('max_active_pairs must be >= 1')


@dataclass(frozen=True)
class Feasibility:
    """The nonlinear check of a final posture (what ``feasible`` means)."""

    feasible: bool
    within_limits: bool
    foot_position_errors: tuple[float, float]
    foot_rotation_errors: tuple[float, float]
    com_margin: float
    min_distance: float
    closest_pair: str


@dataclass(frozen=True)
class Posture:
    """A posture, as reported to users (JSON, ROS messages).

    ``foot_normal_forces`` (N) and ``cop_margins`` (m, distance of each foot's centre of
    pressure inside its sole rectangle, negative outside, None when the foot pulls) describe the
    torque-minimizing feet wrenches of the contact cost; they are not constraints of the
    problem (the wrench distribution is an equality-constrained least squares), so they are
    reported for users to judge, and empty in the gravity mode.
    """

    cost: float
    joint_names: tuple[str, ...]
    positions: tuple[float, ...]
    base_position: tuple[float, float, float]
    base_orientation_xyzw: tuple[float, float, float, float]
    torques: tuple[float, ...]
    min_distance: float
    com_margin: float
    foot_errors: tuple[tuple[float, float], ...]
    feasible: bool
    foot_normal_forces: tuple[float | None, ...] = ()
    cop_margins: tuple[float | None, ...] = ()

    def to_json(self) -> dict[str, object]:
        """The JSON object of the CLI output (``P`` in the README)."""
        return {
            'cost': self.cost, 'joint_names': list(self.joint_names),
            'positions': list(self.positions), 'base_position': list(self.base_position),
            'base_orientation_xyzw': list(self.base_orientation_xyzw),
            'torques': list(self.torques), 'min_distance': self.min_distance,
            'com_margin': self.com_margin,
            'foot_errors': [{'position_m': p, 'rotation_rad': r} for p, r in self.foot_errors],
            'feasible': self.feasible,
            'foot_normal_forces_n': list(self.foot_normal_forces),
            'cop_margins_m': list(self.cop_margins),
        }


def convex_hull_2d(points: FloatArray) -> FloatArray:
    """Counter-clockwise convex hull of 2D points (Andrew's monotone chain)."""
    pts = sorted({(float(x), float(y)) for x, y in points})

    def cross(o: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list[tuple[float, float]] = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    upper: list[tuple[float, float]] = []
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1])


def halfplanes(hull: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Outward unit normals A and offsets b with A p <= b inside a counter-clockwise hull."""
    edges = np.roll(hull, -1, axis=0) - hull
    normals = np.stack([edges[:, 1], -edges[:, 0]], axis=1)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return normals, np.einsum('ij,ij->i', normals, hull)


@dataclass
class _Kinematics:
    """Shared intermediate values at one q."""

    q: FloatArray
    foot_errors: list[FloatArray] = field(default_factory=list)
    foot_local: list[pin.SE3] = field(default_factory=list)
    foot_jacobians: list[FloatArray] = field(default_factory=list)


class PostureProblem:
    """Constraints, cost and checks of one posture problem (a robot, a nominal, obstacles).

    Implements the :class:`mpm_ros.core.sqp.SqpProblem` protocol and what the search strategies
    need.
    """

    def __init__(
        self,
        robot: RobotModel,
        nominal_joints: Mapping[str, float] | None = None,
        obstacles: Sequence[Obstacle] = (),
        settings: ProblemSettings | None = None,
    ) -> None:
        """Build the problem; the nominal posture is the config's, overridden by name.

        Raises:
            InvalidInputError: unknown joint names, NaN/inf values, duplicate obstacle names.
            InfeasibleNominalError: the nominal puts a foot off the ground or tilted, or is in
                collision (the message names the pair or obstacle).

        """
        self.robot = robot
        self.settings = settings or ProblemSettings()
        self.model = robot.model
        self.data = self.model.createData()
        self.warnings: list[str] = []
        self.obstacles = tuple(obstacles)
        names = [o.name for o in self.obstacles]
        if len(set(names)) != len(names):
            raise InvalidInputError(f'obstacle names must be unique, got {names}')
        self.cost_scale = (robot.total_mass * GRAVITY * 0.1) ** 2
        self.cost_resolution = 1e-6 * self.cost_scale
        self.joint_names = robot.joint_names
        self.lower = robot.lower
        self.upper = robot.upper
        self._foot_ids = robot.foot_frame_ids
        self._foot_parent_joints = [self.model.frames[f].parentJoint for f in self._foot_ids]
        self._foot_in_joint = [self.model.frames[f].placement for f in self._foot_ids]
        self._setup_collisions()
        self.nominal_q = self._nominal(nominal_joints)
        self.foot_targets = self._foot_targets(self.nominal_q)
        corners = [(target.act(c))[:2] for target, foot in zip(self.foot_targets,
                   robot.config.feet) for c in foot.corners()]
        self.support_hull = convex_hull_2d(np.array(corners))
        self._com_normals, self._com_offsets = halfplanes(self.support_hull)
        self._check_nominal_collisions()

    # -- set-up ---------------------------------------------------------------------------

    def _setup_collisions(self) -> None:
        robot = self.robot
        geom_model = robot.collision_model.copy()
        robot_geoms = len(geom_model.geometryObjects)
        pairs = list(robot.self_collision_pairs) if self.settings.self_collision else []
        for obstacle in self.obstacles:
            obj = pin.GeometryObject(f'obstacle:{obstacle.name}', 0, 0, obstacle.placement(),
                                     obstacle.geometry())
            gid = geom_model.addGeometryObject(obj)
            # Obstacles sit on the universe joint, the floating base's parent: pair them with
            # every robot geometry explicitly rather than through a parent-child filter.
            pairs.extend((g, gid) for g in range(robot_geoms))
        geom_model.removeAllCollisionPairs()
        for a, b in pairs:
            geom_model.addCollisionPair(pin.CollisionPair(a, b))
        self.geom_model = geom_model
        self.geom_data = pin.GeometryData(geom_model)
        for request in self.geom_data.distanceRequests:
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
        self._pairs = np.array(pairs, dtype=int).reshape(-1, 2)
        self._pair_joints = np.array(
            [[geom_model.geometryObjects[a].parentJoint, geom_model.geometryObjects[b].parentJoint]
             for a, b in pairs], dtype=int).reshape(-1, 2)
        self._pair_labels = [self._geom_label(a) + ' / ' + self._geom_label(b) for a, b in pairs]
        centers, radii = [], []
        for geom in geom_model.geometryObjects:
            geom.geometry.computeLocalAABB()
            centers.append(np.asarray(geom.geometry.aabb_center, dtype=float).copy())
            radii.append(float(geom.geometry.aabb_radius))
        self._geom_centers = centers
        radius = np.array(radii)
        self._pair_radii = radius[self._pairs[:, 0]] + radius[self._pairs[:, 1]] if pairs else \
            np.zeros(0)
        # Row j: the velocity columns that move joint j (its support chain); universe: none.
        model = self.model
        masks = np.zeros((model.njoints, model.nv))
        for joint in range(1, model.njoints):
            for ancestor in model.supports[joint]:
                if ancestor > 0:
                    start = model.idx_vs[ancestor]
                    masks[joint, start:start + model.nvs[ancestor]] = 1.0
        self._support_masks = masks

    def _geom_label(self, gid: int) -> str:
        geom = self.geom_model.geometryObjects[gid]
        if geom.name.startswith('obstacle:'):
            return f"obstacle '{geom.name.removeprefix('obstacle:')}'"
        return str(self.model.frames[geom.parentFrame].name)

    def _nominal(self, nominal_joints: Mapping[str, float] | None) -> FloatArray:
        q = self.robot.nominal_configuration()
        if nominal_joints:
            index = self.robot.joint_index
            for name, value in nominal_joints.items():
                if name not in index:
                    raise InvalidInputError(
                        choices_message('joint in the nominal posture', name, self.joint_names))
                if not math.isfinite(value):
                    raise InvalidInputError(f'nominal joint {name!r} is {value}, not finite')
                q[7 + index[name]] = value
        joints = q[7:]
        clamped = np.clip(joints, self.lower, self.upper)
        for i in np.flatnonzero(np.abs(clamped - joints) > 0):
            message = (f'nominal joint {self.joint_names[i]!r} = {joints[i]:.4f} rad is outside '
                       f'[{self.lower[i]:.4f}, {self.upper[i]:.4f}]; clamped')
            self.warnings.append(message)
            logger.warning(message)
        q[7:] = clamped
        # Seat the robot: move the base vertically so the feet rest on z = 0 on average.
        pin.framesForwardKinematics(self.model, self.data, q)
        heights = [self.data.oMf[f].translation[2] for f in self._foot_ids]
        q[2] -= float(np.mean(heights))
        pin.framesForwardKinematics(self.model, self.data, q)
        tol = self.settings.nominal_foot_tolerance
        for foot, fid in zip(self.robot.config.feet, self._foot_ids):
            placement = self.data.oMf[fid]
            height = float(placement.translation[2])
            tilt = float(math.acos(max(-1.0, min(1.0, placement.rotation[2, 2]))))
            if abs(height) > tol or tilt > tol:
                raise InfeasibleNominalError(
                    f'the nominal posture puts foot {foot.frame!r} {height:+.3f} m off the ground '
                    f'and tilted {tilt:.3f} rad; both feet must rest flat on z = 0 (tolerance '
                    f'{tol} m / rad)')
        return q

    def _foot_targets(self, q: FloatArray) -> list[pin.SE3]:
        pin.framesForwardKinematics(self.model, self.data, q)
        targets = []
        for fid in self._foot_ids:
            placement = self.data.oMf[fid]
            x_axis = placement.rotation[:, 0]
            yaw = math.atan2(x_axis[1], x_axis[0])
            position = np.array([placement.translation[0], placement.translation[1], 0.0])
            targets.append(pin.SE3(pin.utils.rpyToMatrix(0.0, 0.0, yaw), position))
        return targets

    def _check_nominal_collisions(self) -> None:
        distances = self.distances(self.nominal_q)
        if distances.size and distances.min() < 0.0:
            worst = int(np.argmin(distances))
            raise InfeasibleNominalError(
                f'the nominal posture is in collision: {self._pair_labels[worst]} penetrate by '
                f'{-distances[worst] * 1000:.1f} mm')

    # -- SqpProblem protocol --------------------------------------------------------------

    @property
    def tangent_dim(self) -> int:
        """nv: 6 base coordinates then one per joint."""
        return int(self.model.nv)

    @property
    def eq_dim(self) -> int:
        """Two 6D foot poses."""
        return 12

    @property
    def ineq_dim(self) -> int:
        """Support-polygon edges, then the linearized collision pairs (padded)."""
        return len(self._com_offsets) + self.settings.max_active_pairs

    def step_bounds(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Joint limits as bounds on dx; the base is free."""
        lower = np.full(self.tangent_dim, -np.inf)
        upper = np.full(self.tangent_dim, np.inf)
        lower[6:] = self.lower - x[7:]
        upper[6:] = self.upper - x[7:]
        return lower, upper

    def integrate(self, x: FloatArray, dx: FloatArray) -> FloatArray:
        """X ⊕ dx on the floating-base configuration manifold, joints kept within limits.

        The QP honours the limits only to its tolerance; clipping is the exact projection.
        """
        out = np.asarray(pin.integrate(self.model, x, dx))
        np.clip(out[7:], self.lower, self.upper, out=out[7:])
        return out

    def linearize(self, x: FloatArray, with_hessian: bool) -> Linearization:
        """Values and exact first derivatives at x (see the module docstring)."""
        kin = self._kinematics(x, jacobians=True)
        eq = np.concatenate(kin.foot_errors)
        eq_jac = np.vstack([pin.Jlog6(m) @ j for m, j in zip(kin.foot_local, kin.foot_jacobians)])
        cost, grad, tau_jac = self._cost(kin, derivatives=True)
        assert grad is not None and tau_jac is not None
        hessian = 2.0 * tau_jac.T @ tau_jac / self.cost_scale if with_hessian else None
        com_vals, com_jac = self._com_rows(x, jacobian=True)
        col_vals, col_jac = self._collision_rows(jacobian=True)
        assert com_jac is not None and col_jac is not None
        return Linearization(
            cost=cost / self.cost_scale, gradient=grad / self.cost_scale, hessian=hessian,
            eq=eq, eq_jacobian=eq_jac,
            ineq=np.concatenate([com_vals, col_vals]),
            ineq_jacobian=np.vstack([com_jac, col_jac]))

    def evaluate(self, x: FloatArray) -> Evaluation:
        """Values at x (cost scaled, constraints in metres and radians)."""
        kin = self._kinematics(x, jacobians=self.settings.cost == 'contact')
        cost, _, _ = self._cost(kin, derivatives=False)
        com_vals, _ = self._com_rows(x, jacobian=False)
        col_vals, _ = self._collision_rows(jacobian=False)
        return Evaluation(cost=cost / self.cost_scale, eq=np.concatenate(kin.foot_errors),
                          ineq=np.concatenate([com_vals, col_vals]))

    # -- pieces ---------------------------------------------------------------------------

    def _kinematics(self, q: FloatArray, jacobians: bool) -> _Kinematics:
        model, data = self.model, self.data
        if jacobians:
            pin.computeJointJacobians(model, data, q)
        else:
            pin.forwardKinematics(model, data, q)
        pin.updateFramePlacements(model, data)
        pin.updateGeometryPlacements(model, data, self.geom_model, self.geom_data)
        kin = _Kinematics(q=q)
        for fid, target in zip(self._foot_ids, self.foot_targets):
            local = target.actInv(data.oMf[fid])
            kin.foot_local.append(local)
            kin.foot_errors.append(np.asarray(pin.log6(local).vector))
            if jacobians:
                kin.foot_jacobians.append(
                    pin.getFrameJacobian(model, data, fid, pin.ReferenceFrame.LOCAL))
        return kin

    def _cost(self, kin: _Kinematics,
              derivatives: bool) -> tuple[float, FloatArray | None, FloatArray | None]:
        """Unscaled cost, its gradient and the static-torque Jacobian ∂τ/∂q (λ fixed)."""
        model, data, q = self.model, self.data, kin.q
        gravity = np.asarray(pin.computeGeneralizedGravity(model, data, q))
        if self.settings.cost == 'gravity':
            tau = gravity[6:]
            cost = float(tau @ tau)
            if not derivatives:
                return cost, None, None
            dg = np.asarray(pin.computeGeneralizedGravityDerivatives(model, data, q))
            tau_jac = dg[6:]
            return cost, 2.0 * tau_jac.T @ tau, tau_jac
        wrenches, multipliers = self._contact_wrenches(gravity, kin.foot_jacobians)
        jc = np.vstack(kin.foot_jacobians)
        residual = gravity - jc.T @ wrenches
        tau = residual[6:]
        cost = float(tau @ tau)
        if not derivatives:
            return cost, None, None
        fext = self._joint_forces(wrenches)
        dr = np.asarray(pin.computeStaticTorqueDerivatives(model, data, q, fext))
        weights = np.concatenate([multipliers, 2.0 * tau])
        return cost, dr.T @ weights, dr[6:]

    def _contact_wrenches(self, gravity: FloatArray,
                          foot_jacobians: list[FloatArray]) -> tuple[FloatArray, FloatArray]:
        """Feet wrenches λ (LOCAL frames) minimizing Σ τ² under the base equilibrium, and ν.

        KKT of  min ‖g_a − J_aᵀ λ‖²  s.t.  J_bᵀ λ = g_b :
            [2 J_a J_aᵀ   −J_b] [λ]   [2 J_a g_a]
            [J_bᵀ          0  ] [ν] = [g_b      ]
        """
        jc = np.vstack(foot_jacobians)
        jb, ja = jc[:, :6], jc[:, 6:]
        n_l = jc.shape[0]
        kkt = np.zeros((n_l + 6, n_l + 6))
        kkt[:n_l, :n_l] = 2.0 * ja @ ja.T
        kkt[:n_l, n_l:] = -jb
        kkt[n_l:, :n_l] = jb.T
        rhs = np.concatenate([2.0 * ja @ gravity[6:], gravity[:6]])
        try:
            sol = np.linalg.solve(kkt, rhs)
        except np.linalg.LinAlgError:
            sol = np.linalg.lstsq(kkt, rhs, rcond=None)[0]
        return sol[:n_l], sol[n_l:]

    def _joint_forces(self, wrenches: FloatArray) -> list[pin.Force]:
        fext = [pin.Force.Zero() for _ in range(self.model.njoints)]
        for k, (joint, placement) in enumerate(zip(self._foot_parent_joints,
                                                   self._foot_in_joint)):
            wrench = pin.Force(wrenches[6 * k:6 * k + 3], wrenches[6 * k + 3:6 * k + 6])
            fext[joint] = fext[joint] + placement.act(wrench)
        return fext

    def _com_rows(self, q: FloatArray,
                  jacobian: bool) -> tuple[FloatArray, FloatArray | None]:
        """A c_xy − (b − margin) <= 0; uses the kinematics already computed at q."""
        if jacobian:
            jcom = np.asarray(pin.jacobianCenterOfMass(self.model, self.data, q))
            com = np.asarray(self.data.com[0])
        else:
            com = np.asarray(pin.centerOfMass(self.model, self.data, q, False))
        values = self._com_normals @ com[:2] - (self._com_offsets - self.settings.com_margin)
        if not jacobian:
            return values, None
        return values, self._com_normals @ jcom[:2]

    def distances(self, q: FloatArray) -> FloatArray:
        """Signed distances of every checked pair at q, metres."""
        pin.updateGeometryPlacements(self.model, self.data, self.geom_model, self.geom_data, q)
        pin.computeDistances(self.geom_model, self.geom_data)
        return np.array([r.min_distance for r in self.geom_data.distanceResults])

    def _near_pairs(self) -> tuple[npt.NDArray[np.intp], FloatArray, list[coal.DistanceResult]]:
        """Pairs within margin + activation distance: (pair indices, distances, results).

        A bounding-sphere test discards far pairs before any exact query (placements must be
        up to date); each remaining pair gets one exact signed-distance query.
        """
        oMg = self.geom_data.oMg
        centers = np.array([oMg[g].act(c) for g, c in enumerate(self._geom_centers)])
        gap = np.linalg.norm(centers[self._pairs[:, 0]] - centers[self._pairs[:, 1]], axis=1)
        gap -= self._pair_radii
        reach = self.settings.collision_margin + self.settings.activation_distance
        candidates = np.flatnonzero(gap < reach)
        results = [pin.computeDistance(self.geom_model, self.geom_data, int(k))
                   for k in candidates]
        dist = np.array([r.min_distance for r in results])
        keep = np.flatnonzero(dist < reach)
        k_max = self.settings.max_active_pairs
        if keep.size > k_max:
            keep = keep[np.argsort(dist[keep])[:k_max]]
        return candidates[keep], dist[keep], [results[i] for i in keep]

    def _collision_rows(self, jacobian: bool) -> tuple[FloatArray, FloatArray | None]:
        """Margin − d_k − ∇d_k·dx <= 0 for the closest pairs (placements already updated)."""
        k_max = self.settings.max_active_pairs
        values = np.full(k_max, INACTIVE_ROW)
        jac = np.zeros((k_max, self.tangent_dim)) if jacobian else None
        if not len(self._pairs):
            return values, jac
        near, dist, results = self._near_pairs()
        values[:near.size] = self.settings.collision_margin - dist
        if jac is not None and near.size:
            jac[:near.size] = -self._distance_gradients(near, results)
        return values, jac

    def _distance_gradients(self, pairs: npt.NDArray[np.intp],
                            results: list[coal.DistanceResult]) -> FloatArray:
        """∂d/∂v = nᵀ (J_b(p_b) − J_a(p_a)) per pair, n from a to b.

        With the world-frame joint Jacobians (spatial velocity at the world origin, columns of
        each joint's support), a point p moves at v_p = v_O + ω × p, so
        nᵀ v_p = nᵀ J_lin + (p × n)ᵀ J_ang on the support columns.
        """
        jac = np.asarray(self.data.J)
        normals = np.array([r.normal for r in results])
        grads = np.zeros((len(results), self.tangent_dim))
        for side, sign in ((0, -1.0), (1, 1.0)):
            points = np.array([r.getNearestPoint1() if side == 0 else r.getNearestPoint2()
                               for r in results])
            rows = normals @ jac[:3] + np.cross(points, normals) @ jac[3:]
            grads += sign * rows * self._support_masks[self._pair_joints[pairs, side]]
        return grads

    # -- results --------------------------------------------------------------------------

    def cost(self, q: FloatArray) -> float:
        """f(q) in (N·m)²."""
        kin = self._kinematics(q, jacobians=self.settings.cost == 'contact')
        return self._cost(kin, derivatives=False)[0]

    def torques(self, q: FloatArray) -> FloatArray:
        """Static actuated-joint torques at q (N·m) under the configured cost mode."""
        kin = self._kinematics(q, jacobians=True)
        gravity = np.asarray(pin.computeGeneralizedGravity(self.model, self.data, q))
        if self.settings.cost == 'gravity':
            return gravity[6:]
        wrenches, _ = self._contact_wrenches(gravity, kin.foot_jacobians)
        return (gravity - np.vstack(kin.foot_jacobians).T @ wrenches)[6:]

    def check(self, q: FloatArray) -> Feasibility:
        """The nonlinear feasibility check of the issue: limits, feet, COM, distances >= 0."""
        tol = 1e-9
        within = bool(np.all(q[7:] >= self.lower - tol) and np.all(q[7:] <= self.upper + tol))
        pin.framesForwardKinematics(self.model, self.data, q)
        pos_err, rot_err = [], []
        for fid, target in zip(self._foot_ids, self.foot_targets):
            placement = self.data.oMf[fid]
            pos_err.append(float(np.linalg.norm(placement.translation - target.translation)))
            rot_err.append(float(np.linalg.norm(
                pin.log3(target.rotation.T @ placement.rotation))))
        com = np.asarray(pin.centerOfMass(self.model, self.data, q, False))
        com_margin = float(np.min(self._com_offsets - self._com_normals @ com[:2]))
        dist = self.distances(q)
        min_distance = float(dist.min()) if dist.size else math.inf
        closest = self._pair_labels[int(np.argmin(dist))] if dist.size else ''
        s = self.settings
        feasible = (within and max(pos_err) <= s.foot_position_tolerance
                    and max(rot_err) <= s.foot_rotation_tolerance
                    and com_margin >= 0.0 and min_distance >= 0.0)
        return Feasibility(feasible=feasible, within_limits=within,
                           foot_position_errors=(pos_err[0], pos_err[1]),
                           foot_rotation_errors=(rot_err[0], rot_err[1]),
                           com_margin=com_margin, min_distance=min_distance,
                           closest_pair=closest)

    def posture(self, q: FloatArray) -> Posture:
        """Describe q for users."""
        report = self.check(q)
        return Posture(
            cost=self.cost(q), joint_names=self.joint_names,
            positions=tuple(float(v) for v in q[7:]),
            base_position=(float(q[0]), float(q[1]), float(q[2])),
            base_orientation_xyzw=(float(q[3]), float(q[4]), float(q[5]), float(q[6])),
            torques=tuple(float(t) for t in self.torques(q)),
            min_distance=report.min_distance, com_margin=report.com_margin,
            foot_errors=tuple(zip(report.foot_position_errors, report.foot_rotation_errors)),
            feasible=report.feasible, **self._contact_report(q))

    def _contact_report(self, q: FloatArray) -> dict[str, tuple[float | None, ...]]:
        """Normal force and centre-of-pressure margin of each foot (contact mode only)."""
        if self.settings.cost != 'contact':
            return {}
        kin = self._kinematics(q, jacobians=True)
        gravity = np.asarray(pin.computeGeneralizedGravity(self.model, self.data, q))
        wrenches, _ = self._contact_wrenches(gravity, kin.foot_jacobians)
        forces: list[float | None] = []
        margins: list[float | None] = []
        for k, foot in enumerate(self.robot.config.feet):
            force, moment = wrenches[6 * k:6 * k + 3], wrenches[6 * k + 3:6 * k + 6]
            forces.append(float(force[2]))
            if force[2] <= 0.0:
                margins.append(None)
                continue
            # Sole frames have their origin on the sole surface, z up: p_cop = (−m_y, m_x)/f_z.
            cop_x, cop_y = -moment[1] / force[2], moment[0] / force[2]
            margins.append(float(min(cop_x - foot.sole_x[0], foot.sole_x[1] - cop_x,
                                     cop_y - foot.sole_y[0], foot.sole_y[1] - cop_y)))
        return {'foot_normal_forces': tuple(forces), 'cop_margins': tuple(margins)}

    # -- search hooks ---------------------------------------------------------------------

    @property
    def nominal_x(self) -> FloatArray:
        """The nominal configuration (seated on the ground)."""
        return self.nominal_q.copy()

    def coordinates(self, x: FloatArray) -> FloatArray:
        """The joint coordinates compared between minima (radians)."""
        return x[7:]

    def perturb(self, x: FloatArray, sigma: float, rng: np.random.Generator) -> FloatArray:
        """X with N(0, σ²) added to every joint (clamped into the limits), base unchanged."""
        out = x.copy()
        out[7:] = np.clip(x[7:] + rng.normal(0.0, sigma, size=x.shape[0] - 7),
                          self.lower, self.upper)
        return out

    def sample_uniform(self, rng: np.random.Generator) -> FloatArray:
        """Joints uniform within the limits, base at the nominal pose."""
        out = self.nominal_q.copy()
        out[7:] = rng.uniform(self.lower, self.upper)
        return out

    def flat_directions(self, x: FloatArray) -> FloatArray:
        """Orthonormal joint-space directions along which the minimum at x is flat (k × n_j).

        The Gauss–Newton Hessian is reduced to the null space of the active constraints (feet
        and active inequalities); eigenvectors with eigenvalue below 1e-4 (scaled cost per rad²)
        are the flat valley directions.
        """
        lin = self.linearize(x, with_hessian=True)
        assert lin.hessian is not None
        active = lin.ineq > -1e-4
        constraints = np.vstack([lin.eq_jacobian, lin.ineq_jacobian[active]])
        return reduced_flat_directions(lin.hessian, constraints, joint_offset=6)

    def is_feasible(self, x: FloatArray) -> bool:
        """The nonlinear check (:meth:`check`) passes."""
        return self.check(x).feasible


@lru_cache(maxsize=4)
def _cached_robot(config_path: str, urdf_path: str | None, urdf_xml: str | None) -> RobotModel:
    config = load_robot_config(config_path, urdf_override=urdf_path)
    return RobotModel(config, urdf_xml=urdf_xml)


@dataclass(frozen=True)
class PostureSpec:
    """Everything that defines a posture problem, picklable, so worker processes can build it.

    Attributes:
        config_path: the robot config (TOML); the default robot's when built by the CLI.
        urdf_path: a URDF file overriding the config's.
        urdf_xml: URDF text (e.g. a ``robot_description``) overriding both.
        nominal_joints: (name, radians) overrides of the config's nominal posture.
        obstacles: world-frame obstacles.
        settings: cost mode and margins.

    """

    config_path: str
    urdf_path: str | None = None
    urdf_xml: str | None = None
    nominal_joints: tuple[tuple[str, float], ...] = ()
    obstacles: tuple[Obstacle, ...] = ()
    settings: ProblemSettings = field(default_factory=ProblemSettings)

    def robot(self) -> RobotModel:
        """The robot model (cached per process)."""
        return _cached_robot(self.config_path, self.urdf_path, self.urdf_xml)

    def build(self) -> PostureProblem:
        """The problem object the strategies and the SQP work on."""
        return PostureProblem(self.robot(), dict(self.nominal_joints), self.obstacles,
                              self.settings)
