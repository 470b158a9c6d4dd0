"""Config loading for robots not made for this project.

Soles as a link + offset, continuous joints and [limits], joints without limits, SRDF
disabled pairs and group states.
"""

import math

from generated_robots import make_robot
import numpy as np
import pinocchio as pin
import pytest

from mpm_ros.core.errors import RobotModelError
from mpm_ros.core.problem import PostureProblem
from mpm_ros.core.robot import RobotModel, load_robot_config
from mpm_ros.core.terms.collisions import collision_geometry

SOLE = 'sole_x = [-0.1, 0.1]\nsole_y = [-0.05, 0.05]\n'


def config_text(urdf, feet, extra=''):
    return (f"[robot]\nname = 'gen'\nurdf = '{urdf.name}'\n" + ''.join(
        f'[[feet]]\n{foot}\n{SOLE}' for foot in feet) + extra)


@pytest.fixture
def robot_files(tmp_path):
    return make_robot(tmp_path, seed=2, foot='box')


def with_sole_links(urdf, offset_xyz, offset_rpy):
    """The URDF with a fixed sole link on each foot at the offset (what users had to edit)."""
    text = urdf.read_text()
    xyz, rpy = ' '.join(map(str, offset_xyz)), ' '.join(map(str, offset_rpy))
    for side in ('left', 'right'):
        text = text.replace('</robot>', f"""
  <joint name="{side}_sole_joint" type="fixed"><parent link="{side}_ankle_x_link"/>
    <child link="{side}_sole"/><origin xyz="{xyz}" rpy="{rpy}"/></joint>
  <link name="{side}_sole"/>
</robot>""")
    edited = urdf.with_name('edited.urdf')
    edited.write_text(text)
    return edited


def test_a_sole_offset_on_a_link_is_the_frame_a_urdf_edit_would_add(robot_files):
    xyz, rpy = (0.03, -0.01, -0.05), (0.02, -0.03, 0.4)
    urdf = robot_files.urdf
    feet = robot_files.feet
    edited = with_sole_links(urdf, xyz, rpy)
    offset = f'offset = {{ xyz = {list(xyz)}, rpy = {list(rpy)} }}'
    by_link = urdf.with_name('link.toml')
    by_link.write_text(config_text(urdf, [f"link = '{feet[0]}'\n{offset}",
                                          f"link = '{feet[1]}'\n{offset}"]))
    by_frame = urdf.with_name('frame.toml')
    by_frame.write_text(config_text(edited, ["frame = 'left_sole'", "frame = 'right_sole'"]))
    a, b = RobotModel(load_robot_config(by_link)), RobotModel(load_robot_config(by_frame))
    assert [a.model.frames[f].name for f in a.foot_frame_ids] == \
        [f'{feet[0]}_sole', f'{feet[1]}_sole']
    rng = np.random.default_rng(3)
    q = np.concatenate([rng.normal(size=3), pin.Quaternion(pin.exp3(rng.normal(size=3)))
                        .coeffs(), rng.uniform(a.lower, a.upper)])
    data_a, data_b = a.model.createData(), b.model.createData()
    pin.framesForwardKinematics(a.model, data_a, q)
    pin.framesForwardKinematics(b.model, data_b, q)
    for fa, fb in zip(a.foot_frame_ids, b.foot_frame_ids):
        assert np.allclose(data_a.oMf[fa].homogeneous, data_b.oMf[fb].homogeneous, atol=1e-12)
    # Everything downstream uses the frame: the feet are left out of the ground pairs.
    for robot in (a, b):
        ground_pairs = len(collision_geometry(robot, (), False, ground=True)[1])
        assert ground_pairs == len(robot.collision_model.geometryObjects) - 2


