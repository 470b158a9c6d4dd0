"""A trust-region ℓ1-penalty SQP in the style of TrajOpt, with every QP solved by OSQP.

The problem (see :class:`SqpProblem`) is

    optimize  f(x)  subject to  h(x) = 0,  g(x) <= 0,  lower <= x <= upper (bounded coordinates)

where x lives on a manifold (a floating base) and steps dx live in its tangent space. Each
iteration convexifies at x_k and solves the QP over (dx, s⁺, s⁻, t)

    min  σ ∇f·dx + ½ dxᵀ H dx + μ (Σ s⁺ + Σ s⁻ + Σ t)
    s.t. h + J_h dx = s⁺ − s⁻,   g + J_g dx <= t,   s⁺, s⁻, t >= 0,
         max(lower − x, −Δ) <= dx <= min(upper − x, Δ)

with σ = +1 to minimize and −1 to maximize; H is the problem's positive semidefinite model of the
cost curvature when minimizing (Gauss–Newton for a sum of squares) and a small multiple of the
identity when maximizing (a concave model cannot be handed to a convex QP solver, so the cost is
modelled linearly and the trust region Δ does the rest). The step is accepted when the exact
merit φ(x) = σ f(x) + μ (‖h(x)‖₁ + ‖max(g(x), 0)‖₁) improves by at least a fraction of what the
model predicted; Δ grows or shrinks with that ratio; when the model predicts no more progress the
penalty μ is multiplied until the constraints hold or μ reaches its cap.

The QP has a fixed sparsity pattern for a given problem (dense Jacobian blocks, identity blocks
for bounds and slacks), so one OSQP workspace is set up per problem and reused across iterations
and local solves with ``update`` and warm starts. :func:`build_qp` is separate from the solve so
tests can inspect the matrices.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import logging
import math
import signal
import time
from typing import Callable, Literal, Protocol

import numpy as np
import numpy.typing as npt
import osqp
from scipy import sparse

from mpm_ros.core.errors import ConfigError
from mpm_ros.core.types import FloatArray

PROBE_HESSIAN_SCALE = 1e-3
logger = logging.getLogger('mpm_ros.sqp')
OSQP_SIGINT = int(osqp.constant('OSQP_SIGINT'))
# Solved, solved inaccurate, or out of ADMM iterations: any finite iterate is a usable step
# direction, because the SQP judges every step by the exact merit before taking it.
USABLE_STATUSES = (int(osqp.constant('OSQP_SOLVED')), int(osqp.constant('OSQP_SOLVED_INACCURATE')),
                   int(osqp.constant('OSQP_MAX_ITER_REACHED')))
Sense = Literal['minimize', 'maximize']


@dataclass(frozen=True)
class Linearization:
    """Values and first derivatives of the problem at one point.

    ``hessian`` is the minimization model of the cost curvature (PSD), in the tangent space.
    """

    cost: float
    gradient: FloatArray
    hessian: FloatArray | None
    eq: FloatArray
    eq_jacobian: FloatArray
    ineq: FloatArray
    ineq_jacobian: FloatArray


@dataclass(frozen=True)
class Evaluation:
    """Values (no derivatives) of the problem at one point, for the merit of a trial step."""

    cost: float
    eq: FloatArray
    ineq: FloatArray


class SqpProblem(Protocol):
    """What the SQP needs from a problem; rows of ``eq`` and ``ineq`` have a fixed count."""

    @property
    def tangent_dim(self) -> int:
        """Dimension n of the tangent space (the step dx)."""

    @property
    def eq_dim(self) -> int:
        """Number of equality constraints."""

    @property
    def ineq_dim(self) -> int:
        """Number of inequality rows (unused rows may be padded with g = −1, J = 0)."""

    def step_bounds(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Bounds on dx from the variable bounds at x (±inf where unbounded)."""

    def integrate(self, x: FloatArray, dx: FloatArray) -> FloatArray:
        """Return x ⊕ dx."""

    def linearize(self, x: FloatArray, with_hessian: bool) -> Linearization:
        """Values, gradient, Jacobians (and cost Hessian model if asked) at x."""

    def evaluate(self, x: FloatArray) -> Evaluation:
        """Values at x."""


