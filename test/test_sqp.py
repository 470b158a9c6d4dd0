"""The SQP on problems with known optima, its QPs and backends, its stopping test, its faults."""

import math

import numpy as np
import pytest

from mpm_ros.core.errors import ConfigError
from mpm_ros.core.generic import FunctionSpec
from mpm_ros.core.linearization import Evaluation, Linearization
from mpm_ros.core.qp import DaqpSolver, OsqpSolver, QpLayout, QpProblem, elastic
from mpm_ros.core.sqp import (
    SqpSettings,
    SqpSolver,
    build_qp,
    damped_bfgs,
)

NO_KEYS = np.zeros(0, dtype=np.int64)


class Sphere:
    """min c·x on the unit sphere x·x = 1 with bounds x_0 <= 0.3 and an inequality x_1 <= 0.4.

    The optimum has the curved equality, a bound and the inequality active at once (checked by
    hand below). Without equalities to project on, ``project`` is a radial projection.
    """

    tangent_dim = 3
    gradient_scale = 1.0
    compared_offset = 0

    def __init__(self, c):
        self.c = np.asarray(c, dtype=float)

    def step_bounds(self, x):
        return np.array([-np.inf, -np.inf, -np.inf]), np.array([0.3 - x[0], np.inf, np.inf])

    def integrate(self, x, dx):
        out = x + dx
        out[0] = min(out[0], 0.3)
        return out

    def difference(self, x0, x1):
        return x1 - x0

    def project(self, x, near=None):
        # Not onto the sphere: the SQP must handle the curved equality itself here.
        return x

    def evaluate(self, x):
        return Evaluation(x=np.array(x), cost=float(self.c @ x), eq=np.array([x @ x - 1.0]),
                          group_keys=np.array([0]), group_values=np.array([x[1] - 0.4]))

    def enrich(self, lin, trial):
        return lin

    def linearize(self, evaluation, refine, curvature=True):
        x = evaluation.x
        return Linearization(evaluation=evaluation, gradient=self.c.copy(), curvature=None,
                             eq_jacobian=2.0 * x[None, :], ineq=np.array([x[1] - 0.4]),
                             ineq_jacobian=np.array([[0.0, 1.0, 0.0]]),
                             ineq_groups=np.array([0]), ineq_keys=np.array([0]))


class Wedge:
    """min x_1 + 0.1·x_0² above the V x_1 >= |x_0| − 1: one group of two pieces (a kink).

    Like a distance between polytopes: the group's value is the larger piece; a plain
    linearization holds only that piece (the witness), a refined one both. The optimum is the
    corner (0, −1), where both pieces are active with multipliers 0.5.
    """

    tangent_dim = 2
    gradient_scale = 1.0
    compared_offset = 0
    PIECES = np.array([[1.0, -1.0], [-1.0, -1.0]])  # piece i: PIECES[i]·x − 1 <= 0

    def __init__(self):
        self.refined = []  # the refine flag of each linearization, in order

    def step_bounds(self, x):
        return np.full(2, -np.inf), np.full(2, np.inf)

    def integrate(self, x, dx):
        return x + dx

    def difference(self, x0, x1):
        return x1 - x0

    def project(self, x, near=None):
        return x

    def enrich(self, lin, trial):
        return lin

    def evaluate(self, x):
        return Evaluation(x=np.array(x), cost=float(x[1] + 0.1 * x[0] ** 2), eq=np.zeros(0),
                          group_keys=np.array([0]),
                          group_values=np.array([(self.PIECES @ x - 1.0).max()]))

    def linearize(self, evaluation, refine, curvature=True):
        x = evaluation.x
        values = self.PIECES @ x - 1.0
        rows = np.arange(2) if refine else np.array([int(np.argmax(values))])
        self.refined.append(refine)
        return Linearization(evaluation=evaluation, gradient=np.array([0.2 * x[0], 1.0]),
                             curvature=None, eq_jacobian=np.zeros((0, 2)), ineq=values[rows],
                             ineq_jacobian=self.PIECES[rows],
                             ineq_groups=np.zeros(rows.size, dtype=np.int64), ineq_keys=rows)


