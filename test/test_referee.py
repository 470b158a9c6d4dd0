"""The SLSQP referee: polishing a returned posture with SLSQP barely changes it.

A certified minimum is a local minimum: scipy's SLSQP (the reference solver, configured as in
:mod:`mpm_ros.core.slsqp`, kept within 0.2 rad of it) started from it may lower its cost by at
most 0.1 % and move it by at most 0.05 rad (across its flat directions; further only along a
valley where the cost changes by less than 0.01 %). Checked on S1 (no obstacle), S2 (a bar in
front of the robot) and on WAREC-1 with every collision primitive replaced by a mesh (convex
polytopes: kinks everywhere).
"""

import numpy as np
import pytest
from robots import CONFIG, write_mesh_warec1

from mpm_ros.core.obstacles import Obstacle
from mpm_ros.core.problem import PostureSpec
from mpm_ros.core.search import RunConfig
from mpm_ros.core.slsqp import SlsqpSettings, SlsqpSolver

BAR = Obstacle('bar', 'box', (0.1, 1.0, 0.1), position=(0.45, 0.0, 1.1))


@pytest.fixture(scope='module')
def mesh_warec1(tmp_path_factory):
    """WAREC-1 with mesh collision geometry (same shapes), and its config."""
    return write_mesh_warec1(tmp_path_factory.mktemp('mesh_warec1'))


def polish_and_compare(search, spec, strategy, seed):
    result = search.run(spec, RunConfig(strategy=strategy, budget_s=60.0, max_solves=6,
                                        seed=seed))
    problem, _ = search.problem(spec)
    assert result.minima, 'no certified minimum to referee'
    # Within a neighbourhood: unbounded, SLSQP's first long step may cross a low ridge into
    # another basin (measured on the mesh robot: 0.9 rad away, over a 0.05 barrier).
    referee = SlsqpSolver(problem, SlsqpSettings(radius=0.2))
    for minimum in result.minima:
        assert minimum.kkt_residual <= 1e-4 and problem.is_feasible(minimum.x)
        polished = referee.solve(minimum.x)
        assert problem.is_feasible(polished.x)
        cost = problem.cost(polished.x)
        assert cost >= minimum.cost * (1.0 - 1e-3), \
            f'SLSQP lowered a returned minimum from {minimum.cost:.2f} to {cost:.2f}'
        # A minimum on a flat valley (a continuum of equal cost) may slide along it: the move
        # counts across the valley's flat directions, as the distinctness rule does; and a
        # polish that changes the cost by less than 0.01 %, or by less than the certificate's
        # residual allows, has slid along a valley of its own.
        step = problem.difference(minimum.x, polished.x)[6:]
        flat = minimum.flat_directions
        across = step - flat.T @ (flat @ step) if flat.size else step
        moved = float(np.abs(across).max())
        print(f'cost {minimum.cost:.2f} -> {cost:.2f}, moved {np.abs(step).max():.4f} rad, '
              f'{moved:.4f} across {flat.shape[0]} flat directions')
        # What the first-order test cannot see: a point whose Lagrangian gradient is r (the
        # certificate's residual) can lose about |r| · |Δx| to a polish moving it by Δx.
        unseen = minimum.kkt_residual * problem.gradient_scale * problem.cost_scale * \
            float(np.linalg.norm(step))
        assert moved <= 0.05 or minimum.cost - cost <= max(1e-4 * minimum.cost, unseen), \
            f'SLSQP moved a returned minimum by {moved:.3f} rad and lowered its cost by ' \
            f'{minimum.cost - cost:.3f} (the residual allows {unseen:.3f})'
    return len(result.minima)


@pytest.mark.parametrize('strategy', ['mpm', 'nominal'])
def test_slsqp_cannot_improve_minima_on_s1(search, strategy):
    assert polish_and_compare(search, PostureSpec(str(CONFIG)), strategy, seed=5) >= 3


def test_slsqp_cannot_improve_minima_on_s2(search):
    spec = PostureSpec(str(CONFIG), obstacles=(BAR,))
    assert polish_and_compare(search, spec, 'nominal', seed=6) >= 3


def test_slsqp_cannot_improve_minima_on_a_mesh_robot(search, mesh_warec1):
    problem, _ = search.problem(mesh_warec1)
    assert problem.robot.meshes_converted > 20
    assert polish_and_compare(search, mesh_warec1, 'nominal', seed=7) >= 2