@dataclass(frozen=True)
class SqpSettings:
    """Tuning of the SQP; the defaults suit costs scaled to O(1) and constraints in metres.

    Attributes:
        max_iterations: cap on convexifications (QP solves) per local solve.
        trust_radius: initial trust-region half-width Δ on every tangent coordinate.
        min_trust_radius: below this Δ the solve stops (no further progress possible).
        max_trust_radius: cap on Δ.
        penalty: initial ℓ1 penalty weight μ.
        penalty_growth: factor applied to μ when a converged subproblem still violates.
        max_penalty: cap on μ.
        accept_ratio: minimum actual/predicted merit improvement to accept a step.
        expand_ratio: above this ratio Δ doubles.
        step_tolerance: a step with ‖dx‖∞ below this counts as converged (tangent units).
        improvement_tolerance: a predicted merit improvement below this counts as converged.
        constraint_tolerance: ‖violation‖∞ at which the constraints count as satisfied.
        regularization: δ added to the Hessian model's diagonal (and the whole model when
            maximizing), keeps the QP strictly convex.
        restarts: times a stalled solve resets its trust region before declaring convergence.
        violation_alarm: when maximizing, an accepted step whose violation exceeds this and
            grows raises μ.
    """

    max_iterations: int = 60
    trust_radius: float = 0.2
    min_trust_radius: float = 1e-4
    max_trust_radius: float = 0.5
    penalty: float = 20.0
    penalty_growth: float = 10.0
    max_penalty: float = 1e5
    accept_ratio: float = 0.1
    expand_ratio: float = 0.75
    step_tolerance: float = 1e-4
    improvement_tolerance: float = 1e-6
    constraint_tolerance: float = 5e-4
    regularization: float = 1e-4
    violation_alarm: float = 1e-3
    restarts: int = 0

    def __post_init__(self) -> None:
        """Refuse values that would make the solver loop or diverge."""
        positive = {
            'max_iterations': self.max_iterations, 'trust_radius': self.trust_radius,
            'min_trust_radius': self.min_trust_radius, 'penalty': self.penalty,
            'step_tolerance': self.step_tolerance, 'regularization': self.regularization,
            'constraint_tolerance': self.constraint_tolerance,
        }
        for name, value in positive.items():
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f'SqpSettings.{name} must be finite and > 0, got {value!r}')
        if self.penalty_growth <= 1:
            raise ConfigError(f'SqpSettings.penalty_growth must be > 1, got {self.penalty_growth}')


@dataclass(frozen=True)
class SqpResult:
    """Outcome of one local solve.

    Attributes:
        x: the final point.
        cost: f(x).
        violation: ‖h(x)‖∞ and ‖max(g(x), 0)‖∞ combined (max).
        converged: a first-order / step criterion was met with the constraints satisfied.
        status: 'converged', 'infeasible' (converged at the penalty cap, still violating),
            'iteration_limit', 'deadline', 'qp_failure' or 'nonfinite'.
        iterations: number of QPs solved.
        qp_failures: number of QPs OSQP could not solve.
        elapsed_s: wall-clock time of the solve, seconds.
    """

    x: FloatArray
    cost: float
    violation: float
    converged: bool
    status: str
    iterations: int
    qp_failures: int
    elapsed_s: float


@dataclass(frozen=True)
class QpMatrices:
    """One QP in OSQP form: minimize ½ zᵀPz + qᵀz subject to l <= Az <= u (dense copies)."""

    P: FloatArray
    q: FloatArray
    A: FloatArray
    lower: FloatArray
    upper: FloatArray


