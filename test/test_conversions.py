"""Message <-> core conversions and input validation, without a ROS graph."""

import json
import math
from pathlib import Path

from builtin_interfaces.msg import Time
from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
import pytest
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from visualization_msgs.msg import Marker, MarkerArray

from mpm_ros.core.errors import ConfigError, InvalidInputError, RobotModelError
from mpm_ros.core.obstacles import Obstacle
from mpm_ros.core.options import OPTIONS
from mpm_ros.core.posture import FootLoad, Posture
from mpm_ros.core.problem import PostureSpec
from mpm_ros.core.robot import default_config_path
from mpm_ros.core.selection import Suggestion
from mpm_ros.ros.conversions import (
    MAX_MARKERS,
    apply_marker_array,
    check_robot_description,
    deserialize_bounded,
    explore_from_joint_state,
    geometry_marker,
    largest_changes,
    nominal_from_joint_state,
    obstacle_from_marker,
    posture_loads,
    posture_marker_ns,
    posture_markers,
    posture_to_joint_state,
    postures_to_pose_array,
    postures_to_trajectory,
    request_spec,
    suggestion_summaries,
    suggestions_to_trajectory,
    to_json,
)

NAMES = ('a', 'b', 'c')
LOWER = np.array([-1.0, -2.0, 0.0])
UPPER = np.array([1.0, 2.0, 3.0])
WARECI_URDF = (Path(default_config_path()).parent / 'warec1.urdf').read_text()


def joint_state(names, positions):
    return JointState(name=list(names), position=[float(p) for p in positions])


def marker(ns='scene', id_=0, type_=Marker.CUBE, action=Marker.ADD, scale=(0.1, 0.2, 0.3),
           position=(1.0, 2.0, 3.0), orientation=(0.0, 0.0, 0.0, 1.0), frame='world'):
    m = Marker(ns=ns, id=id_, type=type_, action=action)
    m.header.frame_id = frame
    m.scale.x, m.scale.y, m.scale.z = scale
    m.pose.position.x, m.pose.position.y, m.pose.position.z = position
    o = m.pose.orientation
    o.x, o.y, o.z, o.w = orientation
    return m


def apply(markers, obstacles=None, **kwargs):
    return apply_marker_array(MarkerArray(markers=list(markers)), obstacles or {}, 'world',
                              **kwargs)


# -- JointState ----------------------------------------------------------------------------


def test_joint_state_matched_by_name_in_any_order():
    values, warnings = nominal_from_joint_state(joint_state(['c', 'a'], [2.5, -0.5]), NAMES,
                                                LOWER, UPPER)
    assert values == {'c': 2.5, 'a': -0.5}
    assert warnings == []


def test_joint_state_unknown_names_warned_and_ignored():
    values, warnings = nominal_from_joint_state(joint_state(['a', 'zz', 'yy'], [0.1, 1, 2]),
                                                NAMES, LOWER, UPPER)
    assert values == {'a': 0.1}
    assert len(warnings) == 1 and "'zz'" in warnings[0] and "'yy'" in warnings[0]


def test_joint_state_outside_limits_clamped_with_warning():
    values, warnings = nominal_from_joint_state(joint_state(['a', 'c'], [5.0, -1.0]), NAMES,
                                                LOWER, UPPER)
    assert values == {'a': 1.0, 'c': 0.0}
    assert len(warnings) == 2 and all('clamped' in w for w in warnings)


@pytest.mark.parametrize('names, positions, reason', [
    (['a', 'b'], [0.0], '2 names but 1 positions'),
    (['a'], [0.0, 1.0], '1 names but 2 positions'),
    ([], [0.0], '0 names but 1 positions'),
    (['a', 'b'], [0.0, math.nan], 'non-finite'),
    (['a'], [math.inf], 'non-finite'),
    (['a', 'a'], [0.0, 0.1], 'duplicate'),
])
def test_joint_state_refused_as_a_whole(names, positions, reason):
    with pytest.raises(InvalidInputError, match=reason):
        nominal_from_joint_state(joint_state(names, positions), NAMES, LOWER, UPPER)