@pytest.mark.parametrize('x0', [(1.0, 0.1), (-3.0, 2.5)])
def test_a_failed_correction_refines_the_model_before_the_solve_stalls(x0):
    # Sliding along one piece past the corner, the full step violates the other piece and the
    # second-order correction (the witness row shifted) cannot repair it: 'kink' refines from
    # there on; 'adaptive' (the solver before) first stalls, 12 rejected trials each time.
    results = {}
    for mode in ('kink', 'adaptive'):
        problem = Wedge()
        result = SqpSolver(problem, SqpSettings(refine=mode)).solve(np.array(x0))
        assert result.converged and result.refined
        np.testing.assert_allclose(result.x, [0.0, -1.0], atol=1e-6)
        results[mode] = result
    assert SqpSettings().refine == 'kink'
    assert results['kink'].evaluations * 4 < results['adaptive'].evaluations


def test_a_plain_model_of_a_kink_stalls_and_refining_from_the_start_converges():
    never = SqpSolver(Wedge(), SqpSettings(refine='never')).solve(np.array([1.0, 0.1]))
    assert never.status == 'stalled' and not never.refined
    problem = Wedge()
    always = SqpSolver(problem, SqpSettings(refine='always')).solve(np.array([1.0, 0.1]))
    assert always.converged and all(problem.refined)
    np.testing.assert_allclose(always.x, [0.0, -1.0], atol=1e-9)


def sphere_optimum():
    # min −x0 − x1 − x2 with x0 <= 0.3, x1 <= 0.4 on the sphere: both active, x2 = √(1 − .25).
    return np.array([0.3, 0.4, math.sqrt(1.0 - 0.09 - 0.16)])


@pytest.mark.parametrize('qp_solver', ['daqp', 'osqp'])
def test_converges_with_a_bound_an_inequality_and_a_curved_equality_active(qp_solver):
    problem = Sphere([-1.0, -1.0, -1.0])
    result = SqpSolver(problem, SqpSettings(qp_solver=qp_solver)).solve(
        np.array([-0.5, -0.5, 0.7]))
    assert result.status == 'converged'
    np.testing.assert_allclose(result.x, sphere_optimum(), atol=1e-6)
    assert result.kkt_residual <= 1e-4
    assert result.violation <= 1e-8


def test_maximizes_on_the_sphere():
    # max x0 − x2: the bound x0 <= 0.3 is active, the inequality is not: x1 = 0, x2 < 0.
    result = SqpSolver(Sphere([1.0, 0.0, -1.0])).solve(np.array([0.2, 0.1, -0.9]), 'maximize')
    assert result.converged
    np.testing.assert_allclose(result.x, [0.3, 0.0, -math.sqrt(0.91)], atol=1e-6)


def test_box_constrained_quadratic_min_and_max():
    spec = FunctionSpec(cost=lambda x: float((x[0] - 0.3) ** 2 + 2 * (x[1] + 0.2) ** 2),
                        lower=(-1.0, -1.0), upper=(1.0, 1.0), nominal=(0.9, 0.9))
    problem = spec.build()
    solver = SqpSolver(problem)
    low = solver.solve(problem.nominal_x, 'minimize')
    assert low.converged
    np.testing.assert_allclose(low.x, [0.3, -0.2], atol=1e-5)
    high = solver.solve(np.array([-0.5, 0.5]), 'maximize')
    assert high.converged
    np.testing.assert_allclose(high.x, [-1.0, 1.0], atol=1e-9)
    assert high.cost == pytest.approx(1.69 + 2 * 1.44)