def build_qp(
    lin: Linearization,
    step_lower: FloatArray,
    step_upper: FloatArray,
    trust_radius: float,
    penalty: float,
    sense: Sense,
    regularization: float,
    hessian_scale: float = 1.0,
) -> QpMatrices:
    """Convexify at one point: the QP of the module docstring, as dense matrices.

    Variable order z = [dx (n), s⁺ (m_e), s⁻ (m_e), t (m_i)]; row order: equalities,
    inequalities, step bounds (n), slack non-negativity (2 m_e + m_i).
    """
    n = lin.gradient.shape[0]
    m_e = lin.eq.shape[0]
    m_i = lin.ineq.shape[0]
    n_slack = 2 * m_e + m_i
    n_z = n + n_slack
    P = np.zeros((n_z, n_z))
    if sense == 'minimize':
        if lin.hessian is None:
            raise ValueError('minimization needs the Hessian model')
        P[:n, :n] = hessian_scale * lin.hessian
    P[np.arange(n), np.arange(n)] += regularization
    sign = 1.0 if sense == 'minimize' else -1.0
    q = np.concatenate([sign * lin.gradient, np.full(n_slack, penalty)])
    A = np.zeros((m_e + m_i + n + n_slack, n_z))
    A[:m_e, :n] = lin.eq_jacobian
    A[:m_e, n:n + m_e] = -np.eye(m_e)
    A[:m_e, n + m_e:n + 2 * m_e] = np.eye(m_e)
    A[m_e:m_e + m_i, :n] = lin.ineq_jacobian
    A[m_e:m_e + m_i, n + 2 * m_e:] = -np.eye(m_i)
    A[m_e + m_i:, :] = np.eye(n_z)
    lower = np.concatenate([
        -lin.eq, np.full(m_i, -np.inf),
        np.maximum(step_lower, -trust_radius), np.zeros(n_slack)])
    upper = np.concatenate([
        -lin.eq, -lin.ineq,
        np.minimum(step_upper, trust_radius), np.full(n_slack, np.inf)])
    return QpMatrices(P=P, q=q, A=A, lower=lower, upper=upper)