def test_joint_state_name_count_capped():
    names = [f'j{i}' for i in range(11)]
    with pytest.raises(InvalidInputError, match='11 names'):
        nominal_from_joint_state(joint_state(names, [0.0] * 11), NAMES, LOWER, UPPER,
                                 max_names=10)


def test_empty_joint_state_changes_nothing():
    assert nominal_from_joint_state(JointState(), NAMES, LOWER, UPPER) == ({}, [])


# -- raw messages --------------------------------------------------------------------------


def test_explore_from_is_matched_by_name_clamped_and_empty_clears():
    values, warnings = explore_from_joint_state(joint_state(['c', 'a'], [0.5, 0.25]), NAMES,
                                                LOWER, UPPER)
    assert values == {'c': 0.5, 'a': 0.25} and warnings == []
    values, warnings = explore_from_joint_state(joint_state(['a'], [7.0]), NAMES, LOWER, UPPER)
    assert values == {'a': 1.0} and 'explore_from' in warnings[0] and 'clamped' in warnings[0]
    assert explore_from_joint_state(joint_state([], []), NAMES, LOWER, UPPER) == ({}, [])


@pytest.mark.parametrize('names, positions, reason', [
    (['a', 'zz'], [0.1, 0.2], "unknown joints 'zz'"),
    (['a'], [math.nan], 'non-finite'),
    (['a', 'b'], [0.1], '2 names but 1 positions'),
    (['a', 'a'], [0.1, 0.1], 'duplicate'),
    ([], [0.1], '0 names but 1 positions'),
])
def test_explore_from_refused_as_a_whole(names, positions, reason):
    with pytest.raises(InvalidInputError, match=reason):
        explore_from_joint_state(joint_state(names, positions), NAMES, LOWER, UPPER)


def test_deserialize_bounded_round_trip_and_refusals():
    msg = joint_state(['a'], [0.5])
    data = serialize_message(msg)
    assert deserialize_bounded(data, JointState, len(data), 'JointState').name == ['a']
    with pytest.raises(InvalidInputError, match='larger than'):
        deserialize_bounded(data, JointState, len(data) - 1, 'JointState')
    with pytest.raises(InvalidInputError, match='cannot deserialize'):
        deserialize_bounded(data[:9], JointState, 1000, 'JointState')


# -- markers -------------------------------------------------------------------------------


def test_cube_sphere_cylinder_dimensions_from_scale():
    cube, _ = obstacle_from_marker(marker(type_=Marker.CUBE, scale=(0.1, 0.2, 0.3)), 'world')
    assert (cube.shape, cube.dimensions, cube.position) == ('box', (0.1, 0.2, 0.3),
                                                            (1.0, 2.0, 3.0))
    sphere, warnings = obstacle_from_marker(marker(type_=Marker.SPHERE, scale=(0.4,) * 3),
                                            'world')
    assert (sphere.shape, sphere.dimensions, warnings) == ('sphere', (0.2,), [])
    cylinder, warnings = obstacle_from_marker(
        marker(type_=Marker.CYLINDER, scale=(0.2, 0.2, 1.5)), 'world')
    assert (cylinder.shape, cylinder.dimensions, warnings) == ('cylinder', (0.1, 1.5), [])
    assert cube.name == 'scene/0'


def test_ellipsoids_replaced_by_enclosing_shapes_with_warning():
    sphere, warnings = obstacle_from_marker(
        marker(type_=Marker.SPHERE, scale=(0.2, 0.6, 0.4)), 'world')
    assert sphere.dimensions == (0.3,) and 'ellipsoid' in warnings[0]
    cylinder, warnings = obstacle_from_marker(
        marker(type_=Marker.CYLINDER, scale=(0.2, 0.4, 1.0)), 'world')
    assert cylinder.dimensions == (0.2, 1.0) and 'elliptic' in warnings[0]


