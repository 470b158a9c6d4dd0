"""Posture problem: exact derivatives, the contact-wrench QP, constraints, checks, bad input."""

import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from scipy.optimize import minimize

from mpm_ros.core.errors import ConfigError, InfeasibleNominalError, InvalidInputError
from mpm_ros.core.obstacles import Obstacle
from mpm_ros.core.problem import PostureSpec, ProblemSettings
from mpm_ros.core.robot import default_config_path
from mpm_ros.core.terms.collisions import Pieces
from mpm_ros.core.types import BASE_NQ

CONFIG = str(default_config_path())
MODES = ['contact', 'unconstrained-wrench', 'gravity']


@pytest.fixture(scope='module', params=MODES)
def problem(request):
    return PostureSpec(CONFIG, settings=ProblemSettings(cost=request.param)).build()


@pytest.fixture(scope='module')
def contact():
    return PostureSpec(CONFIG).build()


@pytest.fixture(scope='module')
def least_squares():
    return PostureSpec(CONFIG, settings=ProblemSettings(cost='unconstrained-wrench')).build()


def standing_posture(problem, seed, sigma=0.25):
    """A random posture well inside the joint limits with both feet on their targets."""
    rng = np.random.default_rng(seed)
    q = problem.perturb(problem.nominal_x, sigma, rng)
    q[7:] = np.clip(q[7:], problem.lower + 0.05, problem.upper - 0.05)
    projected = problem.project(q)
    assert projected is not None
    return projected


def central_difference(problem, q, fun, eps=1e-6):
    columns = []
    for i in range(problem.tangent_dim):
        e = np.zeros(problem.tangent_dim)
        e[i] = eps
        columns.append((np.asarray(fun(problem.integrate(q, e)))
                        - np.asarray(fun(problem.integrate(q, -e)))) / (2 * eps))
    return np.stack(columns, axis=-1)


def linearize(problem, q, refine=False):
    return problem.linearize(problem.evaluate(q), refine)


@pytest.mark.parametrize('seed', [1, 2, 3])
def test_cost_gradient_matches_finite_differences(problem, seed):
    q = standing_posture(problem, seed)
    lin = linearize(problem, q)
    numeric = central_difference(problem, q, lambda x: problem.evaluate(x).cost)
    np.testing.assert_allclose(lin.gradient, numeric, atol=1e-6 * max(1, np.abs(numeric).max()))
    assert np.abs(lin.gradient).max() > 1e-3


def test_contact_gradient_is_exact_with_active_contact_rows(contact):
    # Postures where the holdable wrenches differ from least squares (rows active).
    checked = 0
    for seed in range(40):
        q = standing_posture(contact, seed, sigma=0.35)
        state = contact.evaluate(q).state.torque
        if not (state.holdable and state.active_rows.size):
            continue
        lin = linearize(contact, q)
        numeric = central_difference(contact, q, lambda x: contact.evaluate(x).cost)
        np.testing.assert_allclose(lin.gradient, numeric,
                                   atol=1e-5 * max(1, np.abs(numeric).max()))
        checked += 1
        if checked == 3:
            break
    assert checked == 3


@pytest.mark.parametrize('seed', [1, 2])
def test_foot_and_com_jacobians_match_finite_differences(problem, seed):
    q = standing_posture(problem, seed)
    lin = linearize(problem, q)
    numeric_eq = central_difference(problem, q, lambda x: problem.evaluate(x).eq)
    np.testing.assert_allclose(lin.eq_jacobian, numeric_eq, atol=1e-6)
    n_com = problem.support.dim
    numeric_com = central_difference(problem, q,
                                     lambda x: problem.evaluate(x).group_values[:n_com])
    np.testing.assert_allclose(lin.ineq_jacobian[:n_com], numeric_com, atol=1e-6)


@pytest.mark.parametrize('seed', [4, 5, 6])
def test_witness_rows_are_the_distances_and_their_gradients(contact, seed):
    # Random (not symmetric) postures: distance gradients are one-sided at parallel faces.
    q = standing_posture(contact, seed)
    lin = linearize(contact, q)
    witness = (lin.ineq_keys >= 0) & (lin.ineq_keys % 8 == 0)
    pairs = lin.ineq_groups[witness]
    assert pairs.size > 0
    margin = contact.settings.collision_margin
    np.testing.assert_allclose(lin.ineq[witness], margin - contact.distances(q)[pairs], atol=1e-9)
    numeric = central_difference(contact, q, lambda x: margin - contact.distances(x)[pairs],
                                 eps=1e-4)
    np.testing.assert_allclose(lin.ineq_jacobian[witness], numeric, atol=2e-3)


