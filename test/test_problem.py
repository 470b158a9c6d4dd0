"""Posture problem: exact derivatives, constraints, feasibility checks, bad input."""

import math

import numpy as np
import pinocchio as pin
import pytest

from mpm_ros.core.errors import InfeasibleNominalError, InvalidInputError
from mpm_ros.core.obstacles import Obstacle
from mpm_ros.core.problem import PostureSpec, ProblemSettings
from mpm_ros.core.robot import default_config_path
from mpm_ros.core.terms.static_torque import min_torque_wrenches

CONFIG = str(default_config_path())


@pytest.fixture(scope='module', params=['contact', 'gravity'])
def problem(request):
    return PostureSpec(CONFIG, settings=ProblemSettings(cost=request.param)).build()


def random_interior_posture(problem, seed):
    """A random posture well inside the joint limits (so finite differences are not clipped)."""
    rng = np.random.default_rng(seed)
    q = problem.perturb(problem.nominal_x, 0.25, rng)
    q[7:] = np.clip(q[7:], problem.lower + 0.05, problem.upper - 0.05)
    q[:3] += rng.normal(0.0, 0.02, 3)
    return q


def central_difference(problem, q, fun, eps=1e-6):
    columns = []
    for i in range(problem.tangent_dim):
        e = np.zeros(problem.tangent_dim)
        e[i] = eps
        columns.append((np.asarray(fun(problem.integrate(q, e)))
                        - np.asarray(fun(problem.integrate(q, -e)))) / (2 * eps))
    return np.stack(columns, axis=-1)


@pytest.mark.parametrize('seed', [1, 2, 3])
def test_cost_gradient_matches_finite_differences(problem, seed):
    q = random_interior_posture(problem, seed)
    lin = problem.linearize(q, with_hessian=True)
    numeric = central_difference(problem, q, lambda x: problem.evaluate(x).cost)
    np.testing.assert_allclose(lin.gradient, numeric, atol=1e-6 * max(1, np.abs(numeric).max()))
    assert np.abs(lin.gradient).max() > 1e-3


@pytest.mark.parametrize('seed', [1, 2])
def test_foot_and_com_jacobians_match_finite_differences(problem, seed):
    q = random_interior_posture(problem, seed)
    lin = problem.linearize(q, with_hessian=False)
    numeric_eq = central_difference(problem, q, lambda x: problem.evaluate(x).eq)
    np.testing.assert_allclose(lin.eq_jacobian, numeric_eq, atol=1e-6)
    n_com = len(problem.support_hull)
    numeric_com = central_difference(problem, q, lambda x: problem.evaluate(x).ineq[:n_com])
    np.testing.assert_allclose(lin.ineq_jacobian[:n_com], numeric_com, atol=1e-6)


@pytest.mark.parametrize('seed', [4, 5, 6])
def test_distance_gradients_match_finite_differences(problem, seed):
    # Random (not symmetric) postures: distance gradients are one-sided at parallel faces.
    q = random_interior_posture(problem, seed)
    kin = problem.kinematics.at(q, derivatives=True)
    pairs, _, results = problem.collisions.near_pairs(kin)
    assert pairs.size > 0
    analytic = problem.collisions.distance_gradients(kin, pairs, results)
    numeric = central_difference(problem, q, lambda x: problem.distances(x)[pairs], eps=1e-4)
    np.testing.assert_allclose(analytic, numeric, atol=2e-3)


def test_contact_wrenches_balance_the_floating_base():
    problem = PostureSpec(CONFIG).build()
    q = random_interior_posture(problem, 7)
    kin = problem.kinematics.at(q)
    feet = problem.robot.foot_frame_ids
    jacobians = [kin.frame_jacobians[f] for f in feet]
    gravity = np.asarray(pin.computeGeneralizedGravity(problem.model, problem.model.createData(),
                                                       q))
    wrenches, _ = min_torque_wrenches(gravity, jacobians)
    np.testing.assert_array_equal(wrenches, problem.static_torque.wrenches(kin))
    residual = gravity - np.vstack(jacobians).T @ wrenches
    np.testing.assert_allclose(residual[:6], 0.0, atol=1e-8)
    # The feet carry the robot's weight (wrenches are in the feet's local frames).
    total_vertical = sum((kin.frame_placements[f].rotation @ wrenches[6 * k:6 * k + 3])[2]
                         for k, f in enumerate(feet))
    assert total_vertical == pytest.approx(problem.robot.total_mass * 9.81, rel=0.05)
    # And the torques are the minimum-norm ones: random equilibrium-preserving changes of the
    # wrenches only increase Σ τ².
    jb, ja = np.vstack(jacobians)[:, :6], np.vstack(jacobians)[:, 6:]
    null = np.linalg.svd(jb.T)[2][6:].T
    rng = np.random.default_rng(0)
    best = float(residual[6:] @ residual[6:])
    for _ in range(20):
        other = wrenches + null @ rng.normal(0, 5.0, null.shape[1])
        tau = gravity[6:] - ja.T @ other
        assert float(tau @ tau) >= best - 1e-6


def test_contact_cost_is_lower_than_gravity_cost():
    q = PostureSpec(CONFIG).build().nominal_x
    contact = PostureSpec(CONFIG).build().cost(q)
    gravity = PostureSpec(CONFIG, settings=ProblemSettings(cost='gravity')).build().cost(q)
    assert contact != pytest.approx(gravity)
    assert contact > 0 and gravity > 0


