"""Convex QPs of the SQP, solved exactly by a dense active-set solver (DAQP) or by OSQP.

Every QP has the form

    minimize    ½ dᵀ P d + cᵀ d
    subject to  A_eq d = b_eq,   A_in d <= b_in,   lower <= d <= upper

with P positive definite. A solution carries the multipliers of the stationarity condition

    P d + c + A_eqᵀ ν + A_inᵀ μ + w = 0,   μ >= 0,   w_i >= 0 at an upper bound, <= 0 at a lower,

in that sign convention whichever backend solved it, so the SQP reads KKT residuals the same
way. :func:`elastic` turns a QP whose constraints may be inconsistent into one that always has a
solution: each row gets non-negative slacks priced at ``penalty`` per unit (the ℓ1 elastic mode
of Sℓ1QP); its multipliers are then bounded by the penalty.

DAQP (dual active set, exact to machine precision on these small dense problems, ~30 µs for
34 variables and 40 rows) is the default; OSQP (ADMM) stays available with tight tolerances and
solution polishing, slower but independent.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
import signal
from typing import Literal, Protocol

import daqp
import numpy as np
import osqp
from scipy import sparse

from mpm_ros.core.errors import ConfigError, choices_message
from mpm_ros.core.types import FloatArray

QpStatus = Literal['solved', 'infeasible', 'failed']
QpSolverName = Literal['daqp', 'osqp']
QP_SOLVERS: tuple[str, ...] = ('daqp', 'osqp')
INFINITY = 1e30  # DAQP's and OSQP's "no bound"
DAQP_EQUALITY = 5  # DAQP's constraint-type flag of an equality row
ELASTIC_REGULARIZATION = 1e-4  # curvature on the slacks: keeps DAQP's P well conditioned
OSQP_TOLERANCE = 1e-10
OSQP_MAX_ITERATIONS = 50000


@dataclass(frozen=True)
class QpProblem:
    """One QP (module docstring); dense arrays, infinite bounds as ±inf."""

    P: FloatArray
    c: FloatArray
    A_eq: FloatArray
    b_eq: FloatArray
    A_in: FloatArray
    b_in: FloatArray
    lower: FloatArray
    upper: FloatArray

    @property
    def dim(self) -> int:
        """Number of variables."""
        return int(self.c.shape[0])

    def objective(self, d: FloatArray) -> float:
        """½ dᵀ P d + cᵀ d."""
        return float(0.5 * d @ self.P @ d + self.c @ d)


@dataclass(frozen=True)
class QpSolution:
    """A QP's solution and multipliers (signs as in the module docstring)."""

    status: QpStatus
    x: FloatArray
    eq_multipliers: FloatArray
    ineq_multipliers: FloatArray
    bound_multipliers: FloatArray
    iterations: int = 0

    @property
    def solved(self) -> bool:
        """An optimal solution was found."""
        return self.status == 'solved'


def _failed(qp: QpProblem, status: QpStatus) -> QpSolution:
    zeros = np.zeros
    return QpSolution(status, zeros(qp.dim), zeros(qp.b_eq.size), zeros(qp.b_in.size),
                      zeros(qp.dim))


def _finite_data(qp: QpProblem) -> bool:
    # One sum per array: NaN or ±inf anywhere makes it non-finite.
    total = float(qp.P.sum() + qp.c.sum() + qp.A_eq.sum() + qp.b_eq.sum() + qp.A_in.sum()
                  + qp.b_in.sum())
    return math.isfinite(total) and bool(np.all(qp.lower <= qp.upper))


class QpSolver(Protocol):
    """Solves :class:`QpProblem` instances."""

    def solve(self, qp: QpProblem) -> QpSolution:
        """The solution, or a non-solved status (never raises on bad data)."""


class DaqpSolver:
    """DAQP, the dense dual active-set solver: exact solutions of small strictly convex QPs."""

    def solve(self, qp: QpProblem) -> QpSolution:
        """Solve with simple bounds handled natively and equalities flagged as such."""
        if not _finite_data(qp):
            return _failed(qp, 'failed')
        n, m_eq, m_in = qp.dim, qp.b_eq.size, qp.b_in.size
        A = np.vstack([qp.A_eq, qp.A_in]) if m_eq + m_in else np.zeros((0, n))
        upper = np.concatenate([np.minimum(qp.upper, INFINITY), qp.b_eq,
                                np.minimum(qp.b_in, INFINITY)])
        lower = np.concatenate([np.maximum(qp.lower, -INFINITY), qp.b_eq,
                                np.full(m_in, -INFINITY)])
        sense = np.zeros(n + m_eq + m_in, dtype=np.int32)
        sense[n:n + m_eq] = DAQP_EQUALITY
        x, _, exitflag, info = daqp.solve(np.ascontiguousarray(qp.P), qp.c, A, upper, lower,
                                          sense)
        if exitflag == -1:
            return _failed(qp, 'infeasible')
        if exitflag != 1 or not np.all(np.isfinite(x)):
            return _failed(qp, 'failed')
        lam = np.asarray(info['lam'], dtype=float)
        return QpSolution('solved', np.asarray(x, dtype=float), lam[n:n + m_eq].copy(),
                          np.maximum(lam[n + m_eq:], 0.0), lam[:n].copy(),
                          int(info.get('iterations', 0)))


