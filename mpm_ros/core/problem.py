"""The posture problem (paper eq. 1) on a floating-base robot standing on two feet.

Decision variable: the whole configuration q (floating base + joints); steps dx live in the
tangent space (nv = 6 + n_joints), so the base quaternion never needs a norm constraint.

    optimize  f(q) = Σ_i τ_i(q)²          (actuated joints, static torques, (N·m)²)
    subject to  lower <= q_joints <= upper
                log6(T_f⁻¹ · oMf(q)) = 0        for both feet f (6D pose equalities)
                A c_xy(q) <= b − com_margin     (COM ground projection in the support polygon)
                d_k(q) >= collision_margin      (signed distance, self pairs and obstacles)

Each line is a term of :mod:`mpm_ros.core.terms` (static torque with its cost modes, feet,
support polygon, collisions), evaluated at a :class:`~mpm_ros.core.kinematics.Kinematics`
computed once per point; :class:`PostureProblem` sets them up, stacks them for the SQP
(:meth:`PostureProblem.linearize`, :meth:`PostureProblem.evaluate`) and checks and reports
final postures.

Internally the cost is divided by ``cost_scale`` = (m g · 0.1 m)² so that the SQP's penalties and
tolerances are robot independent; every reported cost is in (N·m)².
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import lru_cache, reduce
import logging
import math
import operator

import numpy as np
import pinocchio as pin

from mpm_ros.core.errors import (
    ConfigError,
    InfeasibleNominalError,
    InvalidInputError,
    choices_message,
)
from mpm_ros.core.kinematics import Kinematics, KinematicsModel
from mpm_ros.core.minima import reduced_flat_directions
from mpm_ros.core.obstacles import Obstacle
from mpm_ros.core.robot import RobotModel, load_robot_config
from mpm_ros.core.sqp import Evaluation, Linearization
from mpm_ros.core.terms import ConstraintTerm, CostLinearization, CostTerm
from mpm_ros.core.terms.collisions import Collisions, collision_geometry
from mpm_ros.core.terms.feet import FeetPoses, flat_targets
from mpm_ros.core.terms.static_torque import COST_MODES, CostMode, StaticTorque
from mpm_ros.core.terms.support_polygon import SupportPolygon
from mpm_ros.core.types import (
    BASE_NQ,
    BASE_NV,
    BASE_ORIENTATION,
    BASE_POSITION,
    FloatArray,
)

GRAVITY = 9.81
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


class PostureProblem:
    """Constraints, cost and checks of one posture problem (a robot, a nominal, obstacles).

    Implements the :class:`mpm_ros.core.sqp.SqpProblem` protocol and what the search strategies
    need. The terms are attributes (``static_torque``, ``feet``, ``support``, ``collisions``);
    ``costs``, ``equalities`` and ``inequalities`` list them in the order they are stacked.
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
        self.settings = s = settings or ProblemSettings()
        self.model = robot.model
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
        feet = robot.foot_frame_ids
        geom_model, pairs = collision_geometry(robot, self.obstacles, s.self_collision)
        self.kinematics = KinematicsModel(self.model, geom_model, feet)
        self.collisions = Collisions(self.model, geom_model, pairs, s.collision_margin,
                                     s.activation_distance, s.max_active_pairs)
        self.nominal_q = self._nominal(nominal_joints)
        nominal = self.kinematics.at(self.nominal_q)
        self.foot_targets = flat_targets([nominal.frame_placements[f] for f in feet])
        self.feet = FeetPoses(feet, self.foot_targets)
        self.support = SupportPolygon.under_feet(self.foot_targets, robot.config.feet,
                                                 s.com_margin)
        self.support_hull = self.support.hull
        self.static_torque = StaticTorque(self.model, feet, s.cost)
        self.costs: tuple[CostTerm, ...] = (self.static_torque,)
        self.equalities: tuple[ConstraintTerm, ...] = (self.feet,)
        self.inequalities: tuple[ConstraintTerm, ...] = (self.support, self.collisions)
        self._check_nominal_collisions(nominal)

    # -- set-up ---------------------------------------------------------------------------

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
                q[BASE_NQ + index[name]] = value
        joints = q[BASE_NQ:]
        clamped = np.clip(joints, self.lower, self.upper)
        for i in np.flatnonzero(np.abs(clamped - joints) > 0):
            message = (f'nominal joint {self.joint_names[i]!r} = {joints[i]:.4f} rad is outside '
                       f'[{self.lower[i]:.4f}, {self.upper[i]:.4f}]; clamped')
            self.warnings.append(message)
            logger.warning(message)
        q[BASE_NQ:] = clamped
        # Seat the robot: move the base vertically so the feet rest on z = 0 on average.
        feet = self.robot.foot_frame_ids
        standing = self.kinematics.at(q)
        heights = [standing.frame_placements[f].translation[2] for f in feet]
        q[2] -= float(np.mean(heights))
        seated = self.kinematics.at(q)
        tol = self.settings.nominal_foot_tolerance
        for foot, fid in zip(self.robot.config.feet, feet):
            placement = seated.frame_placements[fid]
            height = float(placement.translation[2])
            tilt = float(math.acos(max(-1.0, min(1.0, placement.rotation[2, 2]))))
            if abs(height) > tol or tilt > tol:
                raise InfeasibleNominalError(
                    f'the nominal posture puts foot {foot.frame!r} {height:+.3f} m off the ground '
                    f'and tilted {tilt:.3f} rad; both feet must rest flat on z = 0 (tolerance '
                    f'{tol} m / rad)')
        return q

    def _check_nominal_collisions(self, nominal: Kinematics) -> None:
        distances = self.collisions.distances(nominal)
        if distances.size and distances.min() < 0.0:
            worst = int(np.argmin(distances))
            raise InfeasibleNominalError(
                f'the nominal posture is in collision: {self.collisions.labels[worst]} '
                f'penetrate by {-distances[worst] * 1000:.1f} mm')

    # -- SqpProblem protocol --------------------------------------------------------------

    @property
    def tangent_dim(self) -> int:
        """nv: 6 base coordinates then one per joint."""
        return int(self.model.nv)

    @property
    def eq_dim(self) -> int:
        """Rows of the equality terms (two 6D foot poses)."""
        return sum(term.dim for term in self.equalities)

    @property
    def ineq_dim(self) -> int:
        """Rows of the inequality terms: support-polygon edges, then collision pairs (padded)."""
        return sum(term.dim for term in self.inequalities)

    def step_bounds(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Joint limits as bounds on dx; the base is free."""
        lower = np.full(self.tangent_dim, -np.inf)
        upper = np.full(self.tangent_dim, np.inf)
        lower[BASE_NV:] = self.lower - x[BASE_NQ:]
        upper[BASE_NV:] = self.upper - x[BASE_NQ:]
        return lower, upper

    def integrate(self, x: FloatArray, dx: FloatArray) -> FloatArray:
        """X ⊕ dx on the floating-base configuration manifold, joints kept within limits.

        The QP honours the limits only to its tolerance; clipping is the exact projection.
        """
        out = np.asarray(pin.integrate(self.model, x, dx))
        np.clip(out[BASE_NQ:], self.lower, self.upper, out=out[BASE_NQ:])
        return out

    def linearize(self, x: FloatArray, with_hessian: bool) -> Linearization:
        """Every term's values and exact first derivatives at x, stacked (scaled cost)."""
        kin = self.kinematics.at(x, derivatives=True)
        cost = _sum_costs([term.linearize(kin) for term in self.costs])
        eq = [term.linearize(kin) for term in self.equalities]
        ineq = [term.linearize(kin) for term in self.inequalities]
        residual = cost.residual_jacobian
        hessian = 2.0 * residual.T @ residual / self.cost_scale if with_hessian else None
        return Linearization(
            cost=cost.value / self.cost_scale, gradient=cost.gradient / self.cost_scale,
            hessian=hessian,
            eq=np.concatenate([v for v, _ in eq]), eq_jacobian=np.vstack([j for _, j in eq]),
            ineq=np.concatenate([v for v, _ in ineq]),
            ineq_jacobian=np.vstack([j for _, j in ineq]))

    def evaluate(self, x: FloatArray) -> Evaluation:
        """Values at x (cost scaled, constraints in metres and radians)."""
        kin = self.kinematics.at(x)
        return Evaluation(cost=self._cost(kin) / self.cost_scale,
                          eq=np.concatenate([term.values(kin) for term in self.equalities]),
                          ineq=np.concatenate([term.values(kin) for term in self.inequalities]))

    def _cost(self, kin: Kinematics) -> float:
        return reduce(operator.add, [term.value(kin) for term in self.costs])

    # -- results --------------------------------------------------------------------------

    def cost(self, q: FloatArray) -> float:
        """f(q) in (N·m)²."""
        return self._cost(self.kinematics.at(q))

    def torques(self, q: FloatArray) -> FloatArray:
        """Static actuated-joint torques at q (N·m) under the configured cost mode."""
        return self.static_torque.torques(self.kinematics.at(q))

    def distances(self, q: FloatArray) -> FloatArray:
        """Signed distances of every checked pair at q, metres."""
        return self.collisions.distances(self.kinematics.at(q))

    def check(self, q: FloatArray) -> Feasibility:
        """The nonlinear feasibility check of the issue: limits, feet, COM, distances >= 0."""
        tol = 1e-9
        joints = q[BASE_NQ:]
        within = bool(np.all(joints >= self.lower - tol) and np.all(joints <= self.upper + tol))
        kin = self.kinematics.at(q)
        pos_err, rot_err = self.feet.pose_errors(kin)
        com_margin = self.support.com_margin(kin)
        dist = self.collisions.distances(kin)
        min_distance = float(dist.min()) if dist.size else math.inf
        closest = self.collisions.labels[int(np.argmin(dist))] if dist.size else ''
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
        position, orientation = q[BASE_POSITION], q[BASE_ORIENTATION]
        return Posture(
            cost=self.cost(q), joint_names=self.joint_names,
            positions=tuple(float(v) for v in q[BASE_NQ:]),
            base_position=(float(position[0]), float(position[1]), float(position[2])),
            base_orientation_xyzw=(float(orientation[0]), float(orientation[1]),
                                   float(orientation[2]), float(orientation[3])),
            torques=tuple(float(t) for t in self.torques(q)),
            min_distance=report.min_distance, com_margin=report.com_margin,
            foot_errors=tuple(zip(report.foot_position_errors, report.foot_rotation_errors)),
            feasible=report.feasible, **self._contact_report(q))

    def _contact_report(self, q: FloatArray) -> dict[str, tuple[float | None, ...]]:
        """Normal force and centre-of-pressure margin of each foot (contact mode only)."""
        if self.settings.cost != 'contact':
            return {}
        forces, margins = self.static_torque.feet_loads(self.kinematics.at(q),
                                                        self.robot.config.feet)
        return {'foot_normal_forces': forces, 'cop_margins': margins}

    # -- search hooks ---------------------------------------------------------------------

    @property
    def nominal_x(self) -> FloatArray:
        """The nominal configuration (seated on the ground)."""
        return self.nominal_q.copy()

    def coordinates(self, x: FloatArray) -> FloatArray:
        """The joint coordinates compared between minima (radians)."""
        return x[BASE_NQ:]

    def perturb(self, x: FloatArray, sigma: float, rng: np.random.Generator) -> FloatArray:
        """X with N(0, σ²) added to every joint (clamped into the limits), base unchanged."""
        out = x.copy()
        out[BASE_NQ:] = np.clip(x[BASE_NQ:] + rng.normal(0.0, sigma, size=x.shape[0] - BASE_NQ),
                                self.lower, self.upper)
        return out

    def sample_uniform(self, rng: np.random.Generator) -> FloatArray:
        """Joints uniform within the limits, base at the nominal pose."""
        out = self.nominal_q.copy()
        out[BASE_NQ:] = rng.uniform(self.lower, self.upper)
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
        return reduced_flat_directions(lin.hessian, constraints, joint_offset=BASE_NV)

    def is_feasible(self, x: FloatArray) -> bool:
        """The nonlinear check (:meth:`check`) passes."""
        return self.check(x).feasible


def _sum_costs(parts: Sequence[CostLinearization]) -> CostLinearization:
    """The cost terms added up; their residuals stacked (Σ 2 RᵢᵀRᵢ = 2 RᵀR)."""
    if len(parts) == 1:
        return parts[0]
    return CostLinearization(
        value=reduce(operator.add, [p.value for p in parts]),
        gradient=reduce(operator.add, [p.gradient for p in parts]),
        residual_jacobian=np.vstack([p.residual_jacobian for p in parts]))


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
