"""The gallery picture: it decodes, has the grid's size, and shows a robot and the obstacles."""

from dataclasses import replace
import math
from types import SimpleNamespace

import coal
import matplotlib.image
import numpy as np
import pytest

from mpm_ros.core.obstacles import Obstacle
from mpm_ros.core.problem import PostureSpec
from mpm_ros.core.robot import default_config_path
from mpm_ros.core.search import RunConfig, Search
from mpm_ros.tools.cli import run
from mpm_ros.viz import (
    configuration,
    cost_label,
    default_columns,
    load_note,
    meshing,
    render_postures,
    render_result,
)
from mpm_ros.viz.grid import DPI, PANEL_HEIGHT_PX, PANEL_WIDTH_PX
from mpm_ros.viz.meshing import shape_faces

SHELF = Obstacle('shelf', 'box', (0.3, 0.8, 0.1), (0.45, 0.0, 0.8))
SPEC = PostureSpec(str(default_config_path()), obstacles=(SHELF,))


@pytest.fixture(scope='module')
def run_result():
    search = Search()
    try:
        problem, _ = search.problem(SPEC)
        result = search.run(SPEC, RunConfig(strategy='nominal', budget_s=120, max_solves=4,
                                            seed=1, workers=1))
    finally:
        search.close()
    assert result.minima
    return problem, result


def read(path):
    image = matplotlib.image.imread(str(path))
    assert image.dtype == np.float32 and image.ndim == 3
    return image[..., :3]


def panels(image, rows, columns):
    return [image[r * PANEL_HEIGHT_PX:(r + 1) * PANEL_HEIGHT_PX,
                  c * PANEL_WIDTH_PX:(c + 1) * PANEL_WIDTH_PX]
            for r in range(rows) for c in range(columns)]


def robot_red(image):
    """Pixels of the robot's red parts (URDF colour 0.75, 0.12, 0.1, shaded)."""
    r, g, b = image[..., 0], image[..., 1], image[..., 2]
    return (r > 0.25) & (r > 2.5 * g) & (r > 2.5 * b)


def robot_grey(image):
    """Pixels of the robot's light grey links (0.85 grey, shaded, not the white background)."""
    spread = image.max(axis=-1) - image.min(axis=-1)
    return (spread < 0.03) & (image.mean(axis=-1) > 0.3) & (image.mean(axis=-1) < 0.8)


def obstacle_blue(image):
    """Pixels tinted by the semi-transparent blue obstacles (OBSTACLE_RGBA)."""
    return image[..., 2] - image[..., 0] > 0.18


def test_result_gallery_has_the_grid_size_and_shows_the_robot_in_every_panel(
        run_result, tmp_path):
    problem, result = run_result
    out = render_result(problem, result, tmp_path / 'gallery.png')
    assert out == tmp_path / 'gallery.png'
    count = 1 + (result.local_maximum is not None) + min(12, len(result.minima))
    columns = default_columns(count)
    rows = math.ceil(count / columns)
    image = read(out)
    assert image.shape == (rows * PANEL_HEIGHT_PX, columns * PANEL_WIDTH_PX, 3)
    assert image.std() > 0.05
    distinct = np.unique((image * 255).astype(np.uint8).reshape(-1, 3), axis=0)
    assert len(distinct) > 200
    cells = panels(image, rows, columns)
    for index, panel in enumerate(cells[:count]):
        assert robot_red(panel).sum() > 500, f'panel {index} has no red robot parts'
        assert robot_grey(panel).sum() > 500, f'panel {index} has no grey robot parts'
        assert obstacle_blue(panel).sum() > 300, f'panel {index} shows no obstacle'
    for panel in cells[count:]:  # the grid's unused cells stay blank
        assert panel[2:-2, 2:-2].min() > 0.99


def test_panels_share_the_view_and_the_robot_stands_on_the_ground(run_result, tmp_path):
    problem, result = run_result
    nominal = result.nominal_x
    out = render_postures(problem, [('a', nominal), ('b', nominal)], tmp_path / 'same.png',
                          columns=2)
    image = read(out)
    assert image.shape == (PANEL_HEIGHT_PX, 2 * PANEL_WIDTH_PX, 3)
    left, right = panels(image, 1, 2)
    # Same posture, same view and limits: the panels differ only by their label.
    drawing = (slice(60, None), slice(2, -2))
    assert np.abs(left[drawing] - right[drawing]).max() < 1e-6
    # The feet are in the lower part of the panel, the torso (dark grey) above the middle.
    rows = np.flatnonzero(robot_red(left).any(axis=1))
    assert rows.max() > 0.7 * PANEL_HEIGHT_PX and rows.min() < 0.4 * PANEL_HEIGHT_PX