def test_piece_rows_are_exact_gradients_of_their_pieces(contact):
    # Probed pieces (and the witnesses) are smooth functions: their rows are their gradients.
    q = standing_posture(contact, 11, sigma=0.3)
    lin = linearize(contact, q, refine=True)
    pieces: Pieces = lin.state.pieces
    assert len(pieces) > 0

    def piece_values(x):
        return contact.collisions.rows(contact.kinematics.at(x, True), pieces)[0]

    numeric = central_difference(contact, q, piece_values, eps=1e-6)
    n_com = contact.support.dim
    np.testing.assert_allclose(lin.ineq_jacobian[n_com:], numeric, atol=1e-6)


def test_refined_rows_add_the_pieces_of_a_contact_near_its_margin():
    # An arm resting along a leg: the refined linearization has more than one piece there.
    problem = PostureSpec(CONFIG).build()
    from mpm_ros.core.sqp import SqpSolver
    result = SqpSolver(problem).solve(standing_posture(problem, 3, sigma=0.35))
    plain, refined = linearize(problem, result.x), linearize(problem, result.x, refine=True)
    near = problem.evaluate(result.x).group_values > -problem.settings.probe_band
    if not np.any(near[problem.support.dim:]):
        pytest.skip('no pair near its margin at this minimum')
    assert refined.ineq.size > plain.ineq.size
    # Every piece claims at least the true distance of its pair (up to GJK's tolerance).
    value = dict(zip(refined.evaluation.group_keys, refined.evaluation.group_values))
    for group, row in zip(refined.ineq_groups, refined.ineq):
        assert row <= value[group] + 1e-6


def test_lagrangian_gradient_at_the_linearized_point_matches_the_rows(contact):
    q = standing_posture(contact, 12)
    lin = linearize(contact, q, refine=True)
    rng = np.random.default_rng(0)
    nu, mu = rng.normal(size=12), rng.uniform(0, 1, lin.ineq.size)
    expected = lin.gradient + lin.eq_jacobian.T @ nu + lin.ineq_jacobian.T @ mu
    np.testing.assert_allclose(contact.lagrangian_gradient(q, lin, 1.0, nu, mu), expected,
                               atol=1e-10)


def test_projection_puts_both_feet_on_their_targets(contact):
    rng = np.random.default_rng(5)
    moved = contact.perturb(contact.nominal_x, 0.3, rng)
    assert max(contact.check(moved).foot_position_errors) > 1e-3
    projected = contact.project(moved)
    assert np.abs(contact.evaluate(projected).eq).max() <= 1e-10
    # The base is free: a base lifted 3 m comes back down to where the feet reach the floor.
    lifted = contact.nominal_x
    lifted[2] += 3.0
    assert np.abs(contact.evaluate(contact.project(lifted)).eq).max() <= 1e-10
    broken = contact.nominal_x
    broken[7 + contact.robot.joint_index['rl_knee_pitch']] = math.nan
    assert contact.project(broken) is None


def wrench_qp_by_slsqp(problem, q):
    """The contact-wrench QP solved independently (scipy SLSQP on the same data)."""
    kin = problem.kinematics.at(q, True)
    term = problem.static_torque
    gravity = term.gravity(kin)
    jc = np.vstack([kin.frame_jacobians[f] for f in term.foot_frames])
    jb, ja = jc[:, :6], jc[:, 6:]
    rows = np.zeros((34, 12))
    offsets = np.zeros(34)
    for k, (matrix, bound) in enumerate(problem.contact_rows()):
        rows[17 * k:17 * (k + 1), 6 * k:6 * (k + 1)] = matrix
        offsets[17 * k:17 * (k + 1)] = bound

    def cost(w):
        tau = gravity[6:] - ja.T @ w
        return float(tau @ tau)

    result = minimize(cost, np.tile([0, 0, 700.0, 0, 0, 0], 2),
                      jac=lambda w: -2.0 * ja @ (gravity[6:] - ja.T @ w), method='SLSQP',
                      constraints=[{'type': 'eq', 'fun': lambda w: jb.T @ w - gravity[:6],
                                    'jac': lambda w: jb.T},
                                   {'type': 'ineq', 'fun': lambda w: offsets - rows @ w,
                                    'jac': lambda w: -rows}],
                      options={'ftol': 1e-14, 'maxiter': 1000})
    return result.fun, result.x