class OsqpSolver:
    """OSQP with tolerances of 1e-10 and polishing: exact enough for the SQP's KKT tests."""

    def solve(self, qp: QpProblem) -> QpSolution:
        """Stack rows and bounds into OSQP's l <= A z <= u and map its multipliers back."""
        if not _finite_data(qp):
            return _failed(qp, 'failed')
        n, m_eq, m_in = qp.dim, qp.b_eq.size, qp.b_in.size
        A = sparse.csc_matrix(np.vstack([qp.A_eq, qp.A_in, np.eye(n)]))
        lower = np.concatenate([qp.b_eq, np.full(m_in, -INFINITY),
                                np.maximum(qp.lower, -INFINITY)])
        upper = np.concatenate([qp.b_eq, np.minimum(qp.b_in, INFINITY),
                                np.minimum(qp.upper, INFINITY)])
        solver = osqp.OSQP()
        solver.setup(P=sparse.csc_matrix(np.triu(qp.P)), q=qp.c, A=A, l=lower, u=upper,
                     verbose=False, eps_abs=OSQP_TOLERANCE, eps_rel=OSQP_TOLERANCE,
                     polishing=True, max_iter=OSQP_MAX_ITERATIONS, adaptive_rho_interval=25)
        result = solver.solve(raise_error=False)
        status = osqp.SolverStatus(result.info.status_val)
        if status == osqp.SolverStatus.OSQP_SIGINT:
            # OSQP installs its own SIGINT handler during a solve and swallows Ctrl-C.
            signal.raise_signal(signal.SIGINT)
            return _failed(qp, 'failed')
        if status in (osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE,
                      osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE_INACCURATE):
            return _failed(qp, 'infeasible')
        if status != osqp.SolverStatus.OSQP_SOLVED or result.x is None or \
                not np.all(np.isfinite(result.x)):
            return _failed(qp, 'failed')
        y = np.asarray(result.y, dtype=float)
        return QpSolution('solved', np.asarray(result.x, dtype=float), y[:m_eq].copy(),
                          np.maximum(y[m_eq:m_eq + m_in], 0.0), y[m_eq + m_in:].copy(),
                          int(result.info.iter))


def qp_solver(name: str) -> QpSolver:
    """The backend called ``name`` ('daqp' or 'osqp').

    Raises:
        ConfigError: for any other name.

    """
    if name == 'daqp':
        return DaqpSolver()
    if name == 'osqp':
        return OsqpSolver()
    raise ConfigError(choices_message('QP solver', name, QP_SOLVERS))


@dataclass(frozen=True)
class ElasticQp:
    """A QP with ℓ1 slacks on every row, and how to read the original step back.

    Variables z = [d (n), s⁺ (m_eq), s⁻ (m_eq), t (m_in)]:
    A_eq d − s⁺ + s⁻ = b_eq,  A_in d − t <= b_in,  slacks >= 0, priced at ``penalty``.
    """

    qp: QpProblem
    n: int

    def step(self, solution: QpSolution) -> QpSolution:
        """The original variables' part of an elastic solution."""
        n = self.n
        return QpSolution(solution.status, solution.x[:n], solution.eq_multipliers,
                          solution.ineq_multipliers, solution.bound_multipliers[:n],
                          solution.iterations)


def elastic(qp: QpProblem, penalty: float) -> ElasticQp:
    """The ℓ1 elastic version of ``qp`` (always feasible; multipliers bounded by the penalty)."""
    if not (math.isfinite(penalty) and penalty > 0):
        raise ValueError(f'elastic penalty must be finite and > 0, got {penalty!r}')
    n, m_eq, m_in = qp.dim, qp.b_eq.size, qp.b_in.size
    n_slack = 2 * m_eq + m_in
    size = n + n_slack
    P = np.zeros((size, size))
    P[:n, :n] = qp.P
    P[n:, n:] = ELASTIC_REGULARIZATION * np.eye(n_slack)
    c = np.concatenate([qp.c, np.full(n_slack, penalty)])
    A_eq = np.zeros((m_eq, size))
    A_eq[:, :n] = qp.A_eq
    A_eq[:, n:n + m_eq] = -np.eye(m_eq)
    A_eq[:, n + m_eq:n + 2 * m_eq] = np.eye(m_eq)
    A_in = np.zeros((m_in, size))
    A_in[:, :n] = qp.A_in
    A_in[:, n + 2 * m_eq:] = -np.eye(m_in)
    lower = np.concatenate([qp.lower, np.zeros(n_slack)])
    upper = np.concatenate([qp.upper, np.full(n_slack, np.inf)])
    return ElasticQp(QpProblem(P, c, A_eq, qp.b_eq, A_in, qp.b_in, lower, upper), n)


__all__ = ['DaqpSolver', 'ElasticQp', 'OsqpSolver', 'QP_SOLVERS', 'QpProblem', 'QpSolution',
           'QpSolver', 'elastic', 'qp_solver']