def test_rosenbrock_converges_to_its_minimum():
    spec = FunctionSpec(cost=lambda x: float((1 - x[0]) ** 2 + 100 * (x[1] - x[0] ** 2) ** 2),
                        gradient=lambda x: np.array([
                            -2 * (1 - x[0]) - 400 * x[0] * (x[1] - x[0] ** 2),
                            200 * (x[1] - x[0] ** 2)]),
                        lower=(-2.0, -2.0), upper=(2.0, 2.0), nominal=(-1.0, 1.5))
    problem = spec.build()
    result = SqpSolver(problem, SqpSettings(max_iterations=500)).solve(problem.nominal_x)
    assert result.converged
    np.testing.assert_allclose(result.x, [1.0, 1.0], atol=1e-3)


def test_a_stalled_solve_is_not_called_converged():
    # Too few iterations for the sphere from far away: the status says so.
    result = SqpSolver(Sphere([-1.0, -1.0, -1.0]), SqpSettings(max_iterations=2)).solve(
        np.array([-0.9, -0.1, 0.1]))
    assert result.status == 'iteration_limit' and not result.converged
    assert result.kkt_residual > 1e-4


def test_deadline_cuts_a_solve_short():
    result = SqpSolver(Sphere([1.0, 1.0, 1.0])).solve(np.array([0.3, 0.9, 0.0]), deadline=0.0)
    assert result.status == 'deadline' and not result.converged and result.iterations == 0


def test_nonfinite_start_is_reported_not_raised():
    spec = FunctionSpec(cost=lambda x: float('nan'), lower=(-1.0,), upper=(1.0,))
    problem = spec.build()
    result = SqpSolver(problem).solve(problem.nominal_x)
    assert result.status == 'nonfinite' and not result.converged


def test_qp_matrices_have_the_documented_layout():
    problem = Sphere([1.0, 2.0, 3.0])
    x = np.array([0.6, 0.8, 0.0])
    lin = problem.linearize(problem.evaluate(x), False)
    lower, upper = problem.step_bounds(x)
    qp = build_qp(lin, 2.0 * np.eye(3), lower, upper, max_step=0.1, sign=-1.0)
    np.testing.assert_allclose(qp.c, [-1.0, -2.0, -3.0])
    np.testing.assert_allclose(qp.A_eq, [[1.2, 1.6, 0.0]])
    np.testing.assert_allclose(qp.b_eq, [0.0])
    np.testing.assert_allclose(qp.A_in, [[0.0, 1.0, 0.0]])
    assert qp.b_in[0] == pytest.approx(-0.4)
    # The step box meets the bound x0 <= 0.3 (dx0 <= −0.3 here).
    np.testing.assert_allclose(qp.upper, [-0.3, 0.1, 0.1])
    np.testing.assert_allclose(qp.lower, [-0.1, -0.1, -0.1])


def random_qp(seed, n=8, m_eq=2, m_in=6):
    """A random strictly convex QP with a known feasible point (so it has a solution)."""
    rng = np.random.default_rng(seed)
    M = rng.normal(size=(n, n))
    feasible = rng.uniform(-0.4, 0.4, n)
    A_eq, A_in = rng.normal(size=(m_eq, n)), rng.normal(size=(m_in, n))
    return QpProblem(P=M @ M.T + np.eye(n), c=5.0 * rng.normal(size=n), A_eq=A_eq,
                     b_eq=A_eq @ feasible, A_in=A_in,
                     b_in=A_in @ feasible + rng.uniform(0.0, 0.2, m_in), lower=np.full(n, -0.5),
                     upper=np.full(n, 0.5))


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_qp_backends_agree_and_their_multipliers_satisfy_stationarity(seed):
    qp = random_qp(seed)
    daqp, osqp = DaqpSolver().solve(qp), OsqpSolver().solve(qp)
    assert daqp.solved and osqp.solved
    np.testing.assert_allclose(daqp.x, osqp.x, atol=1e-6)
    for solution in (daqp, osqp):
        residual = qp.P @ solution.x + qp.c + qp.A_eq.T @ solution.eq_multipliers + \
            qp.A_in.T @ solution.ineq_multipliers + solution.bound_multipliers
        assert np.abs(residual).max() < 1e-6
        assert np.all(solution.ineq_multipliers >= 0.0)
        # Complementarity: multipliers only on active rows and bounds.
        slack = qp.b_in - qp.A_in @ solution.x
        assert np.abs(solution.ineq_multipliers * slack).max() < 1e-6
        at_bound = np.isclose(np.abs(solution.x), 0.5, atol=1e-7)
        assert np.all(np.abs(solution.bound_multipliers[~at_bound]) < 1e-6)