def holdable_postures(problem, active, count):
    """Standing postures that can be held, with (or without) active contact rows."""
    found = []
    for seed in range(200):
        q = standing_posture(problem, seed, sigma=0.35)
        state = problem.evaluate(q).state.torque
        if state.holdable and bool(state.active_rows.size) == active:
            found.append(q)
            if len(found) == count:
                return found
    raise AssertionError('not enough such postures in 200 seeds')


@pytest.mark.parametrize('active', [False, True])
def test_wrench_qp_matches_an_independent_solution(contact, active):
    for q in holdable_postures(contact, active, 2):
        state = contact.evaluate(q).state.torque
        value, _ = wrench_qp_by_slsqp(contact, q)
        assert float(state.torques @ state.torques) == pytest.approx(value, rel=1e-6)


# A posture built by hand where least squares pulls: standing on straight legs, leaning left.
# rl (+y) is the left leg, rr the right one. Hip roll = -ankle roll sways both legs 4 deg to the
# left as a parallelogram (the soles stay flat, only the base moves: 66 mm over the left foot).
# Each knee is 3 deg short of the stretched-leg singularity (-0.299 rad), its hip and ankle pitch
# splitting the bend (the soles stay flat): the legs carry axial loads at almost no torque. The
# arms reach out to the left, elbows straight. The COM ends 38 mm beyond the left sole's centre
# line, 12 mm inside its outer edge. (The sway and the arms were tuned on a small grid of these
# few joints so that the COM lies in that band.)
LEAN_LEFT = {
    'rl_hip_roll': -0.07, 'rl_ankle_roll': 0.07, 'rr_hip_roll': -0.07, 'rr_ankle_roll': 0.07,
    'rl_knee_pitch': -0.35, 'rl_hip_pitch': 0.175, 'rl_ankle_pitch': 0.175,
    'rr_knee_pitch': -0.35, 'rr_hip_pitch': 0.175, 'rr_ankle_pitch': 0.175,
    'fl_hip_roll': -1.57, 'fl_knee_pitch': -0.3, 'fr_hip_roll': -0.85, 'fr_knee_pitch': -0.3,
}


def test_a_lean_least_squares_holds_by_pulling_is_held_by_the_contact_wrenches(
        contact, least_squares):
    q = contact.with_joints(LEAN_LEFT)
    # The posture as built: the joints as set (the projection only moved the base), the feet on
    # their targets, nothing in collision, the COM over the left sole beyond its centre line.
    index = contact.robot.joint_index
    for name, value in LEAN_LEFT.items():
        assert q[7 + index[name]] == pytest.approx(value, abs=1e-9)
    assert np.abs(contact.evaluate(q).eq).max() <= 1e-10
    assert contact.check(q).feasible
    com = pin.centerOfMass(contact.model, contact.model.createData(), q)
    left_y = contact.foot_targets[0].translation[1]
    assert left_y + 0.03 < com[1] < left_y + contact.robot.config.feet[0].sole_y[1] - 0.005
    loose, held = least_squares.posture(q), contact.posture(q)
    weight = contact.robot.total_mass * 9.81
    # Both splits hold the base in equilibrium: the feet carry the weight.
    assert sum(loose.foot_normal_forces) == pytest.approx(weight, rel=1e-6)
    assert sum(held.foot_normal_forces) == pytest.approx(weight, rel=1e-6)
    # Least squares carries the weight along the nearly free axial direction of the straight
    # legs and so balances the lean by a lever between the feet: it pulls the right foot down
    # (measured: 1574 N left, -52 N right).
    assert loose.feet[0].normal_force > weight
    assert loose.feet[1].normal_force < -40.0
    assert loose.feet[1].cop_margin is None and loose.feet[1].friction_use is None
    # The contact wrenches keep every foot pushing (the right one at f_min: 1492 N and 30.5 N),
    # its centre of pressure in its sole and its tangential force within friction.
    assert held.holdable and held.feasible
    min_force = contact.contact.min_normal_force
    assert min_force > 0.0
    for load in held.feet:
        assert load.normal_force >= min_force - 1e-6
        assert load.cop_margin is not None and load.cop_margin >= -1e-9
        assert load.friction_use is not None and load.friction_use <= 1.0 + 1e-9
    # ... and are the QP's solution (an independent solver agrees), dearer than least squares.
    value, _ = wrench_qp_by_slsqp(contact, q)
    assert held.cost == pytest.approx(value, rel=1e-6)
    assert held.cost > loose.cost