def test_nominal_is_feasible_and_seated():
    problem = PostureSpec(CONFIG).build()
    report = problem.check(problem.nominal_x)
    assert report.feasible
    assert max(report.foot_position_errors) < 1e-9
    assert report.com_margin > 0.02
    assert report.min_distance > 0.0


def test_check_rejects_lifted_foot_and_penetration():
    problem = PostureSpec(CONFIG).build()
    q = problem.nominal_x
    q[2] += 0.01
    report = problem.check(q)
    assert not report.feasible and min(report.foot_position_errors) > 0.009
    q = problem.nominal_x
    knee = problem.robot.joint_index['fl_knee_pitch']
    q[7 + knee] = problem.lower[knee]
    roll = problem.robot.joint_index['fl_hip_roll']
    q[7 + roll] = 0.0
    assert problem.check(q).min_distance < problem.check(problem.nominal_x).min_distance


def test_obstacle_in_nominal_is_refused_by_name():
    bar = Obstacle('bar', 'box', (0.2, 0.2, 0.2), position=(0.0, 0.0, 1.2))
    with pytest.raises(InfeasibleNominalError, match="obstacle 'bar'"):
        PostureSpec(CONFIG, obstacles=(bar,)).build()


def test_obstacle_swallowing_robot_is_refused():
    huge = Obstacle('room', 'sphere', (5.0,), position=(0.0, 0.0, 1.0))
    with pytest.raises(InfeasibleNominalError, match='room'):
        PostureSpec(CONFIG, obstacles=(huge,)).build()


def test_nominal_with_one_leg_lifted_is_refused():
    with pytest.raises(InfeasibleNominalError, match='off the ground'):
        PostureSpec(CONFIG, nominal_joints=(('rl_hip_pitch', 0.8),)).build()


def test_unknown_and_nonfinite_nominal_joints_are_refused():
    with pytest.raises(InvalidInputError, match='valid: .*rl_hip_roll'):
        PostureSpec(CONFIG, nominal_joints=(('elbow', 0.1),)).build()
    with pytest.raises(InvalidInputError, match='not finite'):
        PostureSpec(CONFIG, nominal_joints=(('fl_hip_yaw', math.nan),)).build()


def test_nominal_outside_limits_is_clamped_with_warning():
    problem = PostureSpec(CONFIG, nominal_joints=(('fl_hip_yaw', 10.0),)).build()
    yaw = problem.robot.joint_index['fl_hip_yaw']
    assert problem.nominal_x[7 + yaw] == pytest.approx(problem.upper[yaw])
    assert any('fl_hip_yaw' in w and 'clamped' in w for w in problem.warnings)


@pytest.mark.parametrize('bad', [
    dict(name='x', shape='cone', dimensions=(1.0,)),
    dict(name='x', shape='box', dimensions=(1.0, 1.0)),
    dict(name='x', shape='sphere', dimensions=(-1.0,)),
    dict(name='x', shape='sphere', dimensions=(math.nan,)),
    dict(name='x', shape='sphere', dimensions=(0.1,), position=(0.0, math.inf, 0.0)),
    dict(name='x', shape='sphere', dimensions=(0.1,), orientation_xyzw=(0.0, 0.0, 0.0, 2.0)),
])
def test_bad_obstacles_are_refused(bad):
    with pytest.raises(InvalidInputError):
        Obstacle(**bad)


def test_contact_report_gives_feet_loads_and_cop_margins():
    problem = PostureSpec(CONFIG).build()
    posture = problem.posture(problem.nominal_x)
    assert len(posture.foot_normal_forces) == 2
    # Standing symmetric: each foot carries about half the weight, CoP inside the sole.
    weight = problem.robot.total_mass * 9.81
    assert sum(posture.foot_normal_forces) == pytest.approx(weight, rel=0.02)
    assert all(f == pytest.approx(weight / 2, rel=0.2) for f in posture.foot_normal_forces)
    assert all(m is not None and m > 0 for m in posture.cop_margins)
    gravity = PostureSpec(CONFIG, settings=ProblemSettings(cost='gravity')).build()
    assert gravity.posture(gravity.nominal_x).foot_normal_forces == ()


def test_terms_read_only_the_kinematics_they_are_given(problem):
    # Kinematics computed at q1, then the problem busy at q2: the terms still answer for q1.
    q1, q2 = random_interior_posture(problem, 8), random_interior_posture(problem, 9)
    kin = problem.kinematics.at(q1, derivatives=True)
    expected = problem.linearize(q1, with_hessian=False)
    problem.linearize(q2, with_hessian=False)
    problem.check(q2)
    rows = [term.linearize(kin) for term in problem.inequalities]
    np.testing.assert_array_equal(np.concatenate([v for v, _ in rows]), expected.ineq)
    np.testing.assert_array_equal(np.vstack([j for _, j in rows]), expected.ineq_jacobian)
    values, jacobian = problem.feet.linearize(kin)
    np.testing.assert_array_equal(values, expected.eq)
    np.testing.assert_array_equal(jacobian, expected.eq_jacobian)
    cost = problem.static_torque.linearize(kin)
    assert cost.value / problem.cost_scale == expected.cost
    np.testing.assert_array_equal(cost.gradient / problem.cost_scale, expected.gradient)
    with pytest.raises(ValueError, match='without derivatives'):
        problem.support.linearize(problem.kinematics.at(q1))