def test_inconsistent_rows_are_infeasible_and_the_elastic_qp_solves_them():
    n = 2
    qp = QpProblem(P=np.eye(n), c=np.zeros(n), A_eq=np.zeros((0, n)), b_eq=np.zeros(0),
                   A_in=np.array([[1.0, 0.0], [-1.0, 0.0]]), b_in=np.array([-1.0, -1.0]),
                   lower=np.full(n, -5.0), upper=np.full(n, 5.0))
    assert DaqpSolver().solve(qp).status == 'infeasible'
    soft = elastic(qp, penalty=10.0)
    solution = soft.step(DaqpSolver().solve(soft.qp))
    assert solution.solved and solution.x.shape == (n,)
    # x0 >= 1 and x0 <= −1 cannot both hold: the ℓ1 slacks split the difference.
    assert -1.0 - 1e-6 <= solution.x[0] <= 1.0 + 1e-6
    assert np.all(solution.ineq_multipliers <= 10.0 + 1e-3)


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_an_elastic_qp_started_at_its_slacks_bounds_has_the_same_solution(seed):
    """DAQP started with the slacks at 0 (at_lower) solves the elastic QP it solves cold."""
    qp = random_qp(seed, m_in=30)
    inconsistent = QpProblem(qp.P, qp.c, qp.A_eq, qp.b_eq, qp.A_in, qp.b_in - 1.5, qp.lower,
                             qp.upper)
    assert DaqpSolver().solve(inconsistent).status == 'infeasible'
    soft = elastic(inconsistent, penalty=100.0)
    cold = DaqpSolver().solve(soft.qp)
    warm = DaqpSolver().solve(soft.qp, soft.layout.slacks)
    assert cold.solved and warm.solved
    np.testing.assert_allclose(warm.x, cold.x, atol=1e-6)
    np.testing.assert_allclose(warm.ineq_multipliers, cold.ineq_multipliers, atol=1e-5)
    assert warm.iterations <= cold.iterations
    assert OsqpSolver().solve(soft.qp, soft.layout.slacks).solved  # accepted, ignored


def test_qp_backends_refuse_bad_data_without_raising():
    qp = random_qp(3)
    bad = QpProblem(qp.P, np.full(qp.dim, np.nan), qp.A_eq, qp.b_eq, qp.A_in, qp.b_in,
                    qp.lower, qp.upper)
    assert DaqpSolver().solve(bad).status == 'failed'
    assert OsqpSolver().solve(bad).status == 'failed'


def test_damped_bfgs_stays_positive_definite_and_skips_kinks():
    B = np.eye(3)
    s = np.array([1.0, 0.0, 0.0])
    # Negative curvature along s: the damped update keeps B ≻ 0.
    updated = damped_bfgs(B, s, np.array([-1.0, 0.0, 0.0]))
    assert np.all(np.linalg.eigvalsh(updated) > 0)
    # A huge gradient jump (a kink) is not taken as curvature.
    assert np.array_equal(damped_bfgs(B, s, np.array([1e7, 0.0, 0.0]), max_curvature=1e4), B)
    # A consistent secant pair is reproduced: B⁺ s = y.
    y = np.array([3.0, 1.0, 0.0])
    np.testing.assert_allclose(damped_bfgs(B, s, y) @ s, y)