def test_holdable_wrenches_where_least_squares_pulls_or_tips(contact, least_squares):
    # Standing postures where the least-squares distribution puts a centre of pressure 5 cm
    # or more outside its sole (or pulls); the holdable one keeps every foot pushing, inside
    # its sole and within friction.
    checked = 0
    for q in holdable_postures(contact, True, 12):
        loose, held = least_squares.posture(q), contact.posture(q)
        if not any(m is None or m < -0.05 for m in loose.cop_margins):
            continue
        checked += 1
        assert held.holdable
        min_force = contact.contact.min_normal_force
        for load in held.feet:
            assert load.normal_force >= min_force - 1e-6
            assert load.cop_margin is not None and load.cop_margin >= -1e-9
            assert load.friction_use is not None and load.friction_use <= 1.0 + 1e-9
        assert held.cost > loose.cost  # what can really be held costs more torque
    assert checked >= 2


def test_unholdable_postures_are_infeasible_with_a_reason(contact):
    # Random standing postures whose COM leaves the support polygon: no wrench holds them.
    found = 0
    for seed in range(60):
        q = standing_posture(contact, seed, sigma=0.35)
        report = contact.check(q)
        if report.com_margin > -0.005:
            continue
        assert not report.feasible and not report.holdable
        assert 'no feet wrenches' in report.reason and 'outside the support polygon' in \
            report.reason
        found += 1
    assert found >= 2


def test_a_nominal_that_cannot_be_held_is_refused(tmp_path):
    # Point feet (1 mm soles) and an arm stretched to one side: the COM leaves the line between
    # the feet, and no wrench distribution can hold the nominal posture.
    text = Path(CONFIG).read_text().replace("urdf = 'warec1.urdf'",
                                            f"urdf = '{Path(CONFIG).parent / 'warec1.urdf'}'")
    text = text.replace('sole_x = [-0.11, 0.11]', 'sole_x = [-0.001, 0.001]')
    text = text.replace('sole_y = [-0.05, 0.05]', 'sole_y = [-0.001, 0.001]')
    config = tmp_path / 'point_feet.toml'
    config.write_text(text)
    with pytest.raises(InfeasibleNominalError, match='cannot be held'):
        PostureSpec(str(config), nominal_joints=(('fl_hip_pitch', 1.8),)).build()


def test_nominal_term_gradient_and_bounds():
    spec = PostureSpec(CONFIG, settings=ProblemSettings(nominal_weight=5000.0,
                                                        max_deviation_deg=10.0))
    problem = spec.build()
    q = standing_posture(problem, 3, sigma=0.1)
    lin = linearize(problem, q)
    numeric = central_difference(problem, q, lambda x: problem.evaluate(x).cost)
    np.testing.assert_allclose(lin.gradient, numeric, atol=1e-6 * max(1, np.abs(numeric).max()))
    joints = problem.nominal_x[7:]
    assert np.all(problem.upper - joints <= math.radians(10.0) + 1e-12)
    assert np.all(joints - problem.lower <= math.radians(10.0) + 1e-12)
    plain = PostureSpec(CONFIG).build()
    assert problem.cost(q) == pytest.approx(
        plain.cost(q) + 5000.0 * float(np.sum((q[7:] - joints) ** 2)))


