"""The SLSQP referee: polishing a returned posture with SLSQP barely changes it.

A certified minimum is a local minimum: scipy's SLSQP (the reference solver, configured as in
:mod:`mpm_ros.core.slsqp`, kept within 0.2 rad of it) started from it may lower its cost by at
most 0.1 % and move it by at most 0.05 rad (across its flat directions; further only along a
valley where the cost changes by less than 0.01 %). Checked on S1 (no obstacle), S2 (a bar in
front of the robot) and on WAREC-1 with every collision primitive replaced by a mesh (convex
polytopes: kinks everywhere).
"""

import math
from pathlib import Path
import xml.etree.ElementTree as ElementTree

import numpy as np
import pytest

from mpm_ros.core.obstacles import Obstacle
from mpm_ros.core.problem import PostureSpec
from mpm_ros.core.robot import default_config_path
from mpm_ros.core.search import RunConfig
from mpm_ros.core.slsqp import SlsqpSettings, SlsqpSolver

CONFIG = Path(default_config_path())
BAR = Obstacle('bar', 'box', (0.1, 1.0, 0.1), position=(0.45, 0.0, 1.1))
SIDES = 24


def prism_obj(radius, length):
    """A cylinder as a closed mesh: a 24-gon prism along z, centred."""
    angles = np.linspace(0.0, 2 * math.pi, SIDES, endpoint=False)
    lines = []
    for z in (-length / 2, length / 2):
        lines += [f'v {radius * math.cos(a):.6f} {radius * math.sin(a):.6f} {z:.6f}'
                  for a in angles]
    for i in range(SIDES):
        j = (i + 1) % SIDES
        lines.append(f'f {i + 1} {j + 1} {j + 1 + SIDES} {i + 1 + SIDES}')
    lines.append('f ' + ' '.join(str(i + 1) for i in range(SIDES)))
    lines.append('f ' + ' '.join(str(i + 1 + SIDES) for i in reversed(range(SIDES))))
    return '\n'.join(lines) + '\n'


def box_obj(sx, sy, sz):
    corners = [(x, y, z) for x in (-sx / 2, sx / 2) for y in (-sy / 2, sy / 2)
               for z in (-sz / 2, sz / 2)]
    faces = [(1, 2, 4, 3), (5, 7, 8, 6), (1, 5, 6, 2), (3, 4, 8, 7), (1, 3, 7, 5), (2, 6, 8, 4)]
    return ''.join(f'v {x:.6f} {y:.6f} {z:.6f}\n' for x, y, z in corners) + \
        ''.join('f ' + ' '.join(map(str, face)) + '\n' for face in faces)


@pytest.fixture(scope='module')
def mesh_warec1(tmp_path_factory):
    """WAREC-1 with mesh collision geometry (same shapes), and its config."""
    folder = tmp_path_factory.mktemp('mesh_warec1')
    tree = ElementTree.parse(CONFIG.parent / 'warec1.urdf')
    meshes = {}
    for collision in tree.getroot().iter('collision'):
        geometry = collision.find('geometry')
        shape = geometry[0]
        if shape.tag == 'cylinder':
            key = ('cylinder', shape.get('radius'), shape.get('length'))
            text = prism_obj(float(key[1]), float(key[2]))
        elif shape.tag == 'box':
            key = ('box', shape.get('size'))
            text = box_obj(*map(float, key[1].split()))
        else:
            continue
        name = meshes.setdefault(key, f'shape{len(meshes)}.obj')
        (folder / name).write_text(text)
        geometry.remove(shape)
        ElementTree.SubElement(geometry, 'mesh', filename=name)
    tree.write(folder / 'warec1_mesh.urdf')
    config = CONFIG.read_text().replace("urdf = 'warec1.urdf'", "urdf = 'warec1_mesh.urdf'")
    (folder / 'warec1_mesh.toml').write_text(config)
    return PostureSpec(str(folder / 'warec1_mesh.toml'))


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
        # polish that changes the cost by less than 0.01 % has slid along a valley of its own.
        step = problem.difference(minimum.x, polished.x)[6:]
        flat = minimum.flat_directions
        across = step - flat.T @ (flat @ step) if flat.size else step
        moved = float(np.abs(across).max())
        print(f'cost {minimum.cost:.2f} -> {cost:.2f}, moved {np.abs(step).max():.4f} rad, '
              f'{moved:.4f} across {flat.shape[0]} flat directions')
        assert moved <= 0.05 or minimum.cost - cost <= 1e-4 * minimum.cost, \
            f'SLSQP moved a returned minimum by {moved:.3f} rad and lowered its cost by ' \
            f'{minimum.cost - cost:.3f}'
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
