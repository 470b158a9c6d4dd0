"""The posture problem (paper eq. 1) on a floating-base robot standing on two feet.

Decision variable: the whole configuration q (floating base + joints); steps dx live in the
tangent space (nv = 6 + n_joints), so the base quaternion never needs a norm constraint.

    optimize  f(q) = Σ_i τ_i(q)² [+ w Σ_i (q_i − q_nom,i)²]     ((N·m)²)
    subject to  lower <= q_joints <= upper  (∩ q_nom ± max deviation, when set)
                log6(T_f⁻¹ · oMf(q)) = 0        for both feet f (6D pose equalities)
                A c_xy(q) <= b − com_margin     (COM ground projection in the support polygon)
                d_k(q) >= collision_margin      (signed distance: self pairs, obstacles, ground)

Each line is a term of :mod:`mpm_ros.core.terms` (static torque with its cost modes — by
default the feet push with wrenches a robot can hold —, closeness to the nominal, feet, support
polygon, collisions), evaluated at a :class:`~mpm_ros.core.kinematics.Kinematics` computed
once per point. :class:`PostureProblem` sets them up, implements the SQP's protocol
(:meth:`~PostureProblem.evaluate`, :meth:`~PostureProblem.linearize`,
:meth:`~PostureProblem.project` onto the feet), the certificate's
(:meth:`~PostureProblem.lagrangian_gradient`) and the reference solver's
(:meth:`~PostureProblem.fixed_linearization`), and checks and reports final postures.

Internally the cost is divided by ``cost_scale`` = (m g · 0.1 m)² so that the SQP's penalties and
tolerances are robot independent; every reported cost is in (N·m)².
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from functools import lru_cache
import logging
import math

import numpy as np
import pinocchio as pin

from mpm_ros.core.errors import (
    ConfigError,
    InfeasibleNominalError,
    InvalidInputError,
    choices_message,
)
from mpm_ros.core.kinematics import Kinematics, KinematicsModel
from mpm_ros.core.linearization import Evaluation, Linearization
from mpm_ros.core.native import (
    ENGINES,
    Engine,
    NativeEngine,
    NativeRun,
    NativeState,
    SqpResume,
    available,
)
from mpm_ros.core.obstacles import Obstacle
from mpm_ros.core.posture import Feasibility, FootLoad, Posture
from mpm_ros.core.qp import Relaxation
from mpm_ros.core.robot import RobotModel, load_robot_config
from mpm_ros.core.terms.collisions import Collisions, PairState, Pieces, collision_geometry
from mpm_ros.core.terms.feet import FeetPoses, FeetProjection, flat_targets
from mpm_ros.core.terms.nominal import NominalCloseness
from mpm_ros.core.terms.static_torque import (
    COST_MODES,
    ContactModel,
    CostMode,
    StaticTorque,
    TorqueState,
    contact_rows,
)
from mpm_ros.core.terms.support_polygon import SupportPolygon
from mpm_ros.core.types import (
    BASE_NQ,
    BASE_NV,
    BASE_ORIENTATION,
    BASE_POSITION,
    SPATIAL_DIM,
    FloatArray,
)

GRAVITY = 9.81
LEVER_M = 0.1  # the cost scale is (m g · LEVER_M)²: the torque of the weight on 10 cm
INFEASIBILITY_SHARE = 0.01  # a violation of 1 % of the weight costs one cost scale
MARGIN_TOLERANCE = 1e-5  # m: a certified point holds its margins to this (GJK: ~1e-7 m)
PIECE_CHECK_STEP = 1e-4  # rad: the step that checks a piece found elsewhere still holds
logger = logging.getLogger('mpm_ros')


@dataclass(frozen=True)
class ProblemSettings:
    """Constraints and cost of the posture problem.

    Attributes:
        cost: 'contact' (feet wrenches that can be held: pushing, centre of pressure in each
            sole, friction), 'unconstrained-wrench' (least squares under the equilibrium only)
            or 'gravity' (:mod:`~mpm_ros.core.terms.static_torque`).
        collision_margin: signed distance the optimizer keeps on every checked pair, metres.
        com_margin: distance the COM projection keeps inside the support polygon, metres.
        self_collision: check robot-robot pairs (obstacle pairs are always checked).
        ground: keep every link but the feet ``collision_margin`` above the ground (the
            half-space z <= 0 of the world, the soles' plane).
        nominal_weight: w of the closeness term, (N·m)² per rad² (0: the paper's problem).
        max_deviation_deg: each joint stays within this of its nominal angle (None: only the
            joint limits), degrees.
        friction: the soles' friction coefficient (None: the robot config's).
        min_normal_force: each foot's normal force as a share of the weight (None: the
            config's).
        activation_distance: pairs closer than margin + this are linearized, metres.
        probe_band: pairs closer than margin + this get the pieces of their distance probed
            when the solver asks for a refined model, metres.
        foot_position_tolerance: feasibility check on each foot's position error, metres.
        foot_rotation_tolerance: feasibility check on each foot's rotation error, radians.
        nominal_foot_tolerance: how far off the ground / tilted (m, rad) a nominal foot may be.
        engine: 'native' (the compiled kernel, :mod:`mpm_ros.core.native`), 'python' (the
            terms' reference implementation) or 'auto' (native when it is built).

    """

    cost: CostMode = 'contact'
    collision_margin: float = 0.01
    com_margin: float = 0.02
    self_collision: bool = True
    ground: bool = True
    nominal_weight: float = 0.0
    max_deviation_deg: float | None = None
    friction: float | None = None
    min_normal_force: float | None = None
    activation_distance: float = 0.05
    probe_band: float = 0.005
    foot_position_tolerance: float = 1e-3
    foot_rotation_tolerance: float = 0.01
    nominal_foot_tolerance: float = 0.02
    engine: Engine = 'auto'

    def __post_init__(self) -> None:
        """Refuse unknown cost modes and out-of-range values, with the valid range."""
        if self.cost not in COST_MODES:
            raise ConfigError(choices_message('cost mode', self.cost, COST_MODES))
        if self.engine not in ENGINES:
            raise ConfigError(choices_message('engine', self.engine, ENGINES))
        if self.engine == 'native' and not available():
            raise ConfigError("engine 'native' asked for, but the compiled kernel is not "
                              "built (reinstall with pip to build it, or use engine='python')")
        for name in ('collision_margin', 'com_margin'):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 <= value <= 0.5):
                raise ConfigError(f'{name} must be in [0, 0.5] m, got {value!r}')
        if not (math.isfinite(self.nominal_weight) and 0.0 <= self.nominal_weight <= 1e9):
            raise ConfigError(f'nominal_weight must be in [0, 1e9] (N·m)²/rad², got '
                              f'{self.nominal_weight!r}')
        if self.max_deviation_deg is not None and not (
                math.isfinite(self.max_deviation_deg) and 0.0 < self.max_deviation_deg <= 360):
            raise ConfigError(f'max_deviation_deg must be in (0, 360] degrees, got '
                              f'{self.max_deviation_deg!r}')
        if self.friction is not None and not (math.isfinite(self.friction)
                                              and 0.0 <= self.friction <= 5.0):
            raise ConfigError(f'friction must be in [0, 5], got {self.friction!r}')
        if self.min_normal_force is not None and not (
                math.isfinite(self.min_normal_force) and 0.0 <= self.min_normal_force < 0.5):
            raise ConfigError(f'min_normal_force must be a share of the weight in [0, 0.5), '
                              f'got {self.min_normal_force!r}')
        for name in ('activation_distance', 'probe_band'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f'{name} must be > 0 m, got {value!r}')


@dataclass(frozen=True)
class _State:
    """What :meth:`PostureProblem.evaluate` keeps for :meth:`PostureProblem.linearize`."""

    kin: Kinematics
    torque: TorqueState
    pairs: PairState


@dataclass(frozen=True)
class _Rows:
    """What a linearization's inequality rows are: the COM edges, then distance pieces."""

    pieces: Pieces


class PostureProblem:
    """Constraints, cost and checks of one posture problem (a robot, a nominal, obstacles).

    Implements :class:`mpm_ros.core.sqp.SqpProblem`, the certificate's and the reference
    solver's protocols, and what the search strategies need. The terms are attributes
    (``static_torque``, ``closeness``, ``feet``, ``support``, ``collisions``).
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
            InfeasibleNominalError: the nominal puts a foot off the ground or tilted, is in
                collision (the message names the pair or obstacle), or cannot be held.

        """
        self.robot = robot
        self.settings = s = settings or ProblemSettings()
        self.model = robot.model
        self.warnings: list[str] = []
        self.obstacles = tuple(obstacles)
        names = [o.name for o in self.obstacles]
        if len(set(names)) != len(names):
            raise InvalidInputError(f'obstacle names must be unique, got {names}')
        weight = robot.total_mass * GRAVITY
        self.cost_scale = (weight * LEVER_M) ** 2
        self.cost_resolution = 1e-6 * self.cost_scale
        self.joint_names = robot.joint_names
        feet = robot.foot_frame_ids
        geom_model, pairs = collision_geometry(robot, self.obstacles, s.self_collision,
                                               s.ground)
        self.kinematics = KinematicsModel(self.model, geom_model, feet)
        self.collisions = Collisions(self.model, geom_model, pairs, s.collision_margin,
                                     s.activation_distance, s.probe_band)
        self.joint_lower = robot.lower
        self.joint_upper = robot.upper
        self.lower, self.upper = robot.lower, robot.upper
        self.nominal_q = self._nominal(nominal_joints)
        self._restrict_to_deviation()
        nominal = self.kinematics.at(self.nominal_q, derivatives=True)
        self.foot_targets = flat_targets([nominal.frame_placements[f] for f in feet])
        self.feet = FeetPoses(feet, self.foot_targets)
        self.projection = FeetProjection(self.model, self.feet, lambda: (self.lower, self.upper),
                                         self.integrate)
        self.support = SupportPolygon.under_feet(self.foot_targets, robot.config.feet,
                                                 s.com_margin)
        self.support_hull = self.support.hull
        config = robot.config.contact
        self.contact = ContactModel(
            friction=config.friction if s.friction is None else s.friction,
            min_normal_force=weight * (config.min_normal_force if s.min_normal_force is None
                                       else s.min_normal_force))
        self.static_torque = StaticTorque(
            self.model, feet, s.cost, robot.config.feet, self.contact,
            infeasibility_price=self.cost_scale / (INFEASIBILITY_SHARE * weight) ** 2)
        self.closeness = NominalCloseness(self.nominal_q, s.nominal_weight)
        self._com_keys = -1 - np.arange(self.support.dim)
        self.native = NativeEngine(
            self.model, self.collisions,
            (self.static_torque, self.support, self.closeness, self.feet),
            {'cost_scale': self.cost_scale, 'lower': self.lower, 'upper': self.upper},
        ) if s.engine == 'native' or (s.engine == 'auto' and available()) else None
        self._check_nominal(nominal)
        self._gradient_scale = max(1.0, float(np.linalg.norm(
            self.linearize(self.evaluate(self.nominal_q), False).gradient)))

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

    def _restrict_to_deviation(self) -> None:
        """Joint bounds ∩ nominal ± max deviation (when set)."""
        if self.settings.max_deviation_deg is None:
            return
        deviation = math.radians(self.settings.max_deviation_deg)
        joints = self.nominal_q[BASE_NQ:]
        self.lower = np.maximum(self.joint_lower, joints - deviation)
        self.upper = np.minimum(self.joint_upper, joints + deviation)

    def _check_nominal(self, nominal: Kinematics) -> None:
        distances = self.collisions.distances(nominal)
        if distances.size and distances.min() < 0.0:
            worst = int(np.argmin(distances))
            raise InfeasibleNominalError(
                f'the nominal posture is in collision: {self.collisions.labels[worst]} '
                f'penetrate by {-distances[worst] * 1000:.1f} mm')
        torque = self.static_torque.evaluate(nominal)
        if not torque.holdable:
            margin = self.support.com_margin(nominal)
            raise InfeasibleNominalError(
                'the nominal posture cannot be held: no feet wrenches keep each foot pushing '
                f'with >= {self.contact.min_normal_force:.1f} N, the centre of pressure in its '
                f'sole and the friction (μ = {self.contact.friction:g}) in its cone '
                f'(violation {torque.slack:.1f} N; COM {margin * 1000:+.0f} mm inside the '
                'support polygon)')

    # -- SqpProblem protocol --------------------------------------------------------------

    @property
    def tangent_dim(self) -> int:
        """nv: 6 base coordinates then one per joint."""
        return int(self.model.nv)

    @property
    def gradient_scale(self) -> float:
        """‖∇f‖ (scaled) at the nominal posture, at least 1: the scale of KKT residuals."""
        return self._gradient_scale

    @property
    def compared_offset(self) -> int:
        """The joints start after the base's 6 tangent coordinates."""
        return BASE_NV

    def step_bounds(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Joint bounds as bounds on dx; the base is free."""
        lower = np.full(self.tangent_dim, -np.inf)
        upper = np.full(self.tangent_dim, np.inf)
        lower[BASE_NV:] = self.lower - x[BASE_NQ:]
        upper[BASE_NV:] = self.upper - x[BASE_NQ:]
        return lower, upper

    def integrate(self, x: FloatArray, dx: FloatArray) -> FloatArray:
        """X ⊕ dx on the floating-base configuration manifold, joints kept within bounds.

        The QP's steps honour the bounds to round-off; clipping is the exact projection.
        """
        out = np.asarray(pin.integrate(self.model, x, dx))
        np.clip(out[BASE_NQ:], self.lower, self.upper, out=out[BASE_NQ:])
        return out

    def difference(self, x0: FloatArray, x1: FloatArray) -> FloatArray:
        """X1 ⊖ x0 in the tangent space at x0."""
        return np.asarray(pin.difference(self.model, x0, x1))

    def project(self, x: FloatArray,
                near: Linearization | None = None) -> FloatArray | None:
        """X moved onto both feet's targets; None when they cannot be reached.

        :meth:`~mpm_ros.core.terms.feet.FeetProjection.project`, with ``near``'s feet Jacobian
        (a linearization at a nearby point, e.g. a line search's) for its chord method.
        """
        if self.native is not None and np.isfinite(x).all():  # NaN: the reference's answer
            return self.native.project(x, near)
        return self.projection.project(x, None if near is None else near.eq_jacobian)

    def evaluate(self, x: FloatArray) -> Evaluation:
        """Values at x: scaled cost, feet errors, COM edges and near pairs as groups."""
        if self.native is not None:
            return self.native.evaluate(x)
        kin = self.kinematics.at(x, derivatives=True)
        torque = self.static_torque.evaluate(kin)
        pairs = self.collisions.evaluate(kin)
        cost = (torque.value + self.closeness.value(kin)) / self.cost_scale
        return Evaluation(
            x=kin.q, cost=cost, eq=self.feet.values(kin),
            group_keys=np.concatenate([self._com_keys, pairs.pairs]).astype(np.int64),
            group_values=np.concatenate([self.support.values(kin),
                                         self.collisions.values(pairs)]),
            state=_State(kin, torque, pairs))

    def linearize(self, evaluation: Evaluation, refine: bool,
                  curvature: bool = True) -> Linearization:
        """Exact first derivatives at ``evaluation.x`` (+ the probed pieces with ``refine``).

        ``curvature``: also the Gauss–Newton model of the cost (solvers that use no model of
        their own); without it ``curvature`` is None.
        """
        if isinstance(evaluation.state, NativeState):
            return self._native_linearization(evaluation, refine, curvature)
        state: _State = evaluation.state
        kin = state.kin
        torque = self.static_torque.linearize(kin, state.torque, curvature)
        closeness = self.closeness.linearize(kin)
        _, eq_jacobian = self.feet.linearize(kin)
        com_values, com_jacobian = self.support.linearize(kin)
        pieces = self.collisions.witnesses(kin, state.pairs)
        if refine:
            pieces = Pieces.concatenate([pieces, self.collisions.probe(kin, state.pairs,
                                                                       pieces)])
        piece_values, piece_jacobian = self.collisions.rows(kin, pieces)
        model = None
        if curvature:
            residual = torque.residual_jacobian
            model = 2.0 * residual.T @ residual
            if self.closeness.weight > 0.0:
                model += 2.0 * closeness.residual_jacobian.T @ closeness.residual_jacobian
            model /= self.cost_scale
        return Linearization(
            evaluation=evaluation,
            gradient=(torque.gradient + closeness.gradient) / self.cost_scale,
            curvature=model, eq_jacobian=eq_jacobian,
            ineq=np.concatenate([com_values, piece_values]),
            ineq_jacobian=np.vstack([com_jacobian, piece_jacobian]),
            ineq_groups=np.concatenate([self._com_keys, pieces.pairs]).astype(np.int64),
            ineq_keys=np.concatenate([self._com_keys, pieces.keys]).astype(np.int64),
            state=_Rows(pieces))

    def _native_linearization(self, evaluation: Evaluation, refine: bool,
                              curvature: bool) -> Linearization:
        """:meth:`linearize` by the compiled kernel (the same rows in the same order)."""
        assert self.native is not None
        state: NativeState = evaluation.state
        pieces = state.witnesses
        if refine:
            pieces = Pieces.concatenate([pieces, self.native.probe(evaluation)])
        return self._native_rows(evaluation, pieces, curvature)

    def _native_rows(self, evaluation: Evaluation, pieces: Pieces,
                     curvature: bool = False) -> Linearization:
        """The kernel's linearization at an evaluated point with exactly ``pieces`` as rows."""
        assert self.native is not None
        gradient, model, eq_jacobian, com_values, com_jacobian, piece_values, piece_jacobian = \
            self.native.linearize(evaluation, pieces, curvature)
        return Linearization(
            evaluation=evaluation, gradient=gradient, curvature=model, eq_jacobian=eq_jacobian,
            ineq=np.concatenate([com_values, piece_values]),
            ineq_jacobian=np.vstack([com_jacobian, piece_jacobian.reshape(-1, self.tangent_dim)]),
            ineq_groups=np.concatenate([self._com_keys, pieces.pairs]).astype(np.int64),
            ineq_keys=np.concatenate([self._com_keys, pieces.keys]).astype(np.int64),
            state=_Rows(pieces))

    def compiled_sqp(self, x0: FloatArray, sign: float, options: Mapping[str, object],
                     seconds: float, should_stop: Callable[[], bool] | None,
                     hessian: FloatArray | None, relax: Relaxation | None = None,
                     resume: SqpResume | None = None) -> tuple[NativeRun, Linearization] | None:
        """A local solve by the kernel's SQP loop (:meth:`NativeEngine.sqp`), None without it.

        Returns the loop's state and the linearization at its last point (the rows it used).
        """
        if self.native is None:
            return None
        run, evaluation, pieces = self.native.sqp(x0, sign, options, seconds, should_stop,
                                                  hessian, relax, resume)
        return run, self._native_rows(evaluation, pieces)

    def enrich(self, lin: Linearization, trial: Evaluation) -> Linearization:
        """``lin`` plus the distance pieces a rejected trial step met (none: ``lin`` itself).

        The witnesses of the pairs near their margin at the trial are smooth pieces that hold
        anywhere; those the model did not have become rows at ``lin``'s point.
        """
        if isinstance(trial.state, NativeState):
            near = trial.state.pairs.distances < self.collisions.margin + \
                self.collisions.probe_band
            w = trial.state.witnesses
            return self._with_pieces(lin, Pieces(w.pairs[near], w.slots[near], w.points_a[near],
                                                 w.points_b[near], w.normals_a[near]))
        state: _State = trial.state
        return self._with_pieces(lin, self.collisions.witnesses(
            state.kin, self.collisions.near_margin(state.pairs)))

    def adopt(self, lin: Linearization, other: Linearization) -> Linearization:
        """``lin`` plus the distance pieces of ``other`` (at another point) it does not have."""
        theirs: _Rows | None = other.state
        return lin if theirs is None else self._with_pieces(lin, theirs.pieces)

    def _with_pieces(self, lin: Linearization, found: Pieces) -> Linearization:
        """``lin`` with the novel pieces of ``found`` that hold at its point, as rows there.

        A piece found elsewhere holds here when the true distance is no larger than the
        piece after a step that shrinks the piece (``PIECE_CHECK_STEP`` along −∇φ): then
        φ >= margin is implied by d >= margin to first order, and a multiplier on it is one
        the true constraint can carry.
        """
        rows: _Rows = lin.state
        new = self.collisions.novel(rows.pieces, found)
        if not len(new):
            return lin
        values, jacobian = self._piece_rows(lin.evaluation, new)
        holds = np.array([self._piece_holds(lin.x, new, i, jacobian[i])
                          for i in range(len(new))], dtype=bool)
        if not holds.any():
            return lin
        new = Pieces(new.pairs[holds], new.slots[holds], new.points_a[holds],
                     new.points_b[holds], new.normals_a[holds])
        values, jacobian = values[holds], jacobian[holds]
        return replace(lin, ineq=np.concatenate([lin.ineq, values]),
                       ineq_jacobian=np.vstack([lin.ineq_jacobian, jacobian]),
                       ineq_groups=np.concatenate([lin.ineq_groups, new.pairs]).astype(np.int64),
                       ineq_keys=np.concatenate([lin.ineq_keys, new.keys]).astype(np.int64),
                       state=_Rows(Pieces.concatenate([rows.pieces, new])))

    def _piece_holds(self, x: FloatArray, pieces: Pieces, i: int, row: FloatArray) -> bool:
        """The true distance of piece i's pair at x + t·row/‖row‖ is at most the piece's."""
        norm = float(np.linalg.norm(row))
        if not norm > 0.0:
            return False
        # The row is ∂(margin − φ): along it the piece shrinks.
        moved_q = self.integrate(x, PIECE_CHECK_STEP * row / norm)
        piece = Pieces(pieces.pairs[i:i + 1], pieces.slots[i:i + 1], pieces.points_a[i:i + 1],
                       pieces.points_b[i:i + 1], pieces.normals_a[i:i + 1])
        pair = [int(pieces.pairs[i])]
        if self.native is not None:
            value, _ = self.native.rows(moved_q, piece)
            truth = self.collisions.margin - self.native.pair_distances(moved_q, pair)
        else:
            moved = self.kinematics.at(moved_q, True)
            value, _ = self.collisions.rows(moved, piece)
            truth = self.collisions.values(self.collisions.evaluate_pairs(moved, pair))
        return bool(truth[0] >= value[0] - 1e-9)

    def _piece_rows(self, evaluation: Evaluation, pieces: Pieces) -> tuple[FloatArray, FloatArray]:
        """The rows of ``pieces`` at an evaluated point, and their Jacobian."""
        if isinstance(evaluation.state, NativeState):
            assert self.native is not None
            return self.native.rows(evaluation.x, pieces)
        here: _State = evaluation.state
        return self.collisions.rows(here.kin, pieces)

    # -- certificate and reference-solver protocols ----------------------------------------

    def lagrangian_gradient(self, x: FloatArray, reference: Linearization, sign: float,
                            eq_multipliers: FloatArray,
                            row_multipliers: FloatArray) -> FloatArray:
        """±∇f + J_hᵀν + Σ μ_r ∇g_r at x, the rows being ``reference``'s COM edges and pieces."""
        if self.native is not None:
            return self.lagrangian_gradients(np.asarray(x, dtype=float)[None], reference, sign,
                                             eq_multipliers, row_multipliers)[0]
        rows: _Rows = reference.state
        n_com = self.support.dim
        kin = self.kinematics.at(x, derivatives=True)
        torque = self.static_torque.linearize(kin, curvature=False)
        gradient = sign * (torque.gradient + self.closeness.linearize(kin).gradient) / \
            self.cost_scale
        _, eq_jacobian = self.feet.linearize(kin)
        _, com_jacobian = self.support.linearize(kin)
        _, piece_jacobian = self.collisions.rows(kin, rows.pieces)
        return np.asarray(gradient + eq_jacobian.T @ eq_multipliers
                          + com_jacobian.T @ row_multipliers[:n_com]
                          + piece_jacobian.T @ row_multipliers[n_com:])

    def lagrangian_gradients(self, points: FloatArray, reference: Linearization, sign: float,
                             eq_multipliers: FloatArray,
                             row_multipliers: FloatArray) -> FloatArray:
        """:meth:`lagrangian_gradient` at each row of ``points`` (m × nq): m × tangent_dim.

        The native engine computes them in one call (the certificate's difference Hessian);
        the Python engine, the reference, point by point.
        """
        if self.native is not None:
            rows: _Rows = reference.state
            return self.native.lagrangian_gradients(points, rows.pieces, sign, eq_multipliers,
                                                    row_multipliers)
        return np.array([self.lagrangian_gradient(x, reference, sign, eq_multipliers,
                                                  row_multipliers) for x in points]
                        ).reshape(len(points), self.tangent_dim)

    def chart(self, x0: FloatArray, v: FloatArray) -> tuple[FloatArray, FloatArray]:
        """X₀ ⊕ v (joints clipped to their bounds) and ∂(x₀ ⊕ v)/∂v."""
        return self.integrate(x0, v), np.asarray(
            pin.dIntegrate(self.model, x0, v, pin.ArgumentPosition.ARG1))

    def near_groups(self, x: FloatArray, reach: float) -> tuple[int, ...]:
        """The pairs within ``reach`` (m) of their margin at x."""
        distances = self.distances(x)
        return tuple(int(k) for k in np.flatnonzero(distances < self.settings.collision_margin
                                                    + reach))

    def fixed_linearization(self, x: FloatArray, groups: tuple[int, ...]) -> Linearization:
        """The COM edges and exactly the pairs ``groups`` (one witness row each), at x."""
        kin = self.kinematics.at(x, derivatives=True)
        torque = self.static_torque.evaluate(kin)
        pairs = self.collisions.evaluate_pairs(kin, groups)
        cost = (torque.value + self.closeness.value(kin)) / self.cost_scale
        evaluation = Evaluation(
            x=kin.q, cost=cost, eq=self.feet.values(kin),
            group_keys=np.concatenate([self._com_keys, pairs.pairs]).astype(np.int64),
            group_values=np.concatenate([self.support.values(kin),
                                         self.collisions.values(pairs)]),
            state=_State(kin, torque, pairs))
        return self.linearize(evaluation, False, curvature=False)

    # -- results --------------------------------------------------------------------------

    def cost(self, q: FloatArray) -> float:
        """f(q) in (N·m)² (the kernel's, when native)."""
        if self.native is not None:
            return self.native.evaluate(q).cost * self.cost_scale
        kin = self.kinematics.at(q, derivatives=True)
        return self.static_torque.value(kin) + self.closeness.value(kin)

    def torques(self, q: FloatArray) -> FloatArray:
        """Static actuated-joint torques at q (N·m) under the configured cost mode."""
        return self.static_torque.torques(self.kinematics.at(q, derivatives=True))

    def distances(self, q: FloatArray) -> FloatArray:
        """Signed distances of every checked pair at q, metres (the kernel's, when native)."""
        if self.native is not None:
            return self.native.pair_distances(q, np.arange(self.collisions.count))
        return self.collisions.distances(self.kinematics.at(q))

    def check(self, q: FloatArray) -> Feasibility:
        """The nonlinear feasibility check: bounds, feet, COM, distances >= 0, holdable."""
        tol = 1e-9
        joints = q[BASE_NQ:]
        within = bool(np.all(joints >= self.lower - tol) and np.all(joints <= self.upper + tol))
        kin = self.kinematics.at(q, derivatives=True)
        pos_err, rot_err = self.feet.pose_errors(kin)
        com_margin = self.support.com_margin(kin)
        dist = self.distances(q)
        min_distance = float(dist.min()) if dist.size else math.inf
        closest = self.collisions.labels[int(np.argmin(dist))] if dist.size else ''
        holdable = self.static_torque.evaluate(kin).holdable
        s = self.settings
        reasons = []
        if not within:
            reasons.append('a joint is outside its bounds')
        if max(pos_err) > s.foot_position_tolerance or max(rot_err) > s.foot_rotation_tolerance:
            reasons.append(f'a foot is {max(pos_err) * 1000:.1f} mm / {max(rot_err):.3f} rad '
                           'off its target')
        if com_margin < 0.0:
            reasons.append(f'the COM is {-com_margin * 1000:.1f} mm outside the support polygon')
        if min_distance < 0.0:
            reasons.append(f'{closest} penetrate by {-min_distance * 1000:.1f} mm')
        if not holdable:
            reasons.append('no feet wrenches within the contact limits hold the posture')
        return Feasibility(feasible=not reasons, within_limits=within,
                           foot_position_errors=(pos_err[0], pos_err[1]),
                           foot_rotation_errors=(rot_err[0], rot_err[1]),
                           com_margin=com_margin, min_distance=min_distance,
                           closest_pair=closest, holdable=holdable, reason='; '.join(reasons))

    def is_feasible(self, x: FloatArray) -> bool:
        """The nonlinear check (:meth:`check`) passes and the margins hold.

        The margins (every distance >= ``collision_margin``, the COM ``com_margin`` inside the
        support polygon) are the problem's constraints, held to ``MARGIN_TOLERANCE``; the check
        alone only asks for no penetration and the COM inside.
        """
        report = self.check(x)
        s = self.settings
        return report.feasible and \
            report.min_distance >= s.collision_margin - MARGIN_TOLERANCE and \
            report.com_margin >= s.com_margin - MARGIN_TOLERANCE

    def posture(self, q: FloatArray) -> Posture:
        """Describe q for users (loads, torques against the effort limits, deviation)."""
        report = self.check(q)
        kin = self.kinematics.at(q, derivatives=True)
        torque = self.static_torque.evaluate(kin)
        tau = torque.torques
        position, orientation = q[BASE_POSITION], q[BASE_ORIENTATION]
        worst = int(np.argmax(np.abs(tau))) if tau.size else 0
        limits = self.robot.effort_limits
        limited = np.flatnonzero(limits > 0.0)
        shares = np.abs(tau[limited]) / limits[limited]
        loaded = int(limited[np.argmax(shares)]) if limited.size else None
        ratio = float(shares.max()) if loaded is not None else None
        deviation = np.abs(self.closeness.deviation(q))
        farthest = int(np.argmax(deviation)) if deviation.size else 0
        return Posture(
            cost=torque.value + self.closeness.value(kin), joint_names=self.joint_names,
            positions=tuple(float(v) for v in q[BASE_NQ:]),
            base_position=(float(position[0]), float(position[1]), float(position[2])),
            base_orientation_xyzw=(float(orientation[0]), float(orientation[1]),
                                   float(orientation[2]), float(orientation[3])),
            torques=tuple(float(t) for t in tau),
            min_distance=report.min_distance, com_margin=report.com_margin,
            foot_errors=tuple(zip(report.foot_position_errors, report.foot_rotation_errors)),
            feasible=report.feasible, holdable=report.holdable,
            feet=self._foot_loads(torque),
            max_torque=float(abs(tau[worst])) if tau.size else 0.0,
            max_torque_joint=self.joint_names[worst] if tau.size else '',
            effort_ratio=ratio,
            effort_ratio_joint=self.joint_names[loaded] if loaded is not None else '',
            over_effort_limit=ratio is not None and ratio > 1.0,
            max_deviation=float(deviation[farthest]) if deviation.size else 0.0,
            max_deviation_joint=self.joint_names[farthest] if deviation.size else '')

    def _foot_loads(self, torque: TorqueState) -> tuple[FootLoad, ...]:
        """Each foot's wrench, normal force, CoP margin and friction use (not in gravity mode)."""
        if not torque.wrenches.size:
            return ()
        loads = []
        for k, foot in enumerate(self.robot.config.feet):
            wrench = torque.wrenches[SPATIAL_DIM * k:SPATIAL_DIM * (k + 1)]
            force, moment = wrench[:3], wrench[3:]
            normal = float(force[2])
            if normal <= 0.0:
                loads.append(FootLoad(tuple(float(v) for v in wrench), normal, None, None))
                continue
            # Sole frames have their origin on the sole surface, z up: p_cop = (−m_y, m_x)/f_z.
            cop_x, cop_y = -moment[1] / normal, moment[0] / normal
            margin = float(min(cop_x - foot.sole_x[0], foot.sole_x[1] - cop_x,
                               cop_y - foot.sole_y[0], foot.sole_y[1] - cop_y))
            friction = self.contact.friction
            use = float(math.hypot(force[0], force[1]) / (friction * normal)) \
                if friction > 0 else math.inf
            loads.append(FootLoad(tuple(float(v) for v in wrench), normal, margin, use))
        return tuple(loads)

    def contact_rows(self) -> list[tuple[FloatArray, FloatArray]]:
        """Each foot's holdable-wrench rows C, d (C w <= d in the sole frame)."""
        return [contact_rows(foot, self.contact) for foot in self.robot.config.feet]

    # -- search hooks ---------------------------------------------------------------------

    @property
    def nominal_x(self) -> FloatArray:
        """The nominal configuration (seated on the ground)."""
        return self.nominal_q.copy()

    def coordinates(self, x: FloatArray) -> FloatArray:
        """The joint coordinates compared between minima (radians)."""
        return x[BASE_NQ:]

    def perturb(self, x: FloatArray, sigma: float, rng: np.random.Generator) -> FloatArray:
        """X with N(0, σ²) added to every joint (clamped into the bounds), base unchanged."""
        out = x.copy()
        out[BASE_NQ:] = np.clip(x[BASE_NQ:] + rng.normal(0.0, sigma, size=x.shape[0] - BASE_NQ),
                                self.lower, self.upper)
        return out

    def sample_uniform(self, rng: np.random.Generator) -> FloatArray:
        """Joints uniform within the bounds, base at the nominal pose."""
        out = self.nominal_q.copy()
        out[BASE_NQ:] = rng.uniform(self.lower, self.upper)
        return out

    def with_joints(self, joints: Mapping[str, float]) -> FloatArray:
        """The nominal configuration with the named joints set (clamped), feet re-seated.

        The base moves first, rigidly, to where the legs put the feet on their targets (the
        midpoint on SE(3) of the base poses each foot implies); only what that leaves is
        projected onto the feet through the joints. So the joints of a posture that holds
        the feet (e.g. a suggestion, sent back as "more like this") come back unchanged.

        Raises:
            InvalidInputError: an unknown joint (the message lists the valid ones) or a
                non-finite value.

        """
        q = self.nominal_x
        index = self.robot.joint_index
        for name, value in joints.items():
            if name not in index:
                raise InvalidInputError(choices_message('joint', name, self.joint_names))
            if not math.isfinite(value):
                raise InvalidInputError(f'joint {name!r} is {value}, not finite')
            q[BASE_NQ + index[name]] = value
        np.clip(q[BASE_NQ:], self.lower, self.upper, out=q[BASE_NQ:])
        q[:BASE_NQ] = pin.SE3ToXYZQUAT(self._base_on_feet(q))
        projected = self.project(q)
        return projected if projected is not None else q

    def _base_on_feet(self, q: FloatArray) -> pin.SE3:
        """The base pose that puts the feet of q's joints on their targets (their midpoint).

        A foot at world pose F under the base pose B lands on its target T under the base
        pose T · F⁻¹ · B; the two feet's poses are averaged along the geodesic of SE(3).
        """
        base = pin.XYZQUATToSE3(q[:BASE_NQ])
        placements = self.kinematics.at(q).frame_placements
        implied = [target * placements[frame].inverse() * base
                   for frame, target in zip(self.feet.frames, self.feet.targets)]
        first = implied[0]
        middle = np.mean([pin.log6(first.actInv(other)).vector for other in implied], axis=0)
        return first * pin.exp6(middle)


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


__all__ = ['GRAVITY', 'PostureProblem', 'PostureSpec', 'ProblemSettings']