def test_contact_cost_bounds_least_squares_and_is_not_the_gravity_cost(contact, least_squares):
    # No order with gravity: its τ = S g(q) is the robot hung by its base (λ = 0), which breaks
    # the base equilibrium the contact wrenches keep; at the nominal the bent knees carry the
    # weight and the contact cost is the larger (7486 against 5549 (N·m)²). What the maths does
    # fix: the feet wrenches never reach the arms, whose torques are gravity's in both modes;
    # and least squares is the contact QP without its contact rows, so never dearer.
    gravity = PostureSpec(CONFIG, settings=ProblemSettings(cost='gravity')).build()
    q = contact.nominal_x
    held, hung = contact.torques(q), gravity.torques(q)
    arms = np.array([name.startswith(('fl_', 'fr_')) for name in contact.joint_names])
    np.testing.assert_allclose(held[arms], hung[arms], atol=1e-9)
    assert np.abs(held[~arms] - hung[~arms]).max() > 10.0
    knee = contact.robot.joint_index['rl_knee_pitch']
    assert held[knee] > 20.0 and abs(hung[knee]) < 10.0
    assert contact.cost(q) > gravity.cost(q) > 0.0
    # The nominal's least-squares split is holdable: it is the contact cost's too.
    assert contact.cost(q) == pytest.approx(least_squares.cost(q), rel=1e-12)
    for seed in range(8):
        x = standing_posture(contact, seed, sigma=0.35)
        assert contact.cost(x) >= least_squares.cost(x) * (1.0 - 1e-9)


def test_nominal_is_feasible_and_seated():
    problem = PostureSpec(CONFIG).build()
    report = problem.check(problem.nominal_x)
    assert report.feasible and report.holdable and report.reason == ''
    assert max(report.foot_position_errors) < 1e-9
    assert report.com_margin > 0.02
    assert report.min_distance > 0.0


def test_check_rejects_lifted_foot_and_penetration():
    problem = PostureSpec(CONFIG).build()
    q = problem.nominal_x
    q[2] += 0.01
    report = problem.check(q)
    assert not report.feasible and min(report.foot_position_errors) > 0.009
    assert 'off its target' in report.reason
    q = problem.nominal_x
    knee = problem.robot.joint_index['fl_knee_pitch']
    q[7 + knee] = problem.lower[knee]
    roll = problem.robot.joint_index['fl_hip_roll']
    q[7 + roll] = 0.0
    assert problem.check(q).min_distance < problem.check(problem.nominal_x).min_distance


def test_a_failed_penetration_query_reads_as_its_bounding_spheres(contact):
    # coal answers -DBL_MAX when EPA fails on a deep overlap; no QP may see that number.
    collisions = contact.collisions
    kin = contact.kinematics.at(contact.nominal_x, derivatives=True)
    pairs = np.arange(3)
    reported = np.array([0.02, -np.finfo(float).max, np.nan])
    plausible = collisions._plausible(kin, pairs, reported)
    spheres = collisions._sphere_pieces(kin, pairs)
    assert plausible[0] == 0.02
    assert np.array_equal(plausible[1:], spheres[3][1:])
    a, b, normals, clearance = spheres
    assert np.allclose(np.einsum('ij,ij->i', normals, b - a), clearance)
    assert np.all(clearance <= collisions.distances(kin)[pairs] + 1e-12)  # a lower bound


def test_the_witnesses_of_a_failed_query_are_bounded_rows(contact):
    # A uniform start on the default robot where coal's EPA fails on the two front knees (its
    # nearest points were ~1e304 m, and the QP's bounds -DBL_MAX; 1 in 600 uniform starts).
    x = np.load(Path(__file__).parent / 'data' / 'failed_epa_posture.npy')
    collisions = contact.collisions
    kin = contact.kinematics.at(x, derivatives=True)
    state = collisions.evaluate(kin)
    knees = collisions.labels.index('fl_knee_pitch_link / rl_knee_pitch_link')
    assert knees in state.pairs
    distance = state.distances[list(state.pairs).index(knees)]
    assert -collisions._pair_radii[knees] <= distance < 0.0
    linearization = contact.linearize(contact.evaluate(x), refine=True)
    assert np.all(np.abs(linearization.ineq) < 1.0)
    assert np.all(np.abs(linearization.ineq_jacobian) < 10.0)
    assert not contact.check(x).feasible