def test_orientation_zero_is_identity_and_others_normalized():
    ob, warnings = obstacle_from_marker(marker(orientation=(0.0, 0.0, 0.0, 0.0)), 'world')
    assert ob.orientation_xyzw == (0.0, 0.0, 0.0, 1.0) and warnings == []
    ob, warnings = obstacle_from_marker(marker(orientation=(0.0, 0.0, 2.0, 0.0)), 'world')
    assert ob.orientation_xyzw == (0.0, 0.0, 1.0, 0.0) and 'normalized' in warnings[0]


def test_empty_frame_means_world_and_other_frames_are_refused():
    obstacle_from_marker(marker(frame=''), 'world')
    obstacle_from_marker(marker(frame='map'), 'map')
    with pytest.raises(InvalidInputError, match="frame_id 'base_link'"):
        obstacle_from_marker(marker(frame='base_link'), 'world')


@pytest.mark.parametrize('kwargs, reason', [
    ({'type_': Marker.ARROW}, 'type ARROW is not an obstacle'),
    ({'type_': Marker.MESH_RESOURCE}, 'MESH_RESOURCE'),
    ({'type_': 77}, 'type 77'),
    ({'scale': (0.0, 0.1, 0.1)}, 'positive and finite'),
    ({'scale': (-0.1, 0.1, 0.1)}, 'positive and finite'),
    ({'scale': (math.nan, 0.1, 0.1)}, 'positive and finite'),
    ({'scale': (0.1, math.inf, 0.1)}, 'positive and finite'),
    ({'scale': (1e3, 1.0, 1.0)}, 'size_x must be in'),
    ({'position': (math.nan, 0.0, 0.0)}, 'NaN or infinite'),
    ({'orientation': (0.0, math.inf, 0.0, 1.0)}, 'NaN or infinite'),
])
def test_unusable_markers_refused(kwargs, reason):
    with pytest.raises(InvalidInputError, match=reason):
        obstacle_from_marker(marker(**kwargs), 'world')


def test_add_modify_delete_by_ns_and_id():
    obstacles, _ = apply([marker('a', 1), marker('a', 2), marker('b', 1)])
    assert sorted(obstacles) == [('a', 1), ('a', 2), ('b', 1)]
    assert Marker.MODIFY == Marker.ADD
    obstacles, _ = apply([marker('a', 1, position=(0.0, 0.0, 9.0))], obstacles)
    assert obstacles[('a', 1)].position == (0.0, 0.0, 9.0)
    obstacles, _ = apply([marker('a', 2, action=Marker.DELETE),
                          marker('zz', 5, action=Marker.DELETE)], obstacles)
    assert sorted(obstacles) == [('a', 1), ('b', 1)]


def test_deleteall_clears_everything_or_one_namespace_in_array_order():
    start, _ = apply([marker('a', 1), marker('a', 2), marker('b', 1)])
    only_b, _ = apply([marker('a', action=Marker.DELETEALL)], start)
    assert sorted(only_b) == [('b', 1)]
    replaced, _ = apply([marker('', action=Marker.DELETEALL), marker('c', 7)], start)
    assert sorted(replaced) == [('c', 7)]
    assert sorted(start) == [('a', 1), ('a', 2), ('b', 1)], 'the input must not be modified'


def test_bad_marker_skipped_others_applied_and_existing_kept():
    start, _ = apply([marker('a', 1)])
    obstacles, warnings = apply([marker('a', 1, scale=(0.0, 1.0, 1.0)), marker('a', 2),
                                 marker('a', 3, action=9)], start)
    assert obstacles[('a', 1)] == start[('a', 1)]
    assert sorted(obstacles) == [('a', 1), ('a', 2)]
    assert len(warnings) == 2 and 'unknown action 9' in warnings[1]


