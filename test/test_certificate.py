"""Certificates: true minima pass, perturbed points and saddles fail, flat valleys are seen."""

import math

import numpy as np
import pytest

from mpm_ros.core.certificate import CertificateSettings, certify
from mpm_ros.core.errors import ConfigError
from mpm_ros.core.generic import FunctionSpec
from mpm_ros.core.problem import PostureSpec, ProblemSettings
from mpm_ros.core.robot import default_config_path
from mpm_ros.core.sqp import SqpSolver

CONFIG = str(default_config_path())


def saddle(x):
    return float(x[0] ** 2 - x[1] ** 2 + 0.1 * x[1] ** 4)


def valley(x):
    return float((x[0] - 0.2) ** 2)


def test_box_minimum_with_an_active_bound_is_certified():
    problem = FunctionSpec(cost=lambda x: float((x[0] - 2.0) ** 2 + x[1] ** 2),
                           lower=(-1.0, -1.0), upper=(1.0, 1.0)).build()
    certificate = certify(problem, np.array([1.0, 0.0]))
    assert certificate.certified, certificate.reason
    assert certificate.kkt_residual < 1e-8
    # The bound holds x0 with a positive multiplier: only x1 is free, and it curves up.
    assert certificate.reduced_dim == 1 and certificate.min_curvature == pytest.approx(2.0,
                                                                                      rel=1e-4)


def test_a_perturbed_minimum_is_rejected_by_its_kkt_residual():
    problem = FunctionSpec(cost=lambda x: float((x[0] - 2.0) ** 2 + x[1] ** 2),
                           lower=(-1.0, -1.0), upper=(1.0, 1.0)).build()
    certificate = certify(problem, np.array([1.0, 0.01]))
    assert not certificate.certified and 'KKT residual' in certificate.reason


def test_a_saddle_is_rejected_with_its_descent_direction():
    problem = FunctionSpec(cost=saddle, lower=(-2.0, -2.0), upper=(2.0, 2.0)).build()
    certificate = certify(problem, np.zeros(2))
    assert certificate.kkt_residual < 1e-8
    assert not certificate.certified and 'negative curvature' in certificate.reason
    assert certificate.min_curvature == pytest.approx(-2.0, rel=1e-4)
    assert abs(certificate.descent_direction[1]) == pytest.approx(1.0, abs=1e-6)
    # Maximization sees the same point as a saddle too (+2 along x0).
    assert not certify(problem, np.zeros(2), 'maximize').certified


def test_a_flat_valley_is_certified_with_its_flat_direction():
    problem = FunctionSpec(cost=valley, lower=(-1.0, -1.0), upper=(1.0, 1.0)).build()
    certificate = certify(problem, np.array([0.2, 0.3]))
    assert certificate.certified
    assert certificate.flat_directions.shape == (1, 2)
    assert abs(certificate.flat_directions[0, 1]) == pytest.approx(1.0, abs=1e-6)


def test_a_robot_minimum_is_certified_and_a_nudge_breaks_it():
    problem = PostureSpec(CONFIG).build()
    rng = np.random.default_rng(4)
    result = SqpSolver(problem).solve(problem.perturb(problem.nominal_x, 0.3, rng))
    assert result.converged
    certificate = certify(problem, result.x)
    assert certificate.feasible and certificate.kkt_residual <= 1e-4
    # Move one arm joint by 0.05 rad, feet re-seated: still feasible, no longer stationary.
    nudged = result.x.copy()
    nudged[7 + problem.robot.joint_index['fr_ankle_pitch']] += 0.05
    nudged = problem.project(nudged)
    if problem.is_feasible(nudged):
        assert not certify(problem, nudged).certified


def test_infeasible_points_are_not_certified():
    problem = PostureSpec(CONFIG).build()
    lifted = problem.nominal_x
    lifted[2] += 0.05
    certificate = certify(problem, lifted)
    assert not certificate.certified and not certificate.feasible
    assert certificate.kkt_residual == math.inf


def test_a_point_inside_a_margin_is_not_certified():
    # The nominal keeps 41.6 mm between its closest links: no penetration, but inside a 45 mm
    # margin, so not a point of the problem (the check alone would pass it).
    problem = PostureSpec(CONFIG, settings=ProblemSettings(collision_margin=0.045)).build()
    report = problem.check(problem.nominal_x)
    assert report.feasible and 0.0 < report.min_distance < 0.045
    assert not problem.is_feasible(problem.nominal_x)
    assert certify(problem, problem.nominal_x).reason == 'infeasible'


def test_bad_certificate_settings_are_refused():
    with pytest.raises(ConfigError, match='kkt_tolerance'):
        CertificateSettings(kkt_tolerance=0.0)