def test_obstacles_are_drawn_only_when_asked(run_result, tmp_path):
    problem, result = run_result
    postures = [(cost_label(f'#{i}', m.cost), m.x) for i, m in enumerate(result.minima, 1)]
    with_shelf = read(render_postures(problem, postures[:1], tmp_path / 'with.png'))
    without = read(render_postures(problem, postures[:1], tmp_path / 'without.png',
                                   obstacles=()))
    assert obstacle_blue(with_shelf).sum() > 1000
    assert obstacle_blue(without).sum() < 50
    ball = Obstacle('ball', 'sphere', (0.15,), (0.4, 0.4, 1.1))
    post = Obstacle('post', 'cylinder', (0.08, 1.2), (0.35, -0.5, 0.6))
    shapes = read(render_postures(problem, postures[:1], tmp_path / 'shapes.png',
                                  obstacles=(ball, post)))
    assert obstacle_blue(shapes).sum() > 1000


def test_grid_layout_and_bad_input(run_result, tmp_path):
    problem, result = run_result
    q = result.nominal_x
    image = read(render_postures(problem, [('x', q)] * 3, tmp_path / 'grid.png', columns=2))
    assert image.shape == (2 * PANEL_HEIGHT_PX, 2 * PANEL_WIDTH_PX, 3)
    assert panels(image, 2, 2)[3][2:-2, 2:-2].min() > 0.99
    image = read(render_postures(problem, [('x', q)] * 5, tmp_path / 'row.png', columns=9))
    assert image.shape == (PANEL_HEIGHT_PX, 9 * PANEL_WIDTH_PX, 3)
    assert default_columns(1) == 1 and default_columns(14) == 5 and default_columns(6) == 3
    with pytest.raises(ValueError, match='no postures'):
        render_postures(problem, [], tmp_path / 'none.png')
    with pytest.raises(ValueError, match='size 35'):
        render_postures(problem, [('short', q[:-1])], tmp_path / 'bad.png')
    with pytest.raises(ValueError, match='finite'):
        render_postures(problem, [('nan', np.full_like(q, np.nan))], tmp_path / 'bad.png')
    with pytest.raises(ValueError, match='columns'):
        render_postures(problem, [('x', q)], tmp_path / 'bad.png', columns=0)
    with pytest.raises(OSError):
        render_postures(problem, [('x', q)], tmp_path / 'missing' / 'dir' / 'g.png')
    assert DPI > 0


def test_minimum_panels_say_what_holding_them_takes(run_result):
    problem, result = run_result
    posture = problem.posture(result.minima[0].x)
    loads, holding = load_note(posture).split('\n')
    assert loads.startswith('max |τ| ') and ' of limits)' in loads and ', feet ' in loads
    shares = [int(p.rstrip('%')) for p in loads.split(', feet ')[1].split('/')]
    assert len(shares) == 2 and abs(sum(shares) - 100) <= 1
    margin = min(f.cop_margin for f in posture.feet)
    use = max(f.friction_use for f in posture.feet)
    assert holding == (f'CoP ≥ {1000 * margin:.0f} mm in, friction ≤ {use:.0%}, '
                       f'Δq ≤ {posture.max_deviation:.2f} rad')
    assert margin > 0.0 and use <= 1.0 + 1e-6 and posture.max_deviation > 0.0


def test_a_posture_over_an_effort_limit_says_which_joint_first(run_result):
    problem, result = run_result
    posture = problem.posture(result.minima[0].x)
    over = replace(posture, over_effort_limit=True, effort_ratio=1.36,
                   effort_ratio_joint='rl_ankle_roll')
    flag, loads, holding = load_note(over).split('\n')
    assert flag == 'OVER THE EFFORT LIMIT of rl_ankle_roll (136%)'
    assert loads.startswith('max |τ| ') and holding.startswith('CoP ≥ ')
    assert 'OVER' not in load_note(posture)


def test_labels():
    assert cost_label('#1', 3514.2) == '#1  3514 (N·m)²'
    assert cost_label('#2', 3514.2, 7000.0) == '#2  3514 (N·m)²\n50% of the nominal cost'
    assert cost_label('local maximum', 70000.0, 7000.0, note='reference') == \
        'local maximum  70000 (N·m)²\nreference, 10.0× the nominal cost'
    assert cost_label('#3', 2.345) == '#3  2.3 (N·m)²'


def test_result_without_local_maximum_and_more_minima_than_drawn(run_result, tmp_path):
    problem, result = run_result
    minima = (result.minima * 16)[:16]  # 16 panels' worth, however many the run found; 12 drawn
    result = replace(result, minima=minima, local_maximum=None)
    image = read(render_result(problem, result, tmp_path / 'capped.png', max_postures=12))
    columns = default_columns(13)
    assert image.shape == (math.ceil(13 / columns) * PANEL_HEIGHT_PX,
                           columns * PANEL_WIDTH_PX, 3)


