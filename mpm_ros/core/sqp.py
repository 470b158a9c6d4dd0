"""The local solver: a line-search SQP with exact QP steps, stopped on first-order optimality.

The problem (see :class:`SqpProblem`) is

    minimize (or maximize)  f(x)
    subject to  h(x) = 0,   g_k(x) <= 0 for every group k,   lower <= x <= upper (some coordinates)

on a manifold (a floating base): steps dx live in the tangent space. An inequality *group* is
one constraint that may be nonsmooth, such as the signed distance between two convex bodies
(the minimum over the smooth pieces of their surfaces): its linearization may hold several
rows, one per piece, and the group's value is the true constraint.

Each iteration at x_k, with B_k ≻ 0 a damped-BFGS model of the Hessian of the Lagrangian
(initially a multiple of the identity), solves exactly (DAQP by default)

    min_d  ∇f·d + ½ dᵀ B_k d   s.t.  h + J_h d = 0,  g_r + ∇g_r·d <= 0 for every row r,
                                     max(lower − x, −Δ) <= d <= min(upper − x, Δ)

(Δ = ``max_step``; an ℓ1 elastic version when the linearized rows are inconsistent). Its
multipliers give the first-order test: the solve has *converged* when

    ‖∇f + J_hᵀν + J_gᵀμ + w‖₂ <= kkt_tolerance · gradient_scale

with the constraints satisfied to ``eq_tolerance`` / ``ineq_tolerance``, and nothing else is
called converged. The step is globalized by a backtracking line search on the exact ℓ1 merit
φ(x) = ±f(x) + ρ (‖h‖₁ + Σ_k max(g_k, 0)) with Armijo's test on its directional derivative,
after projecting each trial onto h = 0 (the problem's :meth:`~SqpProblem.project`: the feet stay
exactly on their targets, so their curvature never costs a step), and one second-order
correction (the same QP with the constants shifted by the trial's true constraint values) when
the full step fails. The penalty ρ follows the multipliers (Powell's rule) and is raised when
the step's predicted decrease would be negative (Nocedal & Wright, eq. 18.36).

A nonsmooth group changes pieces along a step (a box's nearest face becomes another one): then
the trial's model error is of first order, and the second-order correction, which only shifts
the rows, cannot repair it. From the first step where that happens (``refine='kink'``), or once
the merit cannot decrease any more with the current model, every linearization is *refined*
(for robots: with the extra smooth pieces of the distance groups almost in contact); a refined
model that still cannot decrease the merit takes the pieces the rejected step met
(:meth:`~SqpProblem.enrich`) and otherwise stops as ``stalled``.

This loop is the reference. A problem may offer a compiled one (``compiled_sqp``: the posture
problem on the native engine, :mod:`mpm_ros.core.native`), which :meth:`SqpSolver.solve` then
runs for the BFGS model and the exact QP (``SqpSettings.compiled_loop``); it asks this loop's
QP solver for the QPs after an inconsistent one (a :data:`~mpm_ros.core.qp.Relaxation`), and
where it hands an iteration back this loop takes that iteration from the state it returns and
the compiled loop resumes after it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field
import math
import time
from typing import Literal, cast

import numpy as np

from mpm_ros.core.blas import one_blas_thread
from mpm_ros.core.errors import ConfigError, choices_message
from mpm_ros.core.kkt import first_order
from mpm_ros.core.linearization import Evaluation, Linearization, Sense, SqpProblem
from mpm_ros.core.qp import (
    ELASTIC_REGULARIZATION,
    QP_SOLVERS,
    OsqpSolver,
    QpProblem,
    QpSolution,
    QpSolverName,
    RelaxedStep,
    elastic,
    qp_solver,
)
from mpm_ros.core.types import FloatArray

SqpStatus = Literal['converged', 'stalled', 'iteration_limit', 'deadline', 'qp_failure',
                    'nonfinite']
HessianModel = Literal['bfgs', 'gauss-newton']
HESSIAN_MODELS: tuple[HessianModel, ...] = ('bfgs', 'gauss-newton')
RefineMode = Literal['kink', 'adaptive', 'always', 'never']
REFINE_MODES: tuple[RefineMode, ...] = ('kink', 'adaptive', 'always', 'never')


@dataclass(frozen=True)
class SqpSettings:
    """Tuning of the SQP; the defaults suit costs scaled to O(1) and constraints in metres.

    Attributes:
        max_iterations: cap on QP steps per solve.
        kkt_tolerance: first-order test, relative to the problem's gradient scale.
        eq_tolerance: ‖h‖∞ at which the equalities count as satisfied.
        ineq_tolerance: max g at which the inequalities count as satisfied (distances are
            known to the GJK tolerance, 1e-7 m, so this is not tighter).
        max_step: Δ, the largest change of any tangent coordinate in one step; the box
            shrinks to what the line search accepted and grows back by ``box_growth``.
        min_step: the smallest box.
        box_growth: factor (dimensionless, >= 1) the box grows by after a full step that used
            at least ``box_full_fraction`` of it (never beyond ``max_step``).
        box_full_fraction: share (dimensionless, in (0, 1]) of the box the longest coordinate
            of an accepted full step must reach for the box to grow.
        hessian: 'bfgs' (damped BFGS on the Lagrangian) or 'gauss-newton' (the problem's PSD
            curvature model of the cost alone, recomputed at every point).
        initial_hessian: B_0 = this × I for BFGS.
        max_curvature: BFGS updates implying more curvature than this are skipped.
        qp_solver: 'daqp' (exact, dense active set) or 'osqp' (ADMM, tight tolerances).
        refine: when the linearizations carry the nonsmooth groups' extra pieces: 'kink' (from
            the first step whose second-order correction fails, or once the model stalls),
            'adaptive' (only once the model stalls), 'always', 'never'.
        armijo: sufficient-decrease fraction of the line search.
        backtrack: step reduction factor of the line search.
        max_backtracks: trials per iteration before the solve counts as stalled.
        max_enrichments: times one iteration may add the rows a rejected step revealed.
        initial_penalty: ρ_0 of the merit.
        max_penalty: ρ never exceeds this (a larger one makes the elastic QP ill-conditioned).
        penalty_margin: Powell's rule keeps ρ at least this × the largest QP multiplier
            (dimensionless, >= 1).
        penalty_memory: weight (dimensionless, in [0, 1)) of the previous ρ when Powell's rule
            moves ρ towards ``penalty_margin`` × the largest multiplier.
        infeasible_penalty_growth: factor (dimensionless, >= 1) ρ grows by after a step from
            the elastic QP (linearized constraints inconsistent: feasibility first).
        penalty_descent: share (dimensionless, in (0, 1)) of the ρ-weighted violation a step
            removes that its predicted merit decrease must keep; ρ is raised until it does
            (Nocedal & Wright, eq. 18.36).
        elastic_penalty: the lowest slack price of the elastic QP (units of ρ); the price
            starts at max(this, ``elastic_penalty_factor`` × ρ).
        elastic_penalty_factor: the elastic QP's first slack price is at least this × ρ
            (dimensionless, >= 1).
        elastic_penalty_cut: factor (dimensionless, in (0, 1)) the slack price is cut by
            while the elastic QP fails, down to ``elastic_penalty``.
        regularization: δ added to the Gauss–Newton model's diagonal.
        compiled_loop: run the iterations in the problem's compiled loop when it has one (the
            posture problem on the native engine: ``native/sqp.hpp``, the same steps with an
            exact QP of its own) for the BFGS model and the exact QP; False: this module's
            loop, the reference, whatever the engine.
        compiled_elastic: the compiled loop solves the elastic QP too (an inconsistent QP's
            relaxation) with its dense dual method; False: it hands the solve to this loop
            (DAQP) at its first inconsistent QP — the dual method took about 4.9 ms an
            iteration from uniform starts against about 1 ms for this loop on the kernel
            (`mpm-speed --parts 4`, S1).

    """

    max_iterations: int = 200
    kkt_tolerance: float = 1e-4
    eq_tolerance: float = 1e-8
    ineq_tolerance: float = 1e-6
    max_step: float = 1.0
    min_step: float = 1e-3
    box_growth: float = 2.0
    box_full_fraction: float = 0.5
    hessian: HessianModel = 'bfgs'
    initial_hessian: float = 0.01
    max_curvature: float = 1e4
    qp_solver: QpSolverName = 'daqp'
    refine: RefineMode = 'kink'
    armijo: float = 1e-4
    backtrack: float = 0.5
    max_backtracks: int = 12
    max_enrichments: int = 3
    initial_penalty: float = 1.0
    max_penalty: float = 1e4
    penalty_margin: float = 1.1
    penalty_memory: float = 0.5
    infeasible_penalty_growth: float = 2.0
    penalty_descent: float = 0.5
    elastic_penalty: float = 10.0
    elastic_penalty_factor: float = 10.0
    elastic_penalty_cut: float = 0.1
    regularization: float = 1e-4
    compiled_loop: bool = True
    compiled_elastic: bool = False

    def __post_init__(self) -> None:
        """Refuse values that would make the solver loop, diverge or stop at once."""
        positive = {
            'max_iterations': self.max_iterations, 'kkt_tolerance': self.kkt_tolerance,
            'eq_tolerance': self.eq_tolerance, 'ineq_tolerance': self.ineq_tolerance,
            'max_step': self.max_step, 'min_step': self.min_step,
            'initial_hessian': self.initial_hessian, 'max_curvature': self.max_curvature,
            'max_backtracks': self.max_backtracks, 'initial_penalty': self.initial_penalty,
            'max_penalty': self.max_penalty,
            'elastic_penalty': self.elastic_penalty, 'regularization': self.regularization,
        }
        for name, value in positive.items():
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f'SqpSettings.{name} must be finite and > 0, got {value!r}')
        at_least_one = {
            'box_growth': self.box_growth, 'penalty_margin': self.penalty_margin,
            'infeasible_penalty_growth': self.infeasible_penalty_growth,
            'elastic_penalty_factor': self.elastic_penalty_factor,
        }
        for name, value in at_least_one.items():
            if not (math.isfinite(value) and value >= 1.0):
                raise ConfigError(f'SqpSettings.{name} must be finite and >= 1, got {value!r}')
        ranges = {  # name: (whether the value is in the range, the range)
            'armijo': (0.0 < self.armijo < 0.5, '(0, 0.5)'),
            'backtrack': (0.0 < self.backtrack < 1.0, '(0, 1)'),
            'box_full_fraction': (0.0 < self.box_full_fraction <= 1.0, '(0, 1]'),
            'penalty_memory': (0.0 <= self.penalty_memory < 1.0, '[0, 1)'),
            'penalty_descent': (0.0 < self.penalty_descent < 1.0, '(0, 1)'),
            'elastic_penalty_cut': (0.0 < self.elastic_penalty_cut < 1.0, '(0, 1)'),
        }
        for name, (inside, valid_range) in ranges.items():
            if not inside:
                raise ConfigError(f'SqpSettings.{name} must be in {valid_range}, '
                                  f'got {getattr(self, name)!r}')
        for choice, chosen, valid in (('hessian', self.hessian, HESSIAN_MODELS),
                                      ('qp_solver', self.qp_solver, QP_SOLVERS),
                                      ('refine', self.refine, REFINE_MODES)):
            if chosen not in valid:
                raise ConfigError(choices_message(f'SqpSettings.{choice}', chosen, valid))


@dataclass(frozen=True)
class SqpResult:
    """Outcome of one local solve.

    Attributes:
        x: the final point.
        cost: f(x) in the problem's units.
        status: 'converged' (the first-order test passed), 'stalled' (no step decreases the
            merit), 'iteration_limit', 'deadline' (cut by the time budget or a cancel),
            'qp_failure' or 'nonfinite'.
        iterations: QP steps taken.
        evaluations: problem evaluations (trial points included).
        kkt_residual: the last relative first-order residual (with the QP's multipliers).
        violation: max(‖h‖∞, max g) at x.
        refined: whether the refined linearization was in use at the end.
        elapsed_s: wall-clock time of the solve, seconds.
        hessian: the final quasi-Newton matrix (to warm-start a nearby solve), or None.
        linearization: the last linearization (its pieces serve the certificate), or None.

    """

    x: FloatArray
    cost: float
    status: SqpStatus
    iterations: int
    evaluations: int
    kkt_residual: float
    violation: float
    refined: bool
    elapsed_s: float
    hessian: FloatArray | None = None
    linearization: Linearization | None = None

    @property
    def converged(self) -> bool:
        """The first-order test passed."""
        return self.status == 'converged'


def build_qp(lin: Linearization, hessian: FloatArray, step_lower: FloatArray,
             step_upper: FloatArray, max_step: float, sign: float = 1.0) -> QpProblem:
    """The QP of one iteration (module docstring); ``sign`` −1 maximizes."""
    lower = np.maximum(step_lower, -max_step)
    upper = np.minimum(step_upper, max_step)
    return QpProblem(P=hessian, c=sign * lin.gradient, A_eq=lin.eq_jacobian,
                     b_eq=-lin.evaluation.eq, A_in=lin.ineq_jacobian, b_in=-lin.ineq,
                     lower=lower, upper=upper)


def lagrangian_gradient(lin: Linearization, sign: float, eq_multipliers: FloatArray,
                        row_multipliers: dict[int, float]) -> FloatArray:
    """±∇f + J_hᵀν + Σ_r μ_r ∇g_r over the rows of ``lin`` whose key has a multiplier."""
    grad = sign * lin.gradient + lin.eq_jacobian.T @ eq_multipliers
    if not row_multipliers:
        return np.asarray(grad)
    keys = np.fromiter(row_multipliers.keys(), dtype=np.int64, count=len(row_multipliers))
    values = np.fromiter(row_multipliers.values(), dtype=float, count=len(row_multipliers))
    order = np.argsort(keys)
    keys, values = keys[order], values[order]
    # Each row's multiplier by its key (0 where the key has none).
    found = np.minimum(np.searchsorted(keys, lin.ineq_keys), keys.size - 1)
    mu = np.where(keys[found] == lin.ineq_keys, values[found], 0.0)
    return np.asarray(grad + lin.ineq_jacobian.T @ mu)


def damped_bfgs(B: FloatArray, s: FloatArray, y: FloatArray,
                max_curvature: float = math.inf) -> FloatArray:
    """Powell's damped BFGS update of B with the step s and gradient change y (stays ≻ 0).

    An update whose curvature estimate yᵀy / sᵀy exceeds ``max_curvature`` is skipped: across a
    kink of the cost (a change of the active contact rows, a jump of nearest points) the
    gradient difference says nothing about the curvature, and would leave B ill-conditioned.
    """
    Bs = B @ s
    sBs = float(s @ Bs)
    if not sBs > 1e-16:
        return B
    sy = float(s @ y)
    if sy > 0.0 and float(y @ y) > max_curvature * sy:
        return B
    if sy < 0.2 * sBs:
        theta = 0.8 * sBs / (sBs - sy)
        y = theta * y + (1.0 - theta) * Bs
        sy = float(s @ y)
    return B - np.outer(Bs, Bs) / sBs + np.outer(y, y) / sy


def _well_conditioned(B: FloatArray, floor: float, condition: float = 1e8) -> FloatArray:
    """B with its smallest eigenvalues raised to trace(B) / ``condition`` (and >= 1e-3 floor).

    Damped BFGS keeps B ≻ 0 but not well conditioned; the QP solvers need it to be. A
    Cholesky factorization of B − λ_low I proves the common case cheaply (no eigenvalue below
    λ_low); only a failed one pays for the eigendecomposition.
    """
    lowest = max(float(np.trace(B)) / condition, 1e-3 * floor)
    shifted = B.copy()
    shifted.flat[::B.shape[0] + 1] -= lowest
    try:
        np.linalg.cholesky(shifted)
        return B
    except np.linalg.LinAlgError:
        values, vectors = np.linalg.eigh(B)
    return np.asarray((vectors * np.maximum(values, lowest)) @ vectors.T)


def _largest(values: FloatArray) -> float:
    """max(values), 0 for none (the method, not np.max's slower wrapper: a hot path)."""
    return float(values.max()) if values.size else 0.0


def group_model(lin: Linearization, rows: FloatArray) -> dict[int, float]:
    """Each group's model value: the largest of its rows (pieces)."""
    order = np.argsort(lin.ineq_groups, kind='stable')
    groups = lin.ineq_groups[order]
    if not groups.size:
        return {}
    starts = np.flatnonzero(np.concatenate([[True], groups[1:] != groups[:-1]]))
    largest = np.maximum.reduceat(rows[order], starts)
    return dict(zip(groups[starts].tolist(), largest.tolist()))


@dataclass
class _Step:
    """What one QP step knows, for the line search."""

    lin: Linearization
    hessian: FloatArray
    qp: QpProblem
    solution: QpSolution
    model_groups: dict[int, float] = field(default_factory=dict)


@dataclass
class _Search:
    """The outcome of one line search.

    Attributes:
        accepted: the accepted trial's evaluation, or None.
        tried: the trial evaluations made.
        alpha: the accepted step length (1 for a corrected step; 0 when none was accepted).
        rejected: the full step's evaluation when nothing was accepted (what the model missed).
        kink: the second-order correction was tried and rejected: the trial's model error is
            not the groups' curvature, so their pieces changed along the step.

    """

    accepted: Evaluation | None
    tried: int
    alpha: float
    rejected: Evaluation | None = None
    kink: bool = False


@dataclass
class _Iterate:
    """The state one solve carries from iteration to iteration."""

    lin: Linearization
    bfgs: FloatArray
    penalty: float
    box: float
    refined: bool
    evaluations: int = 1
    enrichments: int = 0
    kkt: float = math.inf


@dataclass
class SqpSolver:
    """Minimizes or maximizes one problem from many starts (module docstring)."""

    problem: SqpProblem
    settings: SqpSettings = field(default_factory=SqpSettings)

    def __post_init__(self) -> None:
        """Pick the QP backend."""
        self._qp = qp_solver(self.settings.qp_solver)
        self._qp_name = self.settings.qp_solver
        # The compiled loop's options, built once per settings object (asdict is slow).
        self._options: tuple[SqpSettings, dict[str, object]] | None = None

    def _solve_qp(self, qp: QpProblem, penalty: float) -> tuple[QpSolution, bool]:
        """The QP's solution, elastic when its rows are inconsistent; (solution, elastic)."""
        if self._qp_name != self.settings.qp_solver:
            self._qp = qp_solver(self.settings.qp_solver)
            self._qp_name = self.settings.qp_solver
        solution = self._qp.solve(qp)
        if solution.solved:
            return solution, False
        return self._relaxed(qp, penalty), True

    def _relaxed(self, qp: QpProblem, penalty: float) -> QpSolution:
        """The step of the elastic form of an inconsistent ``qp`` (its price from ``penalty``)."""
        s = self.settings
        price = max(s.elastic_penalty, s.elastic_penalty_factor * penalty)
        soft = elastic(qp, price)
        relaxed = self._qp.solve(soft.qp, soft.layout.slacks)
        while not relaxed.solved and price > s.elastic_penalty:
            # A slack price far above the model's curvature (1e5 against a Hessian of 1e7 and
            # rows violated by decimetres: measured from uniform starts) defeats both solvers;
            # a lower one still gives a step towards feasibility.
            price = max(s.elastic_penalty, s.elastic_penalty_cut * price)
            soft = elastic(qp, price)
            relaxed = self._qp.solve(soft.qp, soft.layout.slacks)
        if not relaxed.solved and not isinstance(self._qp, OsqpSolver):
            # An ill-conditioned elastic QP can defeat the active-set solver: ADMM still copes.
            relaxed = OsqpSolver().solve(soft.qp)
        return soft.step(relaxed)

    def _relax_for_compiled(self, P: FloatArray, c: FloatArray, A_eq: FloatArray,
                            b_eq: FloatArray, A_in: FloatArray, b_in: FloatArray,
                            lower: FloatArray, upper: FloatArray, penalty: float,
                            ) -> RelaxedStep | None:
        """A QP of the compiled loop solved by this loop's QP solver (a Relaxation)."""
        step, relaxed = self._solve_qp(QpProblem(P, c, A_eq, b_eq, A_in, b_in, lower, upper),
                                       penalty)
        if not step.solved:
            return None
        return (step.x, step.eq_multipliers, step.ineq_multipliers, step.bound_multipliers,
                relaxed)

    @one_blas_thread
    def solve(self, x0: FloatArray, sense: Sense = 'minimize', deadline: float | None = None,
              should_stop: Callable[[], bool] | None = None,
              hessian: FloatArray | None = None) -> SqpResult:
        """Run the SQP from x0, cut short at ``deadline`` (monotonic clock) or ``should_stop``.

        ``hessian`` warm-starts the quasi-Newton matrix (e.g. a nearby solve's).

        Raises:
            ConfigError: when ``sense`` is not 'minimize' or 'maximize'.

        """
        if sense not in ('minimize', 'maximize'):
            raise ConfigError(choices_message('sense', sense, ('maximize', 'minimize')))
        start = time.monotonic()
        problem, s = self.problem, self.settings
        sign = 1.0 if sense == 'minimize' else -1.0
        curvature = s.hessian == 'gauss-newton' and sense == 'minimize'
        compiled = self._compiled(np.array(x0, dtype=float), sign, curvature, deadline,
                                  should_stop, hessian)
        if compiled is None:
            it = self._start(np.array(x0, dtype=float), curvature, hessian)
            status: SqpStatus = 'iteration_limit' if it.lin.finite else 'nonfinite'
            iteration = 0
        else:
            it, status, iteration = compiled
        while status == 'iteration_limit' and iteration < s.max_iterations:
            if (deadline is not None and time.monotonic() >= deadline) or \
                    (should_stop is not None and should_stop()):
                status = 'deadline'
                break
            iteration += 1
            lin = it.lin
            model = lin.curvature + s.regularization * np.eye(problem.tangent_dim) \
                if curvature and lin.curvature is not None else it.bfgs
            step_lower, step_upper = problem.step_bounds(lin.x)
            qp = build_qp(lin, model, step_lower, step_upper, it.box, sign)
            solution, relaxed = self._solve_qp(qp, it.penalty)
            if not solution.solved:
                status = 'qp_failure'
                break
            it.kkt = self._kkt(lin, qp, solution, sign, step_lower, step_upper) / \
                problem.gradient_scale
            if self._satisfied(lin.evaluation, it.kkt):
                status = 'converged'
                break
            step = _Step(lin, model, qp, solution)
            removed = self._update_penalty(it, step, relaxed)
            search = self._line_search(step, sign, it.penalty, removed)
            it.evaluations += search.tried
            self._update_box(it, solution.x, search)
            if search.accepted is None:
                status = self._recover(it, search, sign, curvature, step_lower, step_upper)
                continue
            if search.kink and s.refine == 'kink':
                # A distance group changed pieces along the step: from now on the model
                # carries the pieces near contact (the search failed: _recover does it now).
                it.refined = True
            it.enrichments = 0
            new_lin = problem.linearize(search.accepted, it.refined, curvature)
            if new_lin.finite and not curvature:
                self._update_bfgs(it, new_lin, solution, sign)
            it.lin = new_lin
            if not new_lin.finite:
                status = 'nonfinite'
            elif compiled is not None:
                # The iteration the compiled loop handed back is taken: it goes on from here.
                compiled = self._compiled(new_lin.x, sign, curvature, deadline, should_stop,
                                          it.bfgs, (it, iteration))
                if compiled is not None:
                    it, status, iteration = compiled
        ev = it.lin.evaluation
        return SqpResult(x=ev.x, cost=float(ev.cost), status=status, iterations=iteration,
                         evaluations=it.evaluations, kkt_residual=float(it.kkt),
                         violation=max(ev.eq_violation, ev.ineq_violation), refined=it.refined,
                         elapsed_s=time.monotonic() - start,
                         hessian=None if curvature else it.bfgs, linearization=it.lin)

    def _compiled(self, x0: FloatArray, sign: float, curvature: bool, deadline: float | None,
                  should_stop: Callable[[], bool] | None, hessian: FloatArray | None,
                  resume: tuple[_Iterate, int] | None = None,
                  ) -> tuple[_Iterate, SqpStatus, int] | None:
        """The solve by the problem's compiled loop, when it has one for these settings.

        Returns the state where the loop stopped, its status and its iterations; this loop
        takes the iteration the compiled one handed back ('handoff': the status is then
        'iteration_limit') and decides a stall's verdict. ``resume`` (this loop's state at
        the iterate x0 and its iteration count) goes on from there. None: no compiled loop
        (the engine, the Gauss–Newton model, OSQP, ``compiled_loop`` off).
        """
        s = self.settings
        run_compiled = getattr(self.problem, 'compiled_sqp', None)
        if run_compiled is None or not s.compiled_loop or curvature or s.qp_solver != 'daqp':
            return None
        if self._options is None or self._options[0] is not s:
            self._options = (s, {**asdict(s), 'gradient_scale': self.problem.gradient_scale,
                                 'elastic_regularization': ELASTIC_REGULARIZATION})
        options = self._options[1]
        seconds = math.inf if deadline is None else deadline - time.monotonic()
        state = None if resume is None else \
            (resume[0].penalty, resume[0].box, resume[0].refined, resume[0].evaluations,
             resume[1])
        answer = run_compiled(x0, sign, options, seconds, should_stop, hessian,
                              self._relax_for_compiled, state)
        if answer is None:
            return None
        run, lin = answer
        it = _Iterate(lin=lin, bfgs=run.bfgs, penalty=run.penalty, box=run.box,
                      refined=run.refined, evaluations=run.evaluations,
                      enrichments=run.enrichments, kkt=run.kkt)
        status: SqpStatus
        if run.status == 'handoff':
            status = 'iteration_limit'
        elif run.status == 'verdict':
            status = self._verdict(it, sign)
        else:
            status = cast(SqpStatus, run.status)
        return it, status, run.iterations

    def _start(self, x0: FloatArray, curvature: bool, hessian: FloatArray | None) -> _Iterate:
        """The start projected onto the equalities, evaluated and linearized."""
        problem, s = self.problem, self.settings
        projected = problem.project(x0)
        refined = s.refine == 'always'
        ev = problem.evaluate(projected if projected is not None else x0)
        bfgs = s.initial_hessian * np.eye(problem.tangent_dim) if hessian is None else \
            np.array(hessian)
        return _Iterate(lin=problem.linearize(ev, refined, curvature), bfgs=bfgs,
                        penalty=s.initial_penalty, box=s.max_step, refined=refined)

    def _satisfied(self, ev: Evaluation, kkt: float) -> bool:
        """The first-order test (module docstring) with the relative residual ``kkt``."""
        s = self.settings
        return kkt <= s.kkt_tolerance and ev.eq_violation <= s.eq_tolerance and \
            ev.ineq_violation <= s.ineq_tolerance

    def _update_penalty(self, it: _Iterate, step: _Step, relaxed: bool) -> float:
        """Move ρ for the step (Powell's rule, descent, cap); returns the violation it removes.

        Also records the step's model of each group (``step.model_groups``).
        """
        s = self.settings
        lin, solution, d = step.lin, step.solution, step.solution.x
        if not relaxed:
            # Powell's rule; an elastic QP's multipliers are its slack price, not the
            # problem's, and would feed back into that price.
            largest = max(_largest(np.abs(solution.eq_multipliers)),
                          _largest(solution.ineq_multipliers))
            target = s.penalty_margin * largest
            it.penalty = max(target, s.penalty_memory * it.penalty
                             + (1.0 - s.penalty_memory) * target)
        else:
            # The linearized constraints are inconsistent: feasibility first.
            it.penalty *= s.infeasible_penalty_growth
        step.model_groups = group_model(lin, lin.ineq + lin.ineq_jacobian @ d)
        ev = lin.evaluation
        model_violation = float(np.abs(ev.eq + lin.eq_jacobian @ d).sum()) + \
            sum(max(v, 0.0) for v in step.model_groups.values())
        removed = ev.violation - model_violation
        quadratic = step.qp.objective(d)
        if not relaxed and removed > 0.0 and \
                it.penalty * removed - quadratic < s.penalty_descent * it.penalty * removed:
            # Enough weight on the violation the step removes for a descent direction.
            it.penalty = max(it.penalty, quadratic / (1.0 - s.penalty_descent) / removed)
        it.penalty = min(it.penalty, s.max_penalty)
        return removed

    def _update_box(self, it: _Iterate, d: FloatArray, search: _Search) -> None:
        """The step box follows the line search: what was accepted is where the model holds."""
        s = self.settings
        longest = _largest(np.abs(d))
        if search.accepted is not None and search.alpha >= 1.0 and \
                longest >= s.box_full_fraction * it.box:
            it.box = min(s.max_step, s.box_growth * it.box)
        elif search.accepted is not None and search.alpha < 1.0:
            it.box = max(s.min_step, search.alpha * longest)

    def _recover(self, it: _Iterate, search: _Search, sign: float, curvature: bool,
                 step_lower: FloatArray, step_upper: FloatArray) -> SqpStatus:
        """After a line search that accepted nothing: a richer model, or the final verdict.

        Returns 'iteration_limit' to go on (with the refined linearization, or with the pieces
        the rejected step revealed), else 'converged' or 'stalled'.
        """
        problem, s = self.problem, self.settings
        lin = it.lin
        if s.refine in ('kink', 'adaptive') and not it.refined:
            it.refined = True
            it.lin = problem.linearize(lin.evaluation, True, curvature)
            return 'iteration_limit'
        if it.refined and search.rejected is not None and it.enrichments < s.max_enrichments:
            enriched = problem.enrich(lin, search.rejected)
            if enriched is not lin:
                it.enrichments += 1
                it.lin = enriched
                return 'iteration_limit'
        return self._verdict(it, sign, step_lower, step_upper)

    def _verdict(self, it: _Iterate, sign: float, step_lower: FloatArray | None = None,
                 step_upper: FloatArray | None = None) -> SqpStatus:
        """No step helps: 'converged' when the point is first-order stationary, else 'stalled'.

        The point may still be stationary with better multipliers than the QP's (its step is
        where the model, not the problem, points). The step bounds default to the point's.
        """
        problem, s, lin = self.problem, self.settings, it.lin
        if step_lower is None or step_upper is None:
            step_lower, step_upper = problem.step_bounds(lin.x)
        best = first_order(lin, sign, step_lower, step_upper, s.ineq_tolerance * 10)[0]
        it.kkt = best / problem.gradient_scale
        return 'converged' if self._satisfied(lin.evaluation, it.kkt) else 'stalled'

    def _update_bfgs(self, it: _Iterate, new_lin: Linearization, solution: QpSolution,
                     sign: float) -> None:
        """Damped BFGS on the Lagrangian's gradient change, the QP's multipliers held fixed."""
        s, lin = self.settings, it.lin
        held = solution.ineq_multipliers > 0.0
        row_mu = dict(zip(lin.ineq_keys[held].tolist(), solution.ineq_multipliers[held].tolist()))
        y = lagrangian_gradient(new_lin, sign, solution.eq_multipliers, row_mu) - \
            lagrangian_gradient(lin, sign, solution.eq_multipliers, row_mu)
        bfgs = damped_bfgs(it.bfgs, self.problem.difference(lin.x, new_lin.x), y,
                           s.max_curvature)
        it.bfgs = _well_conditioned(bfgs, s.initial_hessian)

    @staticmethod
    def _kkt(lin: Linearization, qp: QpProblem, solution: QpSolution, sign: float,
             step_lower: FloatArray, step_upper: FloatArray) -> float:
        """‖∇L‖₂ with the QP's multipliers; bound multipliers of the step box alone dropped."""
        d, w = solution.x, solution.bound_multipliers
        at_box = ((d >= qp.upper - 1e-12) & (qp.upper < step_upper)) | \
            ((d <= qp.lower + 1e-12) & (qp.lower > step_lower))
        residual = sign * lin.gradient + lin.eq_jacobian.T @ solution.eq_multipliers + \
            lin.ineq_jacobian.T @ solution.ineq_multipliers + np.where(at_box, 0.0, w)
        return math.sqrt(float(residual @ residual))

    def _merit(self, ev: Evaluation, sign: float, penalty: float) -> float:
        if not ev.finite:
            return math.inf
        return sign * ev.cost + penalty * ev.violation

    def _trial(self, lin: Linearization, dx: FloatArray) -> Evaluation | None:
        moved = self.problem.project(self.problem.integrate(lin.x, dx), lin)
        return None if moved is None else self.problem.evaluate(moved)

    def _line_search(self, step: _Step, sign: float, penalty: float, removed: float) -> _Search:
        """Backtrack on the merit from the full step, with one second-order correction."""
        s = self.settings
        lin, d = step.lin, step.solution.x
        merit = self._merit(lin.evaluation, sign, penalty)
        slope = sign * float(lin.gradient @ d) - penalty * removed
        if not slope < 0.0:
            slope = -1e-12
        alpha, tried, kink = 1.0, 0, False
        first: Evaluation | None = None
        for attempt in range(s.max_backtracks):
            trial = self._trial(lin, alpha * d)
            tried += 1
            if trial is not None and \
                    self._merit(trial, sign, penalty) <= merit + s.armijo * alpha * slope:
                return _Search(trial, tried, alpha, kink=kink)
            if attempt == 0:
                first = trial
            if attempt == 0 and trial is not None and trial.finite and \
                    trial.violation > lin.evaluation.violation:
                corrected = self._second_order_correction(step, trial, penalty)
                if corrected is not None:
                    soc = self._trial(lin, corrected)
                    tried += 1
                    if soc is not None and \
                            self._merit(soc, sign, penalty) <= merit + s.armijo * slope:
                        return _Search(soc, tried, 1.0)
                    kink = True
            alpha *= s.backtrack
        return _Search(None, tried, 0.0, first, kink)

    def _second_order_correction(self, step: _Step, trial: Evaluation,
                                 penalty: float) -> FloatArray | None:
        """The QP again, every row of a group shifted by the group's model error at the trial."""
        truth = dict(zip(trial.group_keys.tolist(), trial.group_values.tolist()))
        shift = {k: truth[k] - v for k, v in step.model_groups.items() if k in truth}
        groups = step.lin.ineq_groups.tolist()
        offsets = np.fromiter((shift.get(k, 0.0) for k in groups), dtype=float,
                              count=len(groups))
        qp = step.qp
        corrected = QpProblem(qp.P, qp.c, qp.A_eq, qp.b_eq, qp.A_in, qp.b_in - offsets,
                              qp.lower, qp.upper)
        solution, _ = self._solve_qp(corrected, penalty)
        return solution.x if solution.solved else None


__all__ = ['HESSIAN_MODELS', 'REFINE_MODES', 'SqpResult', 'SqpSettings', 'SqpSolver', 'build_qp',
           'damped_bfgs', 'lagrangian_gradient']