def test_marker_count_and_obstacle_count_capped():
    many = [marker('m', i) for i in range(MAX_MARKERS + 5)]
    obstacles, warnings = apply(many)
    assert len(obstacles) == MAX_MARKERS
    assert 'only the first' in warnings[0]
    obstacles, warnings = apply([marker('n', i) for i in range(5)], {}, max_obstacles=3)
    assert len(obstacles) == 3 and '2 new markers ignored' in warnings[-1]
    # Replacing an existing obstacle is always allowed.
    obstacles, warnings = apply([marker('n', 0, position=(0.0, 0.0, 0.0))], obstacles,
                                max_obstacles=3)
    assert obstacles[('n', 0)].position == (0.0, 0.0, 0.0) and warnings == []


finite = st.floats(allow_nan=True, allow_infinity=True, width=64)


@st.composite
def any_marker(draw):
    return marker(ns=draw(st.sampled_from(['', 'a', 'b'])), id_=draw(st.integers(-3, 3)),
                  type_=draw(st.integers(0, 12)), action=draw(st.integers(0, 4)),
                  scale=tuple(draw(finite) for _ in range(3)),
                  position=tuple(draw(finite) for _ in range(3)),
                  orientation=tuple(draw(finite) for _ in range(4)),
                  frame=draw(st.sampled_from(['', 'world', 'map'])))


@settings(max_examples=200, deadline=None)
@given(st.lists(any_marker(), max_size=8))
def test_random_markers_never_raise_and_only_store_valid_obstacles(markers):
    obstacles, warnings = apply(markers, max_obstacles=4)
    assert len(obstacles) <= 4
    for (ns, id_), ob in obstacles.items():
        assert isinstance(ob, Obstacle) and ob.name == f'{ns}/{id_}'
        assert all(math.isfinite(v) and v > 0 for v in ob.dimensions)
        assert abs(math.hypot(*ob.orientation_xyzw) - 1.0) < 1e-9
    assert all(isinstance(w, str) for w in warnings)


# -- robot_description ---------------------------------------------------------------------


def test_shipped_urdf_is_accepted():
    check_robot_description(WARECI_URDF)


@pytest.mark.parametrize('text, reason', [
    ('<robot name="r"><link name="a"', 'not well-formed'),
    ('not xml at all', 'not well-formed'),
    ('<sdf><link name="a"/></sdf>', 'root element is <sdf>'),
])
def test_malformed_robot_description_refused(text, reason):
    with pytest.raises(RobotModelError, match=reason):
        check_robot_description(text)


def test_oversized_robot_description_refused():
    with pytest.raises(RobotModelError, match='larger than'):
        check_robot_description('<robot>' + ' ' * 2000 + '</robot>', max_bytes=1000)


@pytest.mark.parametrize('filename, reason', [
    ('/etc/passwd', 'absolute path'),
    ('file:///etc/passwd', 'only package://'),
    ('http://example.com/m.stl', 'only package://'),
    ('package://mpm_ros/../../etc/passwd', "'..'"),
    ('meshes/../../secret.stl', "'..'"),
    ('C:/meshes/a.stl', 'absolute path'),
])
def test_mesh_paths_outside_the_package_refused(filename, reason):
    text = (f'<robot name="r"><link name="a"><collision><geometry><mesh filename="{filename}"/>'
            '</geometry></collision></link></robot>')
    with pytest.raises(RobotModelError, match=reason):
        check_robot_description(text)


def test_mesh_paths_inside_a_package_accepted():
    check_robot_description('<robot name="r"><link name="a"><visual><geometry>'
                            '<mesh filename="package://pkg/meshes/a.stl"/></geometry></visual>'
                            '<collision><geometry><mesh filename="meshes/b.stl"/></geometry>'
                            '</collision></link></robot>')


def test_robot_description_message_cap_checked_before_deserializing():
    data = serialize_message(String(data='x' * 5000))
    with pytest.raises(InvalidInputError, match='larger than'):
        deserialize_bounded(data, String, 4096, 'robot_description')


# -- results -------------------------------------------------------------------------------


def posture(cost, offset):
    return Posture(cost=cost, joint_names=NAMES, positions=(offset, 0.2, 0.3),
                   base_position=(0.0, 0.1, 1.0), base_orientation_xyzw=(0.0, 0.0, 0.6, 0.8),
                   torques=(1.0, -2.0, 3.0), min_distance=0.05, com_margin=0.02,
                   foot_errors=((0.0, 0.0), (0.0, 0.0)), feasible=True)