class _OsqpWorkspace:
    """One OSQP workspace for a fixed QP shape, reused through ``update`` and warm starts."""

    def __init__(self, n: int, m_e: int, m_i: int) -> None:
        n_slack = 2 * m_e + m_i
        n_z = n + n_slack
        p_mask = np.zeros((n_z, n_z), dtype=bool)
        p_mask[np.triu_indices(n)] = True
        p_mask[np.arange(n_z), np.arange(n_z)] = True
        a_mask = np.zeros((m_e + m_i + n + n_slack, n_z), dtype=bool)
        a_mask[:m_e + m_i, :n] = True
        a_mask[:m_e, n:n + 2 * m_e] = np.concatenate([np.eye(m_e), np.eye(m_e)], axis=1) > 0
        a_mask[m_e:m_e + m_i, n + 2 * m_e:] = np.eye(m_i) > 0
        a_mask[m_e + m_i:, :] = np.eye(n_z) > 0
        self._p_pattern = sparse.csc_matrix(p_mask.astype(float))
        self._a_pattern = sparse.csc_matrix(a_mask.astype(float))
        self._p_index = _csc_positions(self._p_pattern)
        self._a_index = _csc_positions(self._a_pattern)
        self._solver: osqp.OSQP | None = None
        # Loose ADMM tolerances suffice: the SQP's ratio test judges every step on the exact
        # merit, and a step's bound violations are projected away by ``integrate``.

    def solve(self, qp: QpMatrices, warm_x: FloatArray | None) -> FloatArray | None:
        """Solve one QP; None when OSQP fails or returns non-finite values."""
        px = qp.P[self._p_index]
        ax = qp.A[self._a_index]
        lower = np.maximum(qp.lower, -osqp.constant('OSQP_INFTY'))
        upper = np.minimum(qp.upper, osqp.constant('OSQP_INFTY'))
        if not (np.all(lower <= upper) and np.all(np.isfinite(qp.q))
                and np.all(np.isfinite(px)) and np.all(np.isfinite(ax))):
            # OSQP would refuse the data (and print to stdout): count it as a failed QP.
            logger.debug('QP data refused: l > u in rows %s, finite q/P/A: %s/%s/%s',
                         np.flatnonzero(~(lower <= upper))[:5], np.all(np.isfinite(qp.q)),
                         np.all(np.isfinite(px)), np.all(np.isfinite(ax)))
            return None
        if self._solver is None:
            p_mat = sparse.csc_matrix(
                (px, self._p_pattern.indices, self._p_pattern.indptr), shape=qp.P.shape)
            a_mat = sparse.csc_matrix(
                (ax, self._a_pattern.indices, self._a_pattern.indptr), shape=qp.A.shape)
            self._solver = osqp.OSQP()
            self._solver.setup(
                P=p_mat, q=qp.q, A=a_mat, l=lower, u=upper, verbose=False, polishing=True,
                eps_abs=1e-3, eps_rel=1e-3, max_iter=500, warm_starting=True,
                adaptive_rho=True, rho=1.0,
                adaptive_rho_interval=25)  # a fixed interval: the default is timing-based
        else:
            self._solver.update(q=qp.q, l=lower, u=upper, Px=px, Ax=ax)
        if warm_x is not None:
            self._solver.warm_start(x=warm_x)
        else:
            # A fresh local solve must not depend on the previous one (reproducible seeds).
            self._solver.update_settings(rho=1.0)
            self._solver.warm_start(x=np.zeros(qp.q.shape[0]), y=np.zeros(qp.lower.shape[0]))
        result = self._solver.solve(raise_error=False)
        if result.info.status_val == OSQP_SIGINT:
            # OSQP installs its own SIGINT handler during a solve and swallows Ctrl-C: hand the
            # interrupt back to Python so the program (CLI, node, worker) sees it.
            signal.raise_signal(signal.SIGINT)
            return None
        if result.info.status_val not in USABLE_STATUSES or result.x is None:
            return None
        z = np.asarray(result.x, dtype=float)
        if not np.all(np.isfinite(z)):
            return None
        return z


def _csc_positions(pattern: sparse.csc_matrix) -> tuple[npt.NDArray[np.intp], ...]:
    """Dense (row, col) indices of a CSC pattern's entries, in storage order."""
    cols = np.repeat(np.arange(pattern.shape[1]), np.diff(pattern.indptr))
    return (pattern.indices.astype(np.intp), cols.astype(np.intp))


def _violation(eq: FloatArray, ineq: FloatArray) -> float:
    worst_eq = float(np.max(np.abs(eq))) if eq.size else 0.0
    worst_ineq = float(np.max(ineq)) if ineq.size else 0.0
    return max(worst_eq, worst_ineq, 0.0)


def _penalty_sum(eq: FloatArray, ineq: FloatArray) -> float:
    return float(np.sum(np.abs(eq)) + np.sum(np.maximum(ineq, 0.0)))