def test_bad_foot_entries_are_refused_with_the_reason(robot_files):
    urdf, feet = robot_files.urdf, robot_files.feet
    path = urdf.with_name('bad.toml')
    path.write_text(config_text(urdf, ["link = 'shin'", f"link = '{feet[1]}'"]))
    with pytest.raises(RobotModelError, match="unknown foot link 'shin'; valid: .*torso"):
        RobotModel(load_robot_config(path))
    path.write_text(config_text(urdf, ["offset = { xyz = [0, 0, 0] }\nframe = 'torso'",
                                       f"link = '{feet[1]}'"]))
    with pytest.raises(RobotModelError, match='offset needs a link'):
        load_robot_config(path)
    path.write_text(config_text(urdf, [f"link = '{feet[0]}'\noffset = {{ xyz = [0, 0] }}",
                                       f"link = '{feet[1]}'"]))
    with pytest.raises(RobotModelError, match=r'feet\[0\].offset.xyz must be a list of 3'):
        load_robot_config(path)


def test_continuous_joints_are_bounded_by_limits_or_one_turn(robot_files):
    urdf, feet = robot_files.urdf, robot_files.feet
    path = urdf.with_name('robot.toml')
    path.write_text(config_text(urdf, [f"link = '{feet[0]}'", f"link = '{feet[1]}'"],
                                '[limits]\nleft_arm_shoulder = [-1.0, 2.0]\n'
                                'left_knee = [0.1, 1.5]\n'))
    robot = RobotModel(load_robot_config(path))
    assert robot.model.nq - 7 == robot.model.nv - 6 == len(robot.joint_names)
    index = robot.joint_index
    assert (robot.lower[index['left_arm_shoulder']], robot.upper[index['left_arm_shoulder']]) \
        == (-1.0, 2.0)
    assert (robot.lower[index['right_arm_shoulder']], robot.upper[index['right_arm_shoulder']]) \
        == (-math.pi, math.pi)
    # [limits] overrides a revolute joint's URDF range too.
    assert (robot.lower[index['left_knee']], robot.upper[index['left_knee']]) == (0.1, 1.5)
    assert robot.continuous_defaulted == ('right_arm_shoulder',)
    path.write_text(config_text(urdf, [f"link = '{feet[0]}'", f"link = '{feet[1]}'"],
                                '[limits]\nelbow = [-1.0, 2.0]\n'))
    with pytest.raises(RobotModelError, match="unknown joint in .limits. 'elbow'; valid: .*left"):
        RobotModel(load_robot_config(path))


def test_a_joint_without_limits_names_the_config_line_that_fixes_it(robot_files):
    urdf, feet = robot_files.urdf, robot_files.feet
    text = urdf.read_text().replace(
        '<limit lower="-2" upper="0" effort="20" velocity="5"/>', '', 1)
    urdf.write_text(text)
    path = urdf.with_name('robot.toml')
    path.write_text(config_text(urdf, [f"link = '{feet[0]}'", f"link = '{feet[1]}'"]))
    with pytest.raises(RobotModelError) as error:
        RobotModel(load_robot_config(path))
    message = str(error.value)
    assert "joint 'left_arm_elbow' (revolute) has no position limits" in message
    assert 'left_arm_elbow = [lower, upper]  (rad) under [limits] in ' + str(path) in message
    path.write_text(path.read_text() + '[limits]\nleft_arm_elbow = [-2.0, 0.0]\n')
    robot = RobotModel(load_robot_config(path))
    assert robot.upper[robot.joint_index['left_arm_elbow']] == 0.0


SRDF = """<?xml version="1.0"?>
<robot name="gen">
  <group name="all"><chain base_link="torso" tip_link="left_ankle_x_link"/></group>
  <group_state name="crouch" group="all">
    <joint name="root_joint" value="0 0 1 0 0 0 1"/>
    <joint name="left_knee" value="0.8"/>
    <joint name="right_knee" value="0.8"/>
    <joint name="left_hip_y" value="-0.4"/>
    <joint name="right_hip_y" value="-0.4"/>
    <joint name="left_ankle_y" value="-0.4"/>
    <joint name="right_ankle_y" value="-0.4"/>
  </group_state>
  <group_state name="other" group="all"><joint name="left_knee" value="0.1"/></group_state>
  <disable_collisions link1="torso" link2="left_arm_upper_arm" reason="Adjacent"/>
  <disable_collisions link1="left_arm_forearm" link2="torso" reason="Never"/>
</robot>
"""


