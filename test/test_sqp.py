"""The SQP on small problems with known optima, the QP it builds, and its failure handling."""

import math

import numpy as np
import pytest

from mpm_ros.core.errors import ConfigError
from mpm_ros.core.generic import FunctionSpec
from mpm_ros.core.sqp import Evaluation, Linearization, SqpSettings, SqpSolver, build_qp


class Circle:
    """min/max x + y on the unit circle x² + y² = 1, with x <= 0.5 (known optima)."""

    tangent_dim, eq_dim, ineq_dim = 2, 1, 1

    def step_bounds(self, x):
        return np.full(2, -np.inf), np.full(2, np.inf)

    def integrate(self, x, dx):
        return x + dx

    def linearize(self, x, with_hessian):
        return Linearization(
            cost=float(x.sum()), gradient=np.ones(2),
            hessian=np.zeros((2, 2)) if with_hessian else None,
            eq=np.array([x @ x - 1.0]), eq_jacobian=2.0 * x[None, :],
            ineq=np.array([x[0] - 0.5]), ineq_jacobian=np.array([[1.0, 0.0]]))

    def evaluate(self, x):
        return Evaluation(cost=float(x.sum()), eq=np.array([x @ x - 1.0]),
                          ineq=np.array([x[0] - 0.5]))


# A linear cost has no curvature to steer by: the trust region alone makes progress (slowly).
LINEAR = SqpSettings(max_iterations=600)


def test_minimizes_on_the_circle():
    result = SqpSolver(Circle(), LINEAR).solve(np.array([0.3, 0.9]), 'minimize')
    assert result.converged and result.status == 'converged'
    # A linear cost on a circle is flat to first order at the optimum: the position is known
    # less tightly than the value.
    assert result.cost == pytest.approx(-math.sqrt(2.0), abs=1e-3)
    np.testing.assert_allclose(result.x, [-math.sqrt(0.5)] * 2, atol=2e-2)
    assert result.violation < 1e-3


def test_maximizes_on_the_circle_with_the_inequality_active():
    result = SqpSolver(Circle(), LINEAR).solve(np.array([-0.9, 0.2]), 'maximize')
    assert result.cost == pytest.approx(0.5 + math.sqrt(0.75), abs=2e-3)
    np.testing.assert_allclose(result.x, [0.5, math.sqrt(0.75)], atol=2e-2)
    assert result.violation < 1e-3


def test_box_constrained_quadratic_min_and_max():
    spec = FunctionSpec(cost=lambda x: float((x[0] - 0.3) ** 2 + 2 * (x[1] + 0.2) ** 2),
                        lower=(-1.0, -1.0), upper=(1.0, 1.0), nominal=(0.9, 0.9))
    problem = spec.build()
    solver = SqpSolver(problem)
    low = solver.solve(problem.nominal_x, 'minimize')
    np.testing.assert_allclose(low.x, [0.3, -0.2], atol=1e-3)
    high = solver.solve(np.array([-0.5, 0.5]), 'maximize')
    np.testing.assert_allclose(high.x, [-1.0, 1.0], atol=1e-9)
    assert high.cost == pytest.approx(1.69 + 2 * 1.44)


def test_rosenbrock_converges_with_exact_gradient():
    spec = FunctionSpec(cost=lambda x: float((1 - x[0]) ** 2 + 100 * (x[1] - x[0] ** 2) ** 2),
                        gradient=lambda x: np.array([
                            -2 * (1 - x[0]) - 400 * x[0] * (x[1] - x[0] ** 2),
                            200 * (x[1] - x[0] ** 2)]),
                        lower=(-2.0, -2.0), upper=(2.0, 2.0), nominal=(-1.0, 1.5))
    problem = spec.build()
    result = SqpSolver(problem, SqpSettings(max_iterations=200)).solve(problem.nominal_x)
    assert result.converged
    np.testing.assert_allclose(result.x, [1.0, 1.0], atol=2e-2)


def test_deadline_cuts_a_solve_short():
    result = SqpSolver(Circle()).solve(np.array([0.3, 0.9]), deadline=0.0)
    assert result.status == 'deadline' and not result.converged and result.iterations == 0


def test_nonfinite_start_is_reported_not_raised():
    spec = FunctionSpec(cost=lambda x: float('nan'), lower=(-1.0,), upper=(1.0,))
    problem = spec.build()
    result = SqpSolver(problem).solve(problem.nominal_x)
    assert not result.converged


def test_qp_matrices_have_the_documented_layout():
    lin = Circle().linearize(np.array([0.6, 0.8]), with_hessian=True)
    qp = build_qp(lin, np.full(2, -np.inf), np.full(2, np.inf), trust_radius=0.1,
                  penalty=7.0, sense='maximize', regularization=1e-4)
    # z = [dx (2), s+ (1), s- (1), t (1)]
    assert qp.P.shape == (5, 5) and qp.A.shape == (1 + 1 + 5, 5)
    np.testing.assert_allclose(qp.q, [-1.0, -1.0, 7.0, 7.0, 7.0])
    np.testing.assert_allclose(qp.A[0], [1.2, 1.6, -1.0, 1.0, 0.0])
    np.testing.assert_allclose(qp.A[1], [1.0, 0.0, 0.0, 0.0, -1.0])
    np.testing.assert_allclose(qp.lower[2:4], -0.1)
    np.testing.assert_allclose(qp.upper[2:4], 0.1)
    assert qp.upper[1] == pytest.approx(-0.1)  # g = 0.6 - 0.5


def test_bad_settings_are_refused():
    with pytest.raises(ConfigError, match='trust_radius'):
        SqpSettings(trust_radius=-1.0)
    with pytest.raises(ConfigError, match='sense'):
        SqpSolver(Circle()).solve(np.zeros(2), 'sideways')  # type: ignore[arg-type]
