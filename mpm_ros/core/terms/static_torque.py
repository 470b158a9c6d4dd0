"""The cost: f(q) = Σ_i τ_i(q)², the static torques of the actuated joints, (N·m)².

The torques are τ = S (g(q) − J_c(q)ᵀ λ): gravity minus what the feet wrenches λ ∈ R¹² (force
then moment, each foot in its own sole frame) carry. Modes, by how λ is chosen:

* ``contact`` (default): the wrenches a robot can really apply,

      λ* = argmin ‖g_a − J_aᵀ λ‖²  s.t.  J_bᵀ λ = g_b            (floating-base equilibrium)
                                        C_f λ_f <= d_f for each foot f,

  where each foot's rows (:func:`contact_rows`) keep its normal force >= f_min, its centre of
  pressure inside the sole rectangle, its tangential force inside the friction pyramid
  |f_x|, |f_y| <= (μ/√2) f_z inscribed in Coulomb's cone (so ‖f_t‖ <= μ f_z holds exactly),
  and its yaw moment inside the rectangle's torsional friction bounds (the contact wrench
  cone of Caron, Pham and Nakamura, ICRA 2015, with that pyramid at the sole's corners). The
  rows are constant in the sole frame, so this is a 12-variable QP per evaluation (DAQP;
  skipped when the least-squares distribution already satisfies every row). When no wrench
  satisfies them (the COM beyond what the soles can hold) the rows get slacks t >= 0 and the
  cost gains ``infeasibility_price`` · ‖t‖² (per N²): it stays defined and smooth, rises
  steeply, and the posture is reported as not holdable.
* ``unconstrained-wrench``: the same least squares under the equilibrium only (closed form;
  the distribution may pull on the ground or put the centre of pressure outside a sole).
* ``gravity``: τ = S g(q), contacts ignored (TrajOpt's humanoid ``static_torque`` term).

Gradient: with w = [ν; 2τ] (ν the multipliers of the equilibrium in the Lagrangian
‖τ‖² + νᵀ(g_b − J_bᵀλ) + μᵀ(Cλ − d)), the envelope theorem gives ∇f = (∂r/∂q)ᵀ w at fixed
λ = λ*, r(q, λ) = g(q) − J_c(q)ᵀ λ (pinocchio's static-torque derivatives): C and d do not
depend on q. It is exact wherever the set of active wrench rows does not change.

Curvature model (Gauss–Newton with the wrenches re-optimized): to first order a step dq moves
λ* by δλ = M dq, the solution of the same least squares with the active rows held and the
equilibrium linearized (J_bᵀ δλ = (∂r_b/∂q) dq); the residual's Jacobian is then
R = ∂τ/∂q − J_aᵀ M and the model is 2 RᵀR — not the frozen-wrench 2 (∂τ/∂q)ᵀ(∂τ/∂q), which
ignores that the feet share the load differently after the step.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
import math
from typing import Literal

import daqp
import numpy as np
import numpy.typing as npt
import pinocchio as pin

from mpm_ros.core.kinematics import Kinematics
from mpm_ros.core.robot import FootSpec
from mpm_ros.core.terms import CostLinearization
from mpm_ros.core.types import BASE_NV, SPATIAL_DIM, FloatArray

CostMode = Literal['contact', 'unconstrained-wrench', 'gravity']
COST_MODES: tuple[CostMode, ...] = ('contact', 'unconstrained-wrench', 'gravity')
ROWS_PER_FOOT = 17
REGULARIZATION = 1e-9  # relative, on the wrench QP's Hessian: keeps it definite at singular legs
ACTIVE_MULTIPLIER = 1e-9
DAQP_INFINITY = 1e30
DAQP_EQUALITY = 5
IntArray = npt.NDArray[np.intp]


@dataclass(frozen=True)
class ContactModel:
    """What a foot can push with: friction coefficient and minimum normal force.

    Attributes:
        friction: Coulomb coefficient μ of the linearized friction pyramid.
        min_normal_force: f_min, newtons per foot.

    """

    friction: float = 0.5
    min_normal_force: float = 0.0


def contact_rows(foot: FootSpec, model: ContactModel) -> tuple[FloatArray, FloatArray]:
    """C (17 × 6), d with C w <= d for a holdable wrench w = (f, m) in the sole frame.

    With the sole rectangle's centre (c_x, c_y), half-sizes X, Y, the moment about the centre
    τ = m − c × f and the inscribed pyramid's coefficient μ' = μ/√2: f_z >= f_min;
    |τ_y| <= X f_z and |τ_x| <= Y f_z (centre of pressure inside the sole);
    |f_x|, |f_y| <= μ' f_z; and −μ'(X+Y) f_z + |Y f_x − μ' τ_x| + |X f_y − μ' τ_y| <= τ_z <=
    μ'(X+Y) f_z − |Y f_x + μ' τ_x| − |X f_y + μ' τ_y| (torsional friction), each absolute
    value expanded into its two signs.
    """
    (x0, x1), (y0, y1) = foot.sole_x, foot.sole_y
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    half_x, half_y = 0.5 * (x1 - x0), 0.5 * (y1 - y0)
    mu = model.friction / math.sqrt(2.0)
    # τ = T w: the wrench (f, m) to (f, moment about the sole centre).
    shift = np.eye(SPATIAL_DIM)
    shift[3:, :3] = -np.array([[0.0, 0.0, cy], [0.0, 0.0, -cx], [-cy, cx, 0.0]])
    fx, fy, fz, tx, ty, tz = np.eye(SPATIAL_DIM)
    rows = [-fz,
            ty - half_x * fz, -ty - half_x * fz, tx - half_y * fz, -tx - half_y * fz,
            fx - mu * fz, -fx - mu * fz, fy - mu * fz, -fy - mu * fz]
    for s1 in (1.0, -1.0):
        for s2 in (1.0, -1.0):
            rows.append(tz + s1 * (half_y * fx + mu * tx) + s2 * (half_x * fy + mu * ty)
                        - mu * (half_x + half_y) * fz)
            rows.append(-tz + s1 * (half_y * fx - mu * tx) + s2 * (half_x * fy - mu * ty)
                        - mu * (half_x + half_y) * fz)
    matrix = np.array(rows) @ shift
    offsets = np.zeros(ROWS_PER_FOOT)
    offsets[0] = -model.min_normal_force
    return matrix, offsets


@dataclass(frozen=True)
class TorqueState:
    """The cost at one q: torques, wrenches, equilibrium multipliers, active wrench rows.

    Attributes:
        gravity: g(q) (nv).
        torques: τ (actuated joints), N·m.
        wrenches: λ* (12; empty in the gravity mode).
        equilibrium_multipliers: ν (6).
        active_rows: the wrench rows held with equality at λ* (indices into C).
        slack: total violation of the wrench rows (0 when the wrenches are holdable), N.
        value: the cost, (N·m)², the slacks' price included.

    """

    gravity: FloatArray
    torques: FloatArray
    wrenches: FloatArray
    equilibrium_multipliers: FloatArray
    active_rows: IntArray
    slack: float
    value: float

    @property
    def holdable(self) -> bool:
        """Some wrench distribution satisfies every contact row."""
        return self.slack <= 0.0


class StaticTorque:
    """The static-torque cost of a robot standing on its feet (module docstring)."""

    def __init__(self, model: pin.Model, foot_frames: Sequence[int], mode: CostMode,
                 feet: Sequence[FootSpec] = (), contact: ContactModel | None = None,
                 infeasibility_price: float = 1.0) -> None:
        """The cost in ``mode`` with the feet at ``foot_frames`` (frame ids) and soles ``feet``.

        ``infeasibility_price`` is in (N·m)² per N² of violated contact rows.
        """
        self.model = model
        self.mode = mode
        self.foot_frames = tuple(foot_frames)
        self._data = model.createData()
        self._foot_parent_joints = [model.frames[f].parentJoint for f in self.foot_frames]
        self._foot_in_joint = [model.frames[f].placement for f in self.foot_frames]
        self.contact = contact or ContactModel()
        self.infeasibility_price = infeasibility_price
        if mode == 'contact':
            blocks = [contact_rows(foot, self.contact) for foot in feet]
            n_feet = len(blocks)
            self._rows = np.zeros((ROWS_PER_FOOT * n_feet, SPATIAL_DIM * n_feet))
            for k, (matrix, _) in enumerate(blocks):
                self._rows[ROWS_PER_FOOT * k:ROWS_PER_FOOT * (k + 1),
                           SPATIAL_DIM * k:SPATIAL_DIM * (k + 1)] = matrix
            self._offsets = np.concatenate([offsets for _, offsets in blocks])
        else:
            self._rows = np.zeros((0, SPATIAL_DIM * len(self.foot_frames)))
            self._offsets = np.zeros(0)

    def kernel_config(self) -> dict[str, object]:
        """What the compiled kernel (:mod:`mpm_ros.core.native`) needs of this term."""
        return {'mode': COST_MODES.index(self.mode), 'contact_rows': self._rows,
                'contact_offsets': self._offsets, 'infeasibility_price': self.infeasibility_price}

    # -- values ---------------------------------------------------------------------------

    def gravity(self, kin: Kinematics) -> FloatArray:
        """Generalized gravity g(q) (nv): base wrench, then joint torques, N and N·m."""
        return np.asarray(pin.computeGeneralizedGravity(self.model, self._data, kin.q))

    def _foot_jacobians(self, kin: Kinematics) -> FloatArray:
        return np.vstack([kin.frame_jacobians[f] for f in self.foot_frames])

    def evaluate(self, kin: Kinematics) -> TorqueState:
        """Torques, wrenches and multipliers at ``kin.q`` in this mode."""
        gravity = self.gravity(kin)
        if self.mode == 'gravity':
            tau = gravity[BASE_NV:]
            return TorqueState(gravity, tau, np.zeros(0), np.zeros(0), np.zeros(0, dtype=int),
                               0.0, float(tau @ tau))
        jc = self._foot_jacobians(kin)
        jb, ja = jc[:, :BASE_NV], jc[:, BASE_NV:]
        if self.mode == 'unconstrained-wrench':
            wrenches, nu = _equilibrium_least_squares(gravity, jb, ja)
            active = np.zeros(0, dtype=int)
            slack = slack_squares = 0.0
        else:
            wrenches, nu = _equilibrium_least_squares(gravity, jb, ja)
            if np.all(self._rows @ wrenches <= self._offsets):
                # The least-squares distribution is holdable: it is the QP's solution too.
                active = np.zeros(0, dtype=int)
                slack = slack_squares = 0.0
            else:
                wrenches, nu, active, slacks = self._wrench_qp(gravity, jb, ja)
                slack, slack_squares = float(slacks.sum()), float(slacks @ slacks)
        tau = gravity[BASE_NV:] - ja.T @ wrenches
        value = float(tau @ tau) + self.infeasibility_price * slack_squares
        return TorqueState(gravity, tau, wrenches, nu, active, slack, value)

    def _wrench_qp(self, gravity: FloatArray, jb: FloatArray, ja: FloatArray,
                   ) -> tuple[FloatArray, FloatArray, IntArray, FloatArray]:
        """λ*, ν, active rows and slacks of the contact-wrench QP (elastic if infeasible)."""
        n = ja.shape[0]
        hessian = 2.0 * ja @ ja.T
        hessian[np.diag_indices(n)] += REGULARIZATION * max(1.0, float(np.trace(hessian)) / n)
        linear = -2.0 * ja @ gravity[BASE_NV:]
        m_rows = self._offsets.size
        A = np.vstack([jb.T, self._rows])
        upper = np.concatenate([np.full(n, DAQP_INFINITY), gravity[:BASE_NV], self._offsets])
        lower = np.concatenate([np.full(n, -DAQP_INFINITY), gravity[:BASE_NV],
                                np.full(m_rows, -DAQP_INFINITY)])
        sense = np.zeros(n + BASE_NV + m_rows, dtype=np.int32)
        sense[n:n + BASE_NV] = DAQP_EQUALITY
        x, _, exitflag, info = daqp.solve(hessian, linear, A, upper, lower, sense)
        if exitflag == 1:
            lam = np.asarray(info['lam'])
            mult = lam[n + BASE_NV:]
            return (np.asarray(x), -lam[n:n + BASE_NV], np.flatnonzero(mult > ACTIVE_MULTIPLIER),
                    np.zeros(0))
        return self._elastic_wrench_qp(hessian, linear, jb, gravity)

    def _elastic_wrench_qp(self, hessian: FloatArray, linear: FloatArray, jb: FloatArray,
                           gravity: FloatArray) -> tuple[FloatArray, FloatArray, IntArray,
                                                         FloatArray]:
        """The wrench QP with a slack per contact row, priced quadratically (module docstring)."""
        n = hessian.shape[0]
        m_rows = self._offsets.size
        size = n + m_rows
        P = np.zeros((size, size))
        P[:n, :n] = hessian
        P[n:, n:] = 2.0 * self.infeasibility_price * np.eye(m_rows)
        c = np.concatenate([linear, np.zeros(m_rows)])
        A = np.zeros((BASE_NV + m_rows, size))
        A[:BASE_NV, :n] = jb.T
        A[BASE_NV:, :n] = self._rows
        A[BASE_NV:, n:] = -np.eye(m_rows)
        upper = np.concatenate([np.full(n, DAQP_INFINITY), np.full(m_rows, DAQP_INFINITY),
                                gravity[:BASE_NV], self._offsets])
        lower = np.concatenate([np.full(n, -DAQP_INFINITY), np.zeros(m_rows),
                                gravity[:BASE_NV], np.full(m_rows, -DAQP_INFINITY)])
        sense = np.zeros(size + BASE_NV + m_rows, dtype=np.int32)
        sense[size:size + BASE_NV] = DAQP_EQUALITY
        x, _, exitflag, info = daqp.solve(P, c, A, upper, lower, sense)
        if exitflag != 1:
            return (np.full(n, math.nan), np.full(BASE_NV, math.nan), np.zeros(0, dtype=int),
                    np.full(m_rows, math.inf))
        lam = np.asarray(info['lam'])
        mult = lam[size + BASE_NV:]
        return (np.asarray(x)[:n], -lam[size:size + BASE_NV],
                np.flatnonzero(mult > ACTIVE_MULTIPLIER), np.maximum(np.asarray(x)[n:], 0.0))

    def torques(self, kin: Kinematics) -> FloatArray:
        """Static actuated-joint torques τ (N·m) in this mode."""
        return self.evaluate(kin).torques

    def value(self, kin: Kinematics) -> float:
        """Σ τ² (plus the price of unholdable wrenches), (N·m)²."""
        return self.evaluate(kin).value

    # -- derivatives ----------------------------------------------------------------------

    def linearize(self, kin: Kinematics, state: TorqueState | None = None,
                  curvature: bool = True) -> CostLinearization:
        """Value, exact gradient and the Gauss–Newton residual Jacobian R (module docstring).

        Without ``curvature`` R is left empty (0 × nv): for solvers that do not use it.
        """
        state = state if state is not None else self.evaluate(kin)
        model, data, q = self.model, self._data, kin.q
        tau = state.torques
        if self.mode == 'gravity':
            dg = np.asarray(pin.computeGeneralizedGravityDerivatives(model, data, q))
            tau_jac = dg[BASE_NV:]
            return CostLinearization(state.value, 2.0 * tau_jac.T @ tau, tau_jac)
        dr = np.asarray(pin.computeStaticTorqueDerivatives(
            model, data, q, self.joint_forces(state.wrenches)))
        gradient = dr.T @ np.concatenate([state.equilibrium_multipliers, 2.0 * tau])
        if not curvature:
            return CostLinearization(state.value, gradient, np.zeros((0, dr.shape[1])))
        jc = self._foot_jacobians(kin)
        return CostLinearization(state.value, gradient,
                                 self._reduced_residual(jc, dr, state.active_rows))

    def _reduced_residual(self, jc: FloatArray, dr: FloatArray,
                          active: IntArray) -> FloatArray:
        """R = ∂τ/∂q − J_aᵀ M with δλ = M dq the wrenches' first-order response."""
        jb, ja = jc[:, :BASE_NV], jc[:, BASE_NV:]
        n = ja.shape[0]
        held = self._rows[active]
        m = held.shape[0]
        kkt = np.zeros((n + BASE_NV + m, n + BASE_NV + m))
        kkt[:n, :n] = 2.0 * ja @ ja.T
        kkt[:n, n:n + BASE_NV] = -jb
        kkt[:n, n + BASE_NV:] = held.T
        kkt[n:n + BASE_NV, :n] = jb.T
        kkt[n + BASE_NV:, :n] = held
        tau_jac, base_jac = dr[BASE_NV:], dr[:BASE_NV]
        rhs = np.vstack([2.0 * ja @ tau_jac, base_jac, np.zeros((m, dr.shape[1]))])
        try:
            response = np.linalg.solve(kkt, rhs)[:n]
        except np.linalg.LinAlgError:
            response = np.linalg.lstsq(kkt, rhs, rcond=None)[0][:n]
        return np.asarray(tau_jac - ja.T @ response)

    def joint_forces(self, wrenches: FloatArray) -> list[pin.Force]:
        """The feet wrenches as external forces on their parent joints (joint frames)."""
        fext = [pin.Force.Zero() for _ in range(self.model.njoints)]
        for k, (joint, placement) in enumerate(zip(self._foot_parent_joints,
                                                   self._foot_in_joint)):
            start = SPATIAL_DIM * k
            wrench = pin.Force(wrenches[start:start + 3], wrenches[start + 3:start + SPATIAL_DIM])
            fext[joint] = fext[joint] + placement.act(wrench)
        return fext