@pytest.mark.parametrize('bad', [dict(max_iterations=0), dict(kkt_tolerance=0.0),
                                 dict(max_step=-1.0), dict(armijo=0.7), dict(backtrack=1.0),
                                 dict(hessian='newton'), dict(qp_solver='gurobi'),
                                 dict(refine='sometimes'), dict(box_growth=0.5),
                                 dict(box_full_fraction=1.5), dict(penalty_margin=math.nan),
                                 dict(penalty_memory=1.0), dict(infeasible_penalty_growth=0.9),
                                 dict(penalty_descent=0.0), dict(elastic_penalty_factor=0.1),
                                 dict(elastic_penalty_cut=1.0)])
def test_bad_settings_are_refused(bad):
    with pytest.raises(ConfigError):
        SqpSettings(**bad)


def test_a_bad_step_control_factor_is_refused_with_its_range():
    with pytest.raises(ConfigError, match=r'elastic_penalty_cut must be in \(0, 1\), got 1.0'):
        SqpSettings(elastic_penalty_cut=1.0)


@pytest.mark.parametrize('bounds_first', [False, True])
def test_the_qp_layout_tiles_the_constraints_and_the_elastic_variables(bounds_first):
    layout = QpLayout.of(random_qp(0, n=5, m_eq=2, m_in=3), bounds_first)
    # DAQP's order: bounds, equalities, inequalities; OSQP's: equalities, inequalities, bounds.
    expected = {'bounds': (0, 5), 'eq': (5, 7), 'ineq': (7, 10)} if bounds_first else \
        {'eq': (0, 2), 'ineq': (2, 5), 'bounds': (5, 10)}
    assert {name: (getattr(layout, name).start, getattr(layout, name).stop)
            for name in expected} == expected
    assert layout.size == 10
    elastic_blocks = [layout.variables, layout.eq_surplus, layout.eq_deficit, layout.ineq_slack]
    assert [(b.start, b.stop) for b in elastic_blocks] == [(0, 5), (5, 7), (7, 9), (9, 12)]
    assert (layout.slacks.start, layout.slacks.stop) == (5, 12) == (5, layout.elastic_dim)


def test_unknown_sense_is_refused_with_the_choices():
    with pytest.raises(ConfigError, match='valid: maximize, minimize'):
        SqpSolver(Sphere([1.0, 1.0, 1.0])).solve(np.zeros(3), 'sideways')  # type: ignore[arg-type]


def test_solvers_run_on_one_blas_thread_and_restore_the_users():
    from threadpoolctl import threadpool_info

    from mpm_ros.core.blas import one_blas_thread

    def blas_threads():
        return [pool['num_threads'] for pool in threadpool_info() if pool['user_api'] == 'blas']

    before = blas_threads()
    inside = one_blas_thread(blas_threads)()
    assert inside and all(n == 1 for n in inside)
    assert blas_threads() == before


def test_an_inconsistent_qp_that_defeats_a_high_slack_price_still_gives_a_step():
    # Recorded from a uniform start on WAREC-1 (S1): rows violated by up to 0.62 m, a BFGS
    # matrix of condition 1e8, the merit's penalty at its cap. At the slack price 10 × 1e4
    # both DAQP and OSQP fail on the elastic QP; a lower price still gives a step.
    from pathlib import Path

    data = np.load(Path(__file__).parent / 'data' / 'elastic_qp_uniform_start.npz')
    qp = QpProblem(*(data[k] for k in ('P', 'c', 'A_eq', 'b_eq', 'A_in', 'b_in', 'lower',
                                       'upper')))
    penalty = float(data['penalty'])
    assert not DaqpSolver().solve(qp).solved
    assert not DaqpSolver().solve(elastic(qp, 10.0 * penalty).qp).solved
    solution, relaxed = SqpSolver(None)._solve_qp(qp, penalty)  # type: ignore[arg-type]
    assert relaxed and solution.solved
    assert np.all(solution.x >= qp.lower - 1e-9) and np.all(solution.x <= qp.upper + 1e-9)