@dataclass
class SqpSolver:
    """Minimizes or maximizes one problem from many starts, reusing one OSQP workspace."""

    problem: SqpProblem
    settings: SqpSettings = field(default_factory=SqpSettings)

    def __post_init__(self) -> None:
        """Set up the workspace for the problem's fixed QP shape."""
        self._workspace = _OsqpWorkspace(
            self.problem.tangent_dim, self.problem.eq_dim, self.problem.ineq_dim)

    def solve(
        self,
        x0: FloatArray,
        sense: Sense = 'minimize',
        deadline: float | None = None,
        should_stop: Callable[[], bool] | None = None,
    ) -> SqpResult:
        """Run the SQP from x0, cut short at ``deadline`` (monotonic clock) or ``should_stop``.

        Raises:
            ConfigError: when ``sense`` is not 'minimize' or 'maximize'.

        """
        if sense not in ('minimize', 'maximize'):
            raise ConfigError(f"unknown sense {sense!r}; valid: 'maximize', 'minimize'")
        start = time.monotonic()
        s = self.settings
        sign = 1.0 if sense == 'minimize' else -1.0
        x = np.array(x0, dtype=float)
        radius = s.trust_radius
        penalty = s.penalty
        iterations = 0
        qp_failures = 0
        status = 'iteration_limit'
        warm: FloatArray | None = None
        # Shrinks the curvature model where the true cost curves downward (starts near a
        # maximum): a Gauss-Newton model there is far too pessimistic and would crawl.
        hessian_scale = 1.0
        restarts_left = s.restarts
        lin = self.problem.linearize(x, with_hessian=sense == 'minimize')
        if not _finite_linearization(lin):
            return self._result(x, lin.cost, np.inf, False, 'nonfinite', 0, 0, start)
        merit = sign * lin.cost + penalty * _penalty_sum(lin.eq, lin.ineq)
        previous_violation = _violation(lin.eq, lin.ineq)
        while iterations < s.max_iterations:
            if (deadline is not None and time.monotonic() >= deadline) or \
                    (should_stop is not None and should_stop()):
                status = 'deadline'
                break
            step_lower, step_upper = self.problem.step_bounds(x)
            qp = build_qp(lin, step_lower, step_upper, radius, penalty, sense, s.regularization,
                          hessian_scale)
            z = self._workspace.solve(qp, warm)
            iterations += 1
            if z is None:
                qp_failures += 1
                warm = None
                radius *= 0.5
                if radius < s.min_trust_radius or qp_failures >= 5:
                    status = 'qp_failure'
                    break
                continue
            warm = z
            n = lin.gradient.shape[0]
            dx = z[:n]
            model_merit = (
                sign * lin.cost + float(qp.q[:n] @ dx) + 0.5 * float(dx @ qp.P[:n, :n] @ dx)
                + penalty * _penalty_sum(lin.eq + lin.eq_jacobian @ dx,
                                         lin.ineq + lin.ineq_jacobian @ dx))
            predicted = merit - model_merit
            step_norm = float(np.max(np.abs(dx))) if n else 0.0
            if predicted <= s.improvement_tolerance * (1.0 + abs(merit)) or \
                    step_norm < s.step_tolerance:
                if hessian_scale > PROBE_HESSIAN_SCALE and sense == 'minimize':
                    # A Gauss-Newton model hides descent near a maximum (its steps vanish where
                    # the true curvature is negative): check with a nearly linear model first.
                    hessian_scale = PROBE_HESSIAN_SCALE
                    continue
                # The model sees no progress at this penalty: done, or raise the penalty.
                if _violation(lin.eq, lin.ineq) <= s.constraint_tolerance:
                    if restarts_left and radius < s.trust_radius:
                        # A trust region shrunk by noisy rejections can stall short of the
                        # minimum: one fresh start from here confirms or moves on.
                        restarts_left -= 1
                        radius = s.trust_radius
                        hessian_scale = 1.0
                        continue
                    status = 'converged'
                    break
                if penalty >= s.max_penalty:
                    status = 'infeasible'
                    break
                penalty = min(penalty * s.penalty_growth, s.max_penalty)
                merit = sign * lin.cost + penalty * _penalty_sum(lin.eq, lin.ineq)
                radius = max(radius, s.trust_radius)
                continue
            x_trial = self.problem.integrate(x, dx)
            trial = self.problem.evaluate(x_trial)
            trial_merit = sign * trial.cost + penalty * _penalty_sum(trial.eq, trial.ineq)
            ratio = (merit - trial_merit) / predicted if math.isfinite(trial_merit) else -1.0
            if ratio < s.expand_ratio and lin.eq.size:
                corrected = self._second_order_correction(lin, x_trial, trial)
                if corrected is not None:
                    x_soc, soc = corrected
                    soc_merit = sign * soc.cost + penalty * _penalty_sum(soc.eq, soc.ineq)
                    if math.isfinite(soc_merit) and soc_merit < trial_merit:
                        x_trial, trial_merit = x_soc, soc_merit
                        ratio = (merit - trial_merit) / predicted
            if ratio >= s.accept_ratio:
                x = x_trial
                if ratio > 2.0 and step_norm < 0.5 * radius:
                    hessian_scale = max(hessian_scale * 0.1, 1e-4)
                elif ratio < 0.5:
                    hessian_scale = min(hessian_scale * 10.0, 1.0)
                lin = self.problem.linearize(x, with_hessian=sense == 'minimize')
                if not _finite_linearization(lin):
                    return self._result(x, lin.cost, np.inf, False, 'nonfinite',
                                        iterations, qp_failures, start)
                violation = _violation(lin.eq, lin.ineq)
                if sense == 'maximize' and penalty < s.max_penalty and \
                        violation > max(previous_violation, s.violation_alarm):
                    # The cost is buying constraint violation (typical when maximizing): the
                    # penalty is below the multipliers, so raise it before drifting further.
                    penalty = min(penalty * s.penalty_growth, s.max_penalty)
                previous_violation = violation
                merit = sign * lin.cost + penalty * _penalty_sum(lin.eq, lin.ineq)
                if ratio >= s.expand_ratio:
                    radius = min(2.0 * radius, s.max_trust_radius)
            else:
                hessian_scale = min(hessian_scale * 10.0, 1.0)
                radius *= 0.35
                if radius < s.min_trust_radius:
                    feasible = _violation(lin.eq, lin.ineq) <= s.constraint_tolerance
                    if feasible and restarts_left:
                        restarts_left -= 1
                        radius = s.trust_radius
                        hessian_scale = 1.0
                        continue
                    status = 'converged' if feasible else 'infeasible'
                    break
        violation = _violation(lin.eq, lin.ineq)
        converged = status == 'converged'
        return self._result(x, lin.cost, violation, converged, status, iterations, qp_failures,
                            start)

    def _second_order_correction(self, lin: Linearization, x_trial: FloatArray,
                                 trial: Evaluation) -> tuple[FloatArray, Evaluation] | None:
        """Pull a trial point back onto the equalities: dc = −J_hᵀ (J_h J_hᵀ)⁻¹ h(x_trial).

        Curved equality constraints (feet at the end of long kinematic chains) make the merit
        reject steps the model liked (the Maratos effect); one min-norm Gauss–Newton correction
        with the Jacobian already at hand removes the second-order error for one evaluation.
        """
        jac = lin.eq_jacobian
        gram = jac @ jac.T
        gram[np.diag_indices_from(gram)] += 1e-10
        try:
            correction = -jac.T @ np.linalg.solve(gram, trial.eq)
        except np.linalg.LinAlgError:
            return None
        if not np.all(np.isfinite(correction)):
            return None
        x_soc = self.problem.integrate(x_trial, correction)
        return x_soc, self.problem.evaluate(x_soc)

    @staticmethod
    def _result(x: FloatArray, cost: float, violation: float, converged: bool, status: str,
                iterations: int, qp_failures: int, start: float) -> SqpResult:
        return SqpResult(x=x, cost=float(cost), violation=float(violation), converged=converged,
                         status=status, iterations=iterations, qp_failures=qp_failures,
                         elapsed_s=time.monotonic() - start)


def _finite_linearization(lin: Linearization) -> bool:
    return bool(
        math.isfinite(lin.cost) and np.all(np.isfinite(lin.gradient))
        and np.all(np.isfinite(lin.eq)) and np.all(np.isfinite(lin.ineq))
        and np.all(np.isfinite(lin.eq_jacobian)) and np.all(np.isfinite(lin.ineq_jacobian))
        and (lin.hessian is None or np.all(np.isfinite(lin.hessian))))