def _equilibrium_least_squares(gravity: FloatArray, jb: FloatArray,
                               ja: FloatArray) -> tuple[FloatArray, FloatArray]:
    """λ minimizing ‖g_a − J_aᵀλ‖² under J_bᵀλ = g_b, and the equilibrium multipliers ν.

    KKT:  [2 J_a J_aᵀ   −J_b] [λ]   [2 J_a g_a]
          [J_bᵀ          0  ] [ν] = [g_b      ]
    """
    n = jb.shape[0]
    kkt = np.zeros((n + BASE_NV, n + BASE_NV))
    if ja.shape[1]:
        kkt[:n, :n] = 2.0 * ja @ ja.T
    kkt[:n, n:] = -jb
    kkt[n:, :n] = jb.T
    rhs = np.concatenate([2.0 * ja @ gravity[BASE_NV:] if ja.shape[1] else np.zeros(n),
                          gravity[:BASE_NV]])
    try:
        solution = np.linalg.solve(kkt, rhs)
    except np.linalg.LinAlgError:
        solution = np.linalg.lstsq(kkt, rhs, rcond=None)[0]
    return solution[:n], solution[n:]


__all__ = ['COST_MODES', 'ContactModel', 'CostMode', 'StaticTorque', 'TorqueState',
           'contact_rows']