def test_the_ground_keeps_every_link_but_the_feet_above_it():
    problem = PostureSpec(CONFIG).build()
    ground = [label for label in problem.collisions.labels if label.endswith('/ the ground')]
    assert ground and not any(label.startswith(('rl_ankle_roll', 'rr_ankle_roll'))
                              for label in ground)
    sunk = problem.nominal_x
    sunk[2] -= 1.2  # the base 12 cm below the floor: every link under it
    report = problem.check(sunk)
    assert not report.feasible and report.closest_pair.endswith('the ground')
    assert 'the ground penetrate by' in report.reason
    free = PostureSpec(CONFIG, settings=ProblemSettings(ground=False)).build()
    assert free.collisions.count == problem.collisions.count - len(ground)
    assert not any('the ground' in label for label in free.collisions.labels)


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


def test_with_joints_sets_a_posture_by_name_and_refuses_unknown_names(contact):
    q = contact.with_joints({'fl_knee_pitch': -1.0})
    assert q[7 + contact.robot.joint_index['fl_knee_pitch']] == pytest.approx(-1.0)
    assert np.abs(contact.evaluate(q).eq).max() <= 1e-10
    with pytest.raises(InvalidInputError, match='valid: .*fl_knee_pitch'):
        contact.with_joints({'wrist': 0.0})
    with pytest.raises(InvalidInputError, match='not finite'):
        contact.with_joints({'fl_knee_pitch': math.inf})


def test_with_joints_moves_the_base_so_a_posture_on_its_feet_keeps_its_joints(contact):
    # A crouch (the soles stay flat: hip + knee + ankle pitch = 0) lowers the base by about
    # 0.1 m: the base is placed, the legs are not bent back to the nominal's height.
    crouch = {f'{leg}_{joint}': value for leg in ('rl', 'rr')
              for joint, value in (('hip_pitch', 0.6), ('knee_pitch', -1.2),
                                   ('ankle_pitch', 0.6))}
    q = contact.with_joints(crouch)
    index = contact.robot.joint_index
    assert [q[BASE_NQ + index[name]] for name in crouch] == list(crouch.values())
    assert q[2] < contact.nominal_x[2] - 0.05
    assert np.abs(contact.evaluate(q).eq).max() <= 1e-10
    # A posture sent back by its joints ("more like this") comes back as it was.
    again = contact.with_joints(dict(zip(contact.joint_names, contact.coordinates(q))))
    np.testing.assert_array_equal(contact.coordinates(again), contact.coordinates(q))
    np.testing.assert_allclose(again[:BASE_NQ], q[:BASE_NQ], atol=1e-9)


@pytest.mark.parametrize('bad', [dict(cost='magic'), dict(nominal_weight=-1.0),
                                 dict(max_deviation_deg=0.0), dict(friction=-0.1),
                                 dict(min_normal_force=0.6), dict(collision_margin=1.0)])
def test_bad_problem_settings_are_refused(bad):
    with pytest.raises(ConfigError):
        ProblemSettings(**bad)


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


def test_posture_report_gives_loads_efforts_and_deviation():
    problem = PostureSpec(CONFIG).build()
    posture = problem.posture(problem.nominal_x)
    assert len(posture.feet) == 2
    # Standing symmetric: each foot carries about half the weight, CoP inside the sole.
    weight = problem.robot.total_mass * 9.81
    assert sum(posture.foot_normal_forces) == pytest.approx(weight, rel=0.02)
    assert all(f == pytest.approx(weight / 2, rel=0.2) for f in posture.foot_normal_forces)
    assert all(m is not None and m > 0 for m in posture.cop_margins)
    assert all(0.0 <= load.friction_use < 1.0 for load in posture.feet)
    assert posture.max_torque == pytest.approx(max(abs(t) for t in posture.torques))
    assert posture.max_torque_joint in posture.joint_names
    # WAREC-1's URDF gives every joint 300 N·m.
    assert posture.effort_ratio == pytest.approx(posture.max_torque / 300.0)
    assert not posture.over_effort_limit
    assert posture.max_deviation == 0.0
    document = posture.to_json()
    assert document['feet'][0]['normal_force_n'] == posture.feet[0].normal_force
    gravity = PostureSpec(CONFIG, settings=ProblemSettings(cost='gravity')).build()
    assert gravity.posture(gravity.nominal_x).feet == ()


def with_lowered_effort(joint, effort):
    """The default problem on a copy of the URDF whose ``joint`` has <limit effort=effort>."""
    text = (Path(CONFIG).parent / 'warec1.urdf').read_text()
    start = text.index(f'<joint name="{joint}"')
    end = text.index('</joint>', start)
    block = text[start:end]
    assert block.count('effort="300"') == 1
    text = text[:start] + block.replace('effort="300"', f'effort="{effort}"') + text[end:]
    return PostureSpec(CONFIG, urdf_xml=text).build()


