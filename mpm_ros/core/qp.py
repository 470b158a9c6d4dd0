"""Convex QPs of the SQP, solved exactly by a dense active-set solver (DAQP) or by OSQP.

Every QP has the form

    minimize    ½ dᵀ P d + cᵀ d
    subject to  A_eq d = b_eq,   A_in d <= b_in,   lower <= d <= upper

with P positive definite. A solution carries the multipliers of the stationarity condition

    P d + c + A_eqᵀ ν + A_inᵀ μ + w = 0,   μ >= 0,   w_i >= 0 at an upper bound, <= 0 at a lower,

in that sign convention whichever backend solved it, so the SQP reads KKT residuals the same
way. :class:`QpLayout` names, once for both backends and the elastic form, where each block
of rows, bounds and variables sits. :func:`elastic` turns a QP whose constraints may be
inconsistent into one that always has a solution: each row gets non-negative slacks priced at
``penalty`` per unit (the ℓ1 elastic mode of Sℓ1QP); its multipliers are then bounded by the
penalty.

DAQP (dual active set, exact to machine precision on these small dense problems, ~30 µs for
34 variables and 40 rows) is the default; OSQP (ADMM) stays available with tight tolerances and
solution polishing, slower but independent.
"""

from __future__ import annotations

from collections.abc import Callable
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
# A compiled SQP loop's QP solved in Python once one was inconsistent (native/sqp.hpp's
# Relaxation): from (P, c, A_eq, b_eq, A_in, b_in, lower, upper, penalty) the step, elastic
# when the rows are inconsistent, and its multipliers: (x, eq, ineq, bound, elastic); None
# when no form was solved.
RelaxedStep = tuple[FloatArray, FloatArray, FloatArray, FloatArray, bool]
Relaxation = Callable[[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray,
                       FloatArray, FloatArray, float], 'RelaxedStep | None']
QpSolverName = Literal['daqp', 'osqp']
QP_SOLVERS: tuple[QpSolverName, ...] = ('daqp', 'osqp')
INFINITY = 1e30  # DAQP's and OSQP's "no bound"
DAQP_EQUALITY = 5  # DAQP's constraint-type flag of an equality row
DAQP_ACTIVE_LOWER = 3  # DAQP's flags of a bound in the starting working set, at its lower side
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
class QpLayout:
    """Where each block of one QP sits, declared once for both backends and the elastic form.

    A backend stacks the constraints, simple bounds included, into one vector of ``size``
    entries: [equality rows | inequality rows | bounds] (OSQP's l <= A z <= u), or with the
    bounds first (DAQP). ``eq``, ``ineq`` and ``bounds`` index that vector (and the
    backend's multipliers). ``variables`` and the slack blocks index the variables
    z = [d | s⁺ | s⁻ | t] of the QP's ℓ1 elastic form (:func:`elastic`).
    """

    n: int
    n_eq: int
    n_in: int
    bounds_first: bool = False

    @classmethod
    def of(cls, qp: QpProblem, bounds_first: bool = False) -> QpLayout:
        """The layout of ``qp``'s data."""
        return cls(qp.dim, int(qp.b_eq.size), int(qp.b_in.size), bounds_first)

    @property
    def n_rows(self) -> int:
        """Number of constraint rows (equalities and inequalities)."""
        return self.n_eq + self.n_in

    @property
    def size(self) -> int:
        """Length of the stacked constraint vector (rows and bounds)."""
        return self.n_rows + self.n

    @property
    def rows(self) -> slice:
        """The equality and inequality rows, in that order."""
        start = self.n if self.bounds_first else 0
        return slice(start, start + self.n_rows)

    @property
    def eq(self) -> slice:
        """The equality rows."""
        start = self.rows.start
        return slice(start, start + self.n_eq)

    @property
    def ineq(self) -> slice:
        """The inequality rows."""
        return slice(self.eq.stop, self.rows.stop)

    @property
    def bounds(self) -> slice:
        """The simple bounds lower <= d <= upper."""
        start = 0 if self.bounds_first else self.n_rows
        return slice(start, start + self.n)

    def stack(self, bounds: FloatArray | float, eq: FloatArray | float,
              ineq: FloatArray | float) -> FloatArray:
        """One value per bound and row, each block where this layout puts it (or one for all)."""
        out = np.empty(self.size)
        out[self.bounds], out[self.eq], out[self.ineq] = bounds, eq, ineq
        return out

    def matrix(self, qp: QpProblem) -> FloatArray:
        """The constraint matrix of ``qp`` in this layout: its rows, and I for the bounds."""
        A = np.zeros((self.size, self.n))
        A[self.eq], A[self.ineq], A[self.bounds] = qp.A_eq, qp.A_in, np.eye(self.n)
        return A

    @property
    def n_slack(self) -> int:
        """Number of slacks of the elastic form: s⁺ and s⁻ per equality, t per inequality."""
        return 2 * self.n_eq + self.n_in

    @property
    def elastic_dim(self) -> int:
        """Number of variables of the elastic form."""
        return self.n + self.n_slack

    @property
    def variables(self) -> slice:
        """The original variables d."""
        return slice(0, self.n)

    @property
    def slacks(self) -> slice:
        """All the slacks [s⁺ | s⁻ | t] of the elastic form."""
        return slice(self.n, self.elastic_dim)

    @property
    def eq_surplus(self) -> slice:
        """The surpluses s⁺: how far each equality's A_eq d exceeds b_eq."""
        return slice(self.n, self.n + self.n_eq)

    @property
    def eq_deficit(self) -> slice:
        """The deficits s⁻: how far each equality's A_eq d falls short of b_eq."""
        return slice(self.eq_surplus.stop, self.eq_surplus.stop + self.n_eq)

    @property
    def ineq_slack(self) -> slice:
        """The slacks t: how far each inequality's A_in d exceeds b_in."""
        return slice(self.eq_deficit.stop, self.elastic_dim)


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
    layout, zeros = QpLayout.of(qp), np.zeros
    return QpSolution(status, zeros(layout.n), zeros(layout.n_eq), zeros(layout.n_in),
                      zeros(layout.n))