def test_postures_to_trajectory_ranks_positions_efforts():
    stamp = Time(sec=5, nanosec=7)
    msg = postures_to_trajectory([posture(1.0, 0.1), posture(2.0, 0.4)], NAMES, 'world', stamp)
    assert msg.joint_names == list(NAMES) and msg.header.frame_id == 'world'
    assert msg.header.stamp == stamp
    assert [p.time_from_start.sec for p in msg.points] == [1, 2]
    assert list(msg.points[1].positions) == [0.4, 0.2, 0.3]
    assert list(msg.points[0].effort) == [1.0, -2.0, 3.0]
    assert not postures_to_trajectory([], NAMES, 'world', stamp).points


def test_postures_to_pose_array_and_joint_state():
    stamp = Time(sec=1)
    poses = postures_to_pose_array([posture(1.0, 0.1)], 'world', stamp)
    pose = poses.poses[0]
    assert (pose.position.x, pose.position.y, pose.position.z) == (0.0, 0.1, 1.0)
    assert (pose.orientation.z, pose.orientation.w) == (0.6, 0.8)
    state = posture_to_joint_state(posture(1.0, 0.1), stamp, 'world')
    assert state.name == list(NAMES) and list(state.position) == [0.1, 0.2, 0.3]
    assert list(state.effort) == [1.0, -2.0, 3.0]


def test_suggestions_keep_the_layout_of_postures_and_name_their_entry():
    stamp = Time(sec=3)
    postures = [posture(1.0, 0.1), posture(2.0, 0.4), posture(3.0, 0.9)]
    chosen = [Suggestion(index=0, cost=1.0, cell_size=2, nearest=0.8),
              Suggestion(index=2, cost=3.0, cell_size=1, nearest=0.8)]
    msg = suggestions_to_trajectory(postures, chosen, NAMES, 'world', stamp)
    assert msg.joint_names == list(NAMES) and msg.header.stamp == stamp
    assert [p.time_from_start.sec for p in msg.points] == [1, 3]
    assert list(msg.points[1].positions) == [0.9, 0.2, 0.3]
    assert list(msg.points[1].effort) == [1.0, -2.0, 3.0]
    assert not suggestions_to_trajectory(postures, [], NAMES, 'world', stamp).points


def test_suggestion_summaries_share_changes_and_details():
    nominal = posture(4.0, 0.0)
    moved = Posture(**{**posture(1.0, 0.0).__dict__, 'positions': (0.1, -0.5, 0.3)})
    (item,) = suggestion_summaries([moved], [Suggestion(0, 1.0, 3, math.inf)], nominal,
                                   detailed=True)
    assert item['rank'] == 1 and item['cost'] == 1.0 and item['nominal_share'] == 0.25
    assert item['cell_size'] == 3 and item['nearest_rad'] is None
    assert item['min_distance_m'] == 0.05 and item['com_margin_m'] == 0.02
    assert item['largest_changes'] == [['b', -0.7], ['a', 0.1], ['c', 0.0]]
    assert 'positions' not in item['posture'] and item['posture']['base_position'] == \
        [0.0, 0.1, 1.0]
    assert 'posture' not in suggestion_summaries([moved], [Suggestion(0, 1.0, 1, 1.0)],
                                                 nominal)[0]
    assert largest_changes(moved, nominal, count=1) == [('b', pytest.approx(-0.7))]