def test_configuration_rebuilds_the_base_from_the_feet(run_result):
    problem, result = run_result
    names = problem.robot.joint_names
    for q in (result.nominal_x, result.minima[0].x):
        rebuilt = configuration(problem, dict(zip(names, q[7:])))
        assert np.allclose(rebuilt[7:], q[7:])
        assert np.allclose(rebuilt[:3], q[:3], atol=5e-3)
        assert abs(abs(float(np.dot(rebuilt[3:7], q[3:7]))) - 1.0) < 1e-4
        given = configuration(problem, {}, q[:3], q[3:7])
        assert np.allclose(given[:7], q[:7])
    with pytest.raises(ValueError, match='no joint'):
        configuration(problem, {'elbow_of_nobody': 0.0})


def cube_mesh():
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    triangles = []
    for axis in range(3):
        for sign in (-1, 1):
            face = [i for i, c in enumerate(corners) if c[axis] == sign]
            a, b, c, d = face[0], face[1], face[3], face[2]  # around the face
            triangles += [[a, b, c], [a, c, d]]
    mesh = coal.BVHModelOBBRSS()
    mesh.beginModel(0, 0)
    mesh.addVertices(corners * 0.1)
    mesh.addTriangles(np.array(triangles))
    mesh.endModel()
    return mesh


def test_meshes_hulls_and_other_shapes_become_faces(monkeypatch):
    mesh = cube_mesh()
    (triangles,) = shape_faces(mesh)
    assert triangles.vertices.shape == (12, 3, 3)
    mesh.buildConvexHull(False, 'Qt')
    hull = shape_faces(mesh.convex)
    faces = np.concatenate([b.vertices.mean(axis=1) for b in hull])
    normals = np.concatenate([b.normals for b in hull])
    assert len(faces) == 6 and all(len(b.vertices[0]) == 4 for b in hull)
    assert np.all(np.einsum('ij,ij->i', faces, normals) > 0.09)  # outward, 0.1 m away
    monkeypatch.setattr(meshing, 'MAX_MESH_TRIANGLES', 10)
    big = shape_faces(cube_mesh())  # 12 > 10 triangles: its hull, 6 squares
    assert sum(len(b.vertices) for b in big) == 6
    capsule = shape_faces(coal.Capsule(0.1, 0.4))  # drawn as its bounding box
    corners = np.concatenate([b.vertices.reshape(-1, 3) for b in capsule])
    assert np.allclose(corners.max(axis=0), [0.1, 0.1, 0.3])
    for batch in shape_faces(coal.Cylinder(0.1, 0.3)) + shape_faces(coal.Sphere(0.2)) + \
            shape_faces(coal.Box(0.4, 0.2, 0.1)):
        centres = batch.vertices.mean(axis=1)
        assert np.all(np.einsum('ij,ij->i', centres, batch.normals) > 0.0)
        assert np.allclose(np.linalg.norm(batch.normals, axis=1), 1.0)


def test_mesh_robot_geometry_is_drawn(run_result, tmp_path):
    problem, result = run_result
    robot = problem.robot
    visual = robot.visual_model.copy()
    torso = visual.geometryObjects[0]
    torso.geometry = cube_mesh()
    torso.meshColor = np.array([0.1, 0.8, 0.1, 1.0])
    visual.geometryObjects[0] = torso
    mesh_robot = SimpleNamespace(model=robot.model, visual_model=visual,
                                 collision_model=robot.collision_model)
    view = SimpleNamespace(robot=mesh_robot, obstacles=(), support_hull=problem.support_hull)
    image = read(render_postures(view, [('mesh torso', result.nominal_x)],
                                 tmp_path / 'mesh.png'))
    r, g, b = image[..., 0], image[..., 1], image[..., 2]
    assert ((g > 0.25) & (g > 2.5 * r) & (g > 2.5 * b)).sum() > 300
    assert robot_red(image).sum() > 500


def test_cli_png_option(tmp_path, capsys):
    out = tmp_path / 'cli.png'
    code = run(['--strategy', 'nominal', '--budget', '120', '--max-solves', '3', '--seed', '1',
                '--workers', '1', '--quiet', '--obstacle', 'box:0.45,0,0.8,0.3,0.8,0.1',
                '--png', str(out)])
    assert code == 0
    assert 'nominal:' in capsys.readouterr().out
    image = read(out)
    assert image.shape[0] % PANEL_HEIGHT_PX == 0 and image.shape[1] % PANEL_WIDTH_PX == 0
    assert image.shape[1] >= 2 * PANEL_WIDTH_PX
    assert robot_red(image).sum() > 1000 and obstacle_blue(image).sum() > 1000
