"""Robot loading: URDF + config, mesh collision geometry as true convex hulls, bad models."""

import textwrap

import coal
import numpy as np
import pinocchio as pin
import pytest

from mpm_ros.core.errors import RobotModelError
from mpm_ros.core.obstacles import Obstacle
from mpm_ros.core.problem import PostureProblem
from mpm_ros.core.robot import RobotModel, default_config_path, load_robot_config
from mpm_ros.core.shapes import PlacedShapes, local_box

CUBE_OBJ = textwrap.dedent("""\
    v -0.1 -0.1 -0.1
    v 0.1 -0.1 -0.1
    v 0.1 0.1 -0.1
    v -0.1 0.1 -0.1
    v -0.1 -0.1 0.1
    v 0.1 -0.1 0.1
    v 0.1 0.1 0.1
    v -0.1 0.1 0.1
    v 0.0 0.0 0.05
    f 1 3 2
    f 1 4 3
    f 5 6 7
    f 5 7 8
    f 1 2 6
    f 1 6 5
    f 2 3 7
    f 2 7 6
    f 3 4 8
    f 3 8 7
    f 4 1 5
    f 4 5 8
""")


def leg(side, y):
    return f"""
      <joint name="{side}_hip" type="revolute">
        <parent link="torso"/><child link="{side}_leg"/>
        <origin xyz="0 {y} 0"/><axis xyz="0 1 0"/>
        <limit lower="-1" upper="1" effort="100" velocity="1"/>
      </joint>
      <link name="{side}_leg">
        <inertial><origin xyz="0 0 -0.25"/><mass value="5"/>
          <inertia ixx="0.1" iyy="0.1" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>
        <collision><origin xyz="0 0 -0.25"/><geometry><cylinder radius="0.03" length="0.4"/>
          </geometry></collision>
      </link>
      <joint name="{side}_sole_joint" type="fixed">
        <parent link="{side}_leg"/><child link="{side}_sole"/><origin xyz="0 0 -0.5"/>
      </joint>
      <link name="{side}_sole"/>
    """


@pytest.fixture
def mesh_robot(tmp_path):
    (tmp_path / 'cube.obj').write_text(CUBE_OBJ)
    (tmp_path / 'robot.urdf').write_text(f"""<?xml version="1.0"?>
    <robot name="meshbot">
      <link name="torso">
        <inertial><mass value="20"/>
          <inertia ixx="1" iyy="1" izz="1" ixy="0" ixz="0" iyz="0"/></inertial>
        <collision><origin xyz="0 0 0.3"/><geometry><mesh filename="cube.obj"/></geometry>
        </collision>
      </link>
      {leg('left', 0.15)}{leg('right', -0.15)}
    </robot>""")
    (tmp_path / 'robot.toml').write_text("""
[robot]
name = 'meshbot'
urdf = 'robot.urdf'
[[feet]]
frame = 'left_sole'
sole_x = [-0.1, 0.1]
sole_y = [-0.05, 0.05]
[[feet]]
frame = 'right_sole'
sole_x = [-0.1, 0.1]
sole_y = [-0.05, 0.05]
[nominal]
base_position = [0.0, 0.0, 0.5]
""")
    return tmp_path


def test_mesh_geometry_becomes_a_true_convex_hull(mesh_robot):
    robot = RobotModel(load_robot_config(mesh_robot / 'robot.toml'))
    assert robot.meshes_converted == 1
    torso = [g for g in robot.collision_model.geometryObjects
             if robot.model.frames[g.parentFrame].name == 'torso'][0]
    assert isinstance(torso.geometry, coal.ConvexBase)
    # The interior vertex is not on the hull: 8 corners only.
    assert torso.geometry.num_points == 8
    # Distances match the exact box the mesh describes, from several directions.
    box = coal.Box(0.2, 0.2, 0.2)
    sphere = coal.Sphere(0.05)
    for direction in np.random.default_rng(0).normal(size=(5, 3)):
        centre = 0.4 * direction / np.linalg.norm(direction)
        tf_sphere = coal.Transform3s(np.eye(3), centre)
        request, got, want = coal.DistanceRequest(), coal.DistanceResult(), coal.DistanceResult()
        coal.distance(torso.geometry, coal.Transform3s(), sphere, tf_sphere, request, got)
        coal.distance(box, coal.Transform3s(), sphere, tf_sphere, request, want)
        assert got.min_distance == pytest.approx(want.min_distance, abs=1e-6)


def test_a_new_robot_needs_only_a_urdf_and_a_config(mesh_robot):
    robot = RobotModel(load_robot_config(mesh_robot / 'robot.toml'))
    assert robot.joint_names == ('left_hip', 'right_hip')
    wall = Obstacle('wall', 'box', (0.1, 1.0, 1.0), position=(0.6, 0.0, 0.5))
    problem = PostureProblem(robot, obstacles=(wall,))
    assert problem.check(problem.nominal_x).feasible
    # The torso mesh is paired with the obstacle (obstacles sit on the universe joint).
    labels = ' '.join(problem.collisions.labels)
    assert "torso / obstacle 'wall'" in labels


def test_default_robot_matches_the_published_figures():
    robot = RobotModel(load_robot_config(default_config_path()))
    assert robot.model.nq == 35 and robot.model.nv == 34
    assert len(robot.joint_names) == 28
    assert robot.total_mass == pytest.approx(155.2, abs=0.5)
    assert robot.meshes_converted == 0
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, robot.nominal_configuration())
    for foot in ('rl_sole', 'rr_sole'):
        assert abs(data.oMf[robot.model.getFrameId(foot)].translation[2]) < 1e-6


def test_continuous_joints_become_one_bounded_coordinate(mesh_robot):
    urdf = (mesh_robot / 'robot.urdf').read_text().replace(
        'name="left_hip" type="revolute"', 'name="left_hip" type="continuous"')
    robot = RobotModel(load_robot_config(mesh_robot / 'robot.toml'), urdf_xml=urdf)
    assert robot.model.nq - 7 == robot.model.nv - 6 == 2
    assert robot.lower[0] == pytest.approx(-np.pi) and robot.upper[0] == pytest.approx(np.pi)
    assert robot.continuous_defaulted == ('left_hip',)


def test_unknown_skip_pair_link_lists_valid_links(mesh_robot):
    config = mesh_robot / 'robot.toml'
    config.write_text(config.read_text() + "[collision]\nskip_pairs = [['torso', 'arm']]\n")
    with pytest.raises(RobotModelError, match="unknown link in skip_pairs 'arm'; valid: .*torso"):
        RobotModel(load_robot_config(config))


def test_placed_shapes_follow_the_configuration():
    robot = RobotModel(load_robot_config(default_config_path()))
    shapes = PlacedShapes(robot.model, robot.visual_model)
    q = robot.nominal_configuration()
    first = [(i, obj.name, placement.copy()) for i, obj, placement in shapes.at(q)]
    assert [i for i, _, _ in first] == list(range(len(robot.visual_model.geometryObjects)))
    q[0] += 1.0  # the whole robot one metre along x
    for (_, _, before), (_, _, after) in zip(first, shapes.at(q)):
        np.testing.assert_allclose(after.translation - before.translation, [1.0, 0.0, 0.0],
                                   atol=1e-12)
    low, high = local_box(coal.Box(0.2, 0.4, 0.6))
    np.testing.assert_allclose(high - low, [0.2, 0.4, 0.6])
    assert local_box(object()) is None