def test_loads_say_what_holding_a_posture_takes_per_foot():
    feet = (FootLoad(wrench=(1.0, -2.0, 300.0, 0.5, -0.25, 0.01), normal_force=300.0,
                     cop_margin=0.031234567, friction_use=0.0123456),
            FootLoad(wrench=(0.0, 0.0, -10.0, 0.0, 0.0, 0.0), normal_force=-10.0,
                     cop_margin=None, friction_use=None))
    pulling = Posture(**{**posture(1.0, 0.0).__dict__, 'feet': feet, 'max_torque': 12.345,
                         'max_torque_joint': 'b', 'effort_ratio': 1.25,
                         'effort_ratio_joint': 'c',
                         'over_effort_limit': True, 'max_deviation': 0.5,
                         'max_deviation_joint': 'a'})
    loads = posture_loads(pulling)
    assert loads['max_torque_nm'] == 12.35 and loads['max_torque_joint'] == 'b'
    assert loads['effort_ratio'] == 1.25 and loads['over_effort_limit'] is True
    assert loads['effort_ratio_joint'] == 'c'
    assert (loads['max_deviation_rad'], loads['max_deviation_joint']) == (0.5, 'a')
    assert loads['feet'] == [
        {'wrench': [1.0, -2.0, 300.0, 0.5, -0.25, 0.01], 'normal_force_n': 300.0,
         'cop_margin_m': 0.03123, 'friction_use': 0.0123},
        {'wrench': [0.0, 0.0, -10.0, 0.0, 0.0, 0.0], 'normal_force_n': -10.0,
         'cop_margin_m': None, 'friction_use': None}]


def test_json_has_no_non_finite_numbers():
    text = to_json({'a': math.inf, 'b': [math.nan, 1.5], 'c': {'d': -math.inf}})
    assert json.loads(text) == {'a': None, 'b': [None, 1.5], 'c': {'d': None}}


# -- ghost robots (~/posture_markers) ---------------------------------------------------------


@pytest.fixture(scope='module')
def robot():
    return PostureSpec(config_path=str(default_config_path())).robot()


def robot_posture(robot, cost, raise_arm=0.0):
    q = robot.nominal_configuration()
    q[7 + robot.joint_index['fl_hip_pitch']] = raise_arm
    return Posture(cost=cost, joint_names=robot.joint_names,
                   positions=tuple(float(v) for v in q[7:]),
                   base_position=tuple(float(v) for v in q[:3]),
                   base_orientation_xyzw=tuple(float(v) for v in q[3:7]),
                   torques=(0.0,) * len(robot.joint_names), min_distance=0.1, com_margin=0.05,
                   foot_errors=((0.0, 0.0), (0.0, 0.0)), feasible=True)


def by_ns(msg):
    groups = {}
    for m in msg.markers[1:]:
        groups.setdefault(m.ns, []).append(m)
    return groups


def test_posture_markers_counts_ids_namespaces_frames(robot):
    postures = [robot_posture(robot, c, 0.1 * c) for c in (10.0, 20.0, 35.0)]
    stamp = Time(sec=3)
    msg = posture_markers(postures, robot, 'map', stamp, spacing=2.0, status='3 postures')
    n_geoms = robot.visual_model.ngeoms
    first = msg.markers[0]
    assert first.action == Marker.DELETEALL and first.ns == ''
    assert len(msg.markers) == 1 + 3 * n_geoms + 3 + 1
    assert all(m.header.frame_id == 'map' and m.header.stamp == stamp for m in msg.markers)
    groups = by_ns(msg)
    assert sorted(groups) == ['labels', 'posture_1', 'posture_2', 'posture_3', 'status']
    for rank in (1, 2, 3):
        ghost = groups[posture_marker_ns(rank)]
        assert [m.id for m in ghost] == list(range(n_geoms))
        assert {m.type for m in ghost} <= {Marker.CUBE, Marker.CYLINDER, Marker.SPHERE}
        assert all(m.action == Marker.ADD and 0.0 < m.color.a < 1.0 for m in ghost)
        assert all(m.scale.x > 0 and m.scale.y > 0 and m.scale.z > 0 for m in ghost)
    labels = groups['labels']
    assert [m.id for m in labels] == [1, 2, 3]
    assert all(m.type == Marker.TEXT_VIEW_FACING for m in labels)
    assert labels[0].text.startswith('#1') and '10 ' in labels[0].text
    assert labels[2].text.startswith('#3') and '35 ' in labels[2].text
    assert groups['status'][0].text == '3 postures'
    # Cheapest green, most expensive red.
    c1, c3 = groups['posture_1'][0].color, groups['posture_3'][0].color
    assert (c1.r, c1.g) == (0.0, 1.0) and (c3.r, c3.g) == (1.0, 0.0)