def test_srdf_disabled_pairs_are_skipped_and_a_group_state_is_the_nominal(robot_files):
    urdf, feet = robot_files.urdf, robot_files.feet
    (urdf.parent / 'robot.srdf').write_text(SRDF)
    path = urdf.with_name('robot.toml')
    links = [f"link = '{feet[0]}'", f"link = '{feet[1]}'"]
    path.write_text(config_text(urdf, links))
    plain = RobotModel(load_robot_config(path))
    path.write_text(config_text(urdf, links, "[nominal]\nsrdf_state = 'crouch'\n"
                                "[collision]\nsrdf = 'robot.srdf'\n"))
    robot = RobotModel(load_robot_config(path))
    labels = {frozenset((robot.model.frames[robot.collision_model.geometryObjects[a].parentFrame]
                         .name, robot.model.frames[robot.collision_model.geometryObjects[b]
                                                   .parentFrame].name))
              for a, b in robot.self_collision_pairs}
    assert frozenset(('torso', 'left_arm_forearm')) not in labels
    assert len(robot.self_collision_pairs) < len(plain.self_collision_pairs)
    q = robot.nominal_configuration()
    assert q[7 + robot.joint_index['left_knee']] == pytest.approx(0.8)
    # The base is placed so the soles lie flat on z = 0: the problem accepts the nominal.
    problem = PostureProblem(robot)
    assert problem.check(problem.nominal_x).feasible
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    for frame in robot.foot_frame_ids:
        assert abs(data.oMf[frame].translation[2]) < 1e-9
        assert data.oMf[frame].rotation[2, 2] > math.cos(1e-6)
    path.write_text(config_text(urdf, links, "[nominal]\nsrdf_state = 'stand'\n"
                                "[collision]\nsrdf = 'robot.srdf'\n"))
    with pytest.raises(RobotModelError, match="unknown group_state of .*'stand'; valid: crouch, "
                                              'other'):
        RobotModel(load_robot_config(path))
    path.write_text(config_text(urdf, links, "[nominal]\nsrdf_state = 'crouch'\n"))
    with pytest.raises(RobotModelError, match='srdf_state needs .collision. srdf'):
        load_robot_config(path)
    (urdf.parent / 'robot.srdf').write_text(SRDF.replace('link2="torso"', 'link2="chest"'))
    path.write_text(config_text(urdf, links, "[collision]\nsrdf = 'robot.srdf'\n"))
    with pytest.raises(RobotModelError, match="unknown link in the disable_collisions of .*"
                                              "'chest'"):
        RobotModel(load_robot_config(path))
    (urdf.parent / 'robot.srdf').write_text('<robot><disable_collisions link1="a"/>')
    with pytest.raises(RobotModelError, match='robot.srdf is not well-formed XML'):
        RobotModel(load_robot_config(path))


def test_package_uris_resolve_in_package_dirs_and_a_missing_mesh_is_one_line(tmp_path):
    robot = make_robot(tmp_path, 2, 'mesh')
    package = tmp_path / 'share' / 'my_robot_description'
    package.mkdir(parents=True)
    (tmp_path / 'foot.obj').rename(package / 'foot.obj')
    robot.urdf.write_text(robot.urdf.read_text().replace(
        'filename="foot.obj"', 'filename="package://my_robot_description/foot.obj"'))
    feet = [f"link = '{robot.feet[0]}'", f"link = '{robot.feet[1]}'"]
    path = robot.urdf.with_name('robot.toml')
    path.write_text(config_text(robot.urdf, feet).replace(
        '[robot]\n', "[robot]\npackage_dirs = ['share']\n"))
    model = RobotModel(load_robot_config(path))
    assert model.meshes_converted == 2
    path.write_text(config_text(robot.urdf, feet))
    with pytest.raises(RobotModelError) as error:
        RobotModel(load_robot_config(path))
    # Refused by the files' rules before pinocchio reads anything: the mesh and where it was
    # looked for, on one line.
    assert 'not found (looked in' in str(error.value)
    assert 'my_robot_description/foot.obj' in str(error.value)
    assert '\n' not in str(error.value)