def _finite_data(qp: QpProblem) -> bool:
    # One sum per array: NaN or ±inf anywhere makes it non-finite.
    total = float(qp.P.sum() + qp.c.sum() + qp.A_eq.sum() + qp.b_eq.sum() + qp.A_in.sum()
                  + qp.b_in.sum())
    return math.isfinite(total) and bool(np.all(qp.lower <= qp.upper))


class QpSolver(Protocol):
    """Solves :class:`QpProblem` instances."""

    def solve(self, qp: QpProblem, at_lower: slice | None = None) -> QpSolution:
        """The solution, or a non-solved status (never raises on bad data).

        ``at_lower``: variables thought to end at their lower bound (a warm start: the
        solution is the same, only the solver's work changes; a solver may ignore it).
        """


class DaqpSolver:
    """DAQP, the dense dual active-set solver: exact solutions of small strictly convex QPs."""

    def solve(self, qp: QpProblem, at_lower: slice | None = None) -> QpSolution:
        """Solve with simple bounds handled natively and equalities flagged as such.

        DAQP's order (:class:`QpLayout` with ``bounds_first``): the n bounds, then the
        equality rows, then the inequality rows; the arrays are stacked directly in that order
        (this runs once or twice per SQP iteration). ``at_lower`` starts DAQP's working set
        with those lower bounds: on an elastic QP (its slacks at 0) DAQP's own start, the
        unconstrained minimum, puts every slack at −price / ELASTIC_REGULARIZATION and takes
        them back one at a time (measured from uniform starts on S1: 9.5 ms a QP cold, 4.3 ms
        with the slacks' bounds as the start, steps within 1e-4).
        """
        if not _finite_data(qp):
            return _failed(qp, 'failed')
        n, n_eq = qp.dim, qp.b_eq.size
        A = np.vstack([qp.A_eq, qp.A_in])
        upper = np.concatenate([np.minimum(qp.upper, INFINITY), qp.b_eq,
                                np.minimum(qp.b_in, INFINITY)])
        lower = np.concatenate([np.maximum(qp.lower, -INFINITY), qp.b_eq,
                                np.full(qp.b_in.size, -INFINITY)])
        sense = np.zeros(upper.size, dtype=np.int32)
        sense[n:n + n_eq] = DAQP_EQUALITY
        if at_lower is not None:
            sense[at_lower] = DAQP_ACTIVE_LOWER
        x, _, exitflag, info = daqp.solve(np.ascontiguousarray(qp.P), qp.c, A, upper, lower,
                                          sense)
        if exitflag == -1:
            return _failed(qp, 'infeasible')
        if exitflag != 1 or not math.isfinite(float(np.sum(x))):
            return _failed(qp, 'failed')
        lam = np.asarray(info['lam'], dtype=float)
        return QpSolution('solved', np.asarray(x, dtype=float), lam[n:n + n_eq].copy(),
                          np.maximum(lam[n + n_eq:], 0.0), lam[:n].copy(),
                          int(info.get('iterations', 0)))