def test_posture_markers_placed_by_kinematics_side_by_side(robot):
    import pinocchio as pin
    postures = [robot_posture(robot, 1.0, 0.8), robot_posture(robot, 2.0, 0.8)]
    groups = by_ns(posture_markers(postures, robot, 'world', Time(), spacing=1.5))
    data, geom_data = robot.model.createData(), robot.visual_model.createData()
    q = robot.nominal_configuration()
    q[7 + robot.joint_index['fl_hip_pitch']] = 0.8
    pin.forwardKinematics(robot.model, data, q)
    pin.updateGeometryPlacements(robot.model, data, robot.visual_model, geom_data)
    for index in range(robot.visual_model.ngeoms):
        expected = geom_data.oMg[index].translation
        for rank, shift in ((1, 0.0), (2, 1.5)):
            p = groups[posture_marker_ns(rank)][index].pose.position
            assert (p.x, p.y, p.z) == pytest.approx(
                (expected[0], expected[1] + shift, expected[2]), abs=1e-9)


def test_posture_markers_capped_and_empty(robot):
    postures = [robot_posture(robot, float(c)) for c in range(5)]
    msg = posture_markers(postures, robot, 'world', Time(), max_postures=2)
    assert sorted(by_ns(msg)) == ['labels', 'posture_1', 'posture_2']
    empty = posture_markers([], robot, 'world', Time())
    assert [m.action for m in empty.markers] == [Marker.DELETEALL]


def testgeometry_markers_of_other_shapes():
    import coal
    import pinocchio as pin
    place = pin.SE3(np.eye(3), np.array([1.0, 2.0, 3.0]))
    sphere = geometry_marker(coal.Sphere(0.2), place)
    assert sphere.type == Marker.SPHERE and sphere.scale.x == pytest.approx(0.4)
    capsule = geometry_marker(coal.Capsule(0.1, 0.6), place)
    assert capsule.type == Marker.CYLINDER and capsule.scale.z == pytest.approx(0.8)
    cone = geometry_marker(coal.Cone(0.1, 0.4), place)
    assert cone.type == Marker.CUBE and cone.scale.z == pytest.approx(0.4)
    assert (cone.pose.position.x, cone.pose.position.z) == pytest.approx((1.0, 3.0))


def test_request_spec_is_the_same_problem_whatever_the_arrival_order():
    options = {o.name: o.default for o in OPTIONS}
    options.update(use_robot_description=False, collision_margin=0.02)
    shelf = Obstacle('demo/1', 'box', (0.3, 0.8, 0.1), (0.45, 0.0, 0.8))
    ball = Obstacle('demo/0', 'sphere', (0.1,), (0.5, 0.5, 0.3))
    spec, names = request_spec(options, {'b': 0.2, 'zz': 1.0, 'a': 0.1},
                               {('demo', 1): shelf, ('demo', 0): ball}, '<robot/>', NAMES)
    assert names == ['demo/0', 'demo/1'] and spec.obstacles == (ball, shelf)
    assert spec.nominal_joints == (('a', 0.1), ('b', 0.2))  # 'zz' is not a joint of the robot
    assert spec.urdf_xml is None and spec.urdf_path is None
    assert spec.settings.collision_margin == 0.02
    again, _ = request_spec(options, {'a': 0.1, 'b': 0.2}, {('demo', 0): ball,
                                                             ('demo', 1): shelf}, None, NAMES)
    assert again == spec and hash(again) == hash(spec)
    described, _ = request_spec(dict(options, use_robot_description=True), {}, {}, '<robot/>',
                                NAMES)
    assert described.urdf_xml == '<robot/>'
    with pytest.raises(ConfigError, match='com_margin'):
        request_spec(dict(options, com_margin=2.0), {}, {}, None, NAMES)