def test_torques_above_the_urdf_effort_limits_are_flagged(contact):
    # The hand-built lean: the left arm held out sideways has the largest torque (fl_hip_roll,
    # 135 N·m), the left ankle roll 68 N·m; WAREC-1's URDF gives every joint 300 N·m.
    q = contact.with_joints(LEAN_LEFT)
    within = contact.posture(q)
    assert within.max_torque_joint == 'fl_hip_roll'
    assert within.max_torque == pytest.approx(135.0, abs=1.0)
    assert within.effort_ratio == pytest.approx(within.max_torque / 300.0)
    assert not within.over_effort_limit and within.to_json()['over_effort_limit'] is False
    ankle = contact.robot.joint_index['rl_ankle_roll']
    ankle_torque = abs(within.torques[ankle])
    assert 50.0 < ankle_torque < within.max_torque
    # The arm's limit lowered to 100 N·m: same torques, the flag is up on the named joint.
    weak_arm = with_lowered_effort('fl_hip_roll', 100)
    limits = weak_arm.robot.effort_limits
    assert limits[weak_arm.robot.joint_index['fl_hip_roll']] == 100.0
    assert np.count_nonzero(limits == 300.0) == limits.size - 1
    over = weak_arm.posture(q)
    np.testing.assert_allclose(over.torques, within.torques, atol=1e-9)
    assert over.over_effort_limit and over.to_json()['over_effort_limit'] is True
    assert over.max_torque_joint == over.effort_ratio_joint == 'fl_hip_roll'
    assert over.effort_ratio == pytest.approx(within.max_torque / 100.0)
    # A joint other than the largest torque's past its own limit (the ankle's at 50 N·m): the
    # ratio is per joint, not the largest torque against its joint's limit.
    weak_ankle = with_lowered_effort('rl_ankle_roll', 50)
    over = weak_ankle.posture(q)
    assert over.over_effort_limit and over.effort_ratio_joint == 'rl_ankle_roll'
    assert over.to_json()['effort_ratio_joint'] == 'rl_ankle_roll'
    assert over.effort_ratio == pytest.approx(ankle_torque / 50.0)
    # Just above the ankle's torque the flag is down again.
    assert not with_lowered_effort('rl_ankle_roll', math.ceil(ankle_torque)).posture(
        q).over_effort_limit


def test_terms_read_only_the_kinematics_they_are_given():
    # Kinematics computed at q1, then the problem busy at q2: the terms still answer for q1
    # (the Python terms, bit for bit: the problem's own evaluation on the reference engine).
    contact = PostureSpec(CONFIG, settings=ProblemSettings(engine='python')).build()
    q1, q2 = standing_posture(contact, 8), standing_posture(contact, 9)
    kin = contact.kinematics.at(q1, derivatives=True)
    expected = linearize(contact, q1)
    linearize(contact, q2)
    contact.check(q2)
    values, jacobian = contact.feet.linearize(kin)
    np.testing.assert_array_equal(values, expected.evaluation.eq)
    np.testing.assert_array_equal(jacobian, expected.eq_jacobian)
    cost = contact.static_torque.linearize(kin)
    assert cost.value / contact.cost_scale == expected.evaluation.cost
    np.testing.assert_array_equal(cost.gradient / contact.cost_scale, expected.gradient)
    with pytest.raises(ValueError, match='without derivatives'):
        contact.support.linearize(contact.kinematics.at(q1))


def test_reported_torques_balance_the_floating_base(contact):
    q = standing_posture(contact, 7)
    kin = contact.kinematics.at(q, True)
    state = contact.static_torque.evaluate(kin)
    gravity = np.asarray(pin.computeGeneralizedGravity(contact.model, contact.model.createData(),
                                                       q))
    jc = np.vstack([kin.frame_jacobians[f] for f in contact.robot.foot_frame_ids])
    residual = gravity - jc.T @ state.wrenches
    np.testing.assert_allclose(residual[:6], 0.0, atol=1e-6)
    np.testing.assert_allclose(residual[6:], state.torques, atol=1e-9)