class OsqpSolver:
    """OSQP with tolerances of 1e-10 and polishing: exact enough for the SQP's KKT tests."""

    def solve(self, qp: QpProblem, at_lower: slice | None = None) -> QpSolution:
        """Stack rows and bounds into OSQP's l <= A z <= u and map its multipliers back.

        ``at_lower`` is ignored (ADMM has no working set to start).
        """
        if not _finite_data(qp):
            return _failed(qp, 'failed')
        layout = QpLayout.of(qp)  # OSQP's order: A's rows, then the bounds as rows of I
        A = sparse.csc_matrix(layout.matrix(qp))
        lower = layout.stack(np.maximum(qp.lower, -INFINITY), qp.b_eq, -INFINITY)
        upper = layout.stack(np.minimum(qp.upper, INFINITY), qp.b_eq,
                             np.minimum(qp.b_in, INFINITY))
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
        return QpSolution('solved', np.asarray(result.x, dtype=float), y[layout.eq].copy(),
                          np.maximum(y[layout.ineq], 0.0), y[layout.bounds].copy(),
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

    Variables z = [d (n), s⁺ (n_eq), s⁻ (n_eq), t (n_in)] (``layout``, the original QP's):
    A_eq d − s⁺ + s⁻ = b_eq,  A_in d − t <= b_in,  slacks >= 0, priced at ``penalty``.
    """

    qp: QpProblem
    layout: QpLayout

    def step(self, solution: QpSolution) -> QpSolution:
        """The original variables' part of an elastic solution."""
        d = self.layout.variables
        return QpSolution(solution.status, solution.x[d], solution.eq_multipliers,
                          solution.ineq_multipliers, solution.bound_multipliers[d],
                          solution.iterations)


def elastic(qp: QpProblem, penalty: float) -> ElasticQp:
    """The ℓ1 elastic version of ``qp`` (always feasible; multipliers bounded by the penalty)."""
    if not (math.isfinite(penalty) and penalty > 0):
        raise ValueError(f'elastic penalty must be finite and > 0, got {penalty!r}')
    layout = QpLayout.of(qp)
    d, slacks, size = layout.variables, layout.slacks, layout.elastic_dim
    P = np.zeros((size, size))
    P[d, d] = qp.P
    P[slacks, slacks] = ELASTIC_REGULARIZATION * np.eye(layout.n_slack)
    c = np.empty(size)
    c[d], c[slacks] = qp.c, penalty
    A_eq = np.zeros((layout.n_eq, size))
    A_eq[:, d] = qp.A_eq
    A_eq[:, layout.eq_surplus] = -np.eye(layout.n_eq)
    A_eq[:, layout.eq_deficit] = np.eye(layout.n_eq)
    A_in = np.zeros((layout.n_in, size))
    A_in[:, d] = qp.A_in
    A_in[:, layout.ineq_slack] = -np.eye(layout.n_in)
    lower, upper = np.empty(size), np.empty(size)
    lower[d], lower[slacks] = qp.lower, 0.0
    upper[d], upper[slacks] = qp.upper, np.inf
    return ElasticQp(QpProblem(P, c, A_eq, qp.b_eq, A_in, qp.b_in, lower, upper), layout)


__all__ = ['DaqpSolver', 'ElasticQp', 'OsqpSolver', 'QP_SOLVERS', 'QpLayout', 'QpProblem',
           'QpSolution', 'QpSolver', 'RelaxedStep', 'Relaxation', 'elastic', 'qp_solver']
