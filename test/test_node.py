"""The posture_suggester node in-process, with a client node, over DDS on a private domain.

One node serves the whole module (the robot and the problem cache are built once); every test
restores the inputs and parameters it changed through the node's own interfaces.
"""

from __future__ import annotations

import json
import math
import time

from geometry_msgs.msg import PoseArray
from hostile_files import CASES, hostile_files, mesh_urdf, slow_urdf
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from node_harness import (
    LONG_BUDGET_S,
    NOMINAL,
    Client,
    Collector,
    OwnExecutor,
    Spinning,
    marker,
    served,
    wait_future,
    wait_until,
)
import pytest
import rclpy
from rclpy.parameter import Parameter
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import Marker, MarkerArray

from mpm_ros.core.robot import default_config_path
from mpm_ros.core.search import RunConfig
from mpm_ros.core.workers import max_workers
from mpm_ros.ros.node import LOAD_TIMEOUT_S, PostureSuggester

# 2 s, not 1: twice today a 1-s request found nothing (0 local solves in 1.45 s) after a
# stall not reproduced since (see the stop's note); the tests are about the node, not that.
# Tests that need postures do not rely on it: they ask for LONG_BUDGET_S capped by
# max_postures (done in about a second here, and on a much slower machine still well inside).
BUDGET_S = 2.0
# Every parameter a test sets (sigma_deg 0.0: unset, the strategy's default). A request ends
# at its first posture: most tests only need the node to answer; the few that need the budget
# to end the run (cancel, the status) lift the cap (max_postures 0).
OVERRIDES = {'time_budget': BUDGET_S, 'workers': 1, 'seed': 11, 'max_postures': 1,
             'strategy': 'mpm', 'cost': 'contact', 'sigma_deg': 0.0, 'marker_postures': 10,
             'marker_spacing': 1.5, 'suggestions': 8, 'suggestion_cost_factor': 2.0,
             'explore_mode': 'local'}
WARECI_URDF = (default_config_path().parent / 'warec1.urdf').read_text()


class Harness(Spinning):
    """The node under test, a client, and the executor spinning both."""

    def __init__(self) -> None:
        context = rclpy.Context()
        rclpy.init(context=context)
        node = PostureSuggester(
            context=context,
            parameter_overrides=[Parameter(k, value=v) for k, v in OVERRIDES.items()])
        super().__init__(context, node, Client(context))
        self.client.wait_ready()

    def wait_processed(self, topic: str, count: int = 1, before: int | None = None) -> None:
        start = before if before is not None else self._before[topic]
        wait_until(lambda: self.node.received()[topic] >= start + count, 10.0,
                   f'{count} message(s) on {topic}')

    def mark(self) -> None:
        """Remember the input counters (for :meth:`wait_processed`)."""
        self._before = self.node.received()

    def joints(self, names: list[str], positions: list[float]) -> None:
        self.mark()
        self.client.publish_joints(names, positions)
        self.wait_processed('nominal_joint_states')

    def markers(self, *markers: Marker) -> None:
        self.mark()
        self.client.publish_markers(*markers)
        self.wait_processed('obstacles')

    def explore_from(self, names: list[str], positions: list[float]) -> None:
        self.mark()
        self.client.publish_explore_from(names, positions)
        self.wait_processed('explore_from')

    def reset(self) -> None:
        """No obstacles, the config's nominal posture and centre, the module's parameters."""
        self.markers(marker('', action=Marker.DELETEALL))
        if self.node.explore_from():
            self.explore_from([], [])
        self.joints(list(NOMINAL), list(NOMINAL.values()))
        results = self.client.set_parameters(**OVERRIDES)
        assert all(r.successful for r in results), [r.reason for r in results]
        assert not self.node.obstacles()


@pytest.fixture(scope='module')
def harness():
    h = Harness()
    yield h
    h.close()


@pytest.fixture
def ros(harness):
    harness.reset()
    return harness


def test_suggest_publishes_postures_poses_nominal_and_local_maximum(ros):
    client = ros.client
    base_poses = Collector(client.node, PoseArray, '/posture_suggester/posture_base_poses')
    nominal = Collector(client.node, JointState, '/posture_suggester/nominal')
    maximum = Collector(client.node, JointState, '/posture_suggester/local_maximum')
    assert all(r.successful for r in client.set_parameters(time_budget=LONG_BUDGET_S,
                                                           max_postures=3))
    before = client.postures.count()
    response, doc = client.suggest()
    assert response.success, doc
    n = doc['postures']
    assert n == 3 and doc['distinct'] == n and doc['stop_reason'] == 'max_postures'
    assert doc['costs'] == sorted(doc['costs']) and doc['best_cost'] == doc['costs'][0]
    # What holding each posture takes: both feet push, the centre of pressure in each sole.
    assert len(doc['loads']) == n
    for loads in doc['loads']:
        assert loads['max_torque_nm'] > 0.0 and loads['max_torque_joint']
        assert [f['normal_force_n'] > 0.0 and f['cop_margin_m'] >= -1e-6
                and f['friction_use'] <= 1.0 + 1e-6 for f in loads['feet']] == [True, True]
    for key in ('elapsed_s', 'time_to_first_s', 'local_solves', 'seed', 'nominal_cost'):
        assert doc[key] is not None, key
    assert doc['obstacles'] == [] and doc['nominal_overrides'] == len(NOMINAL)

    trajectory = client.postures.wait(before + 1)
    wait_until(lambda: len(client.postures.last().points) == n, 10.0, 'the final postures')
    trajectory = client.postures.last()
    robot = ros.node.robot()
    assert trajectory.joint_names == list(robot.joint_names)
    assert trajectory.header.frame_id == 'world'
    for rank, (point, cost) in enumerate(zip(trajectory.points, doc['costs']), start=1):
        assert point.time_from_start.sec == rank and point.time_from_start.nanosec == 0
        assert len(point.positions) == len(point.effort) == len(robot.joint_names)
        assert all(lo - 1e-9 <= q <= hi + 1e-9
                   for q, lo, hi in zip(point.positions, robot.lower, robot.upper))
        # The contact cost is the sum of squared static torques, and effort carries them.
        assert sum(t * t for t in point.effort) == pytest.approx(cost, rel=1e-4, abs=1e-2)

    poses_msg = base_poses.wait(1)
    wait_until(lambda: len(base_poses.last().poses) == n, 10.0, 'the final base poses')
    poses_msg = base_poses.last()
    assert poses_msg.header.frame_id == 'world'
    for pose in poses_msg.poses:
        q = pose.orientation
        assert math.isclose(q.x ** 2 + q.y ** 2 + q.z ** 2 + q.w ** 2, 1.0, rel_tol=1e-6)
        # Above the ground: deep crouches exist (the torso 0.2 m up).
        assert 0.0 < pose.position.z < 1.5

    nominal_msg = nominal.wait(1)
    assert nominal_msg.name == list(robot.joint_names)
    for name, value in NOMINAL.items():
        assert nominal_msg.position[nominal_msg.name.index(name)] == pytest.approx(value)
    assert sum(t * t for t in nominal_msg.effort) == pytest.approx(doc['nominal_cost'],
                                                                   rel=1e-4)
    maximum_msg = maximum.wait(1)
    assert len(maximum_msg.position) == len(robot.joint_names)
    maximum_cost = sum(t * t for t in maximum_msg.effort)
    assert math.isfinite(maximum_cost)
    # The local maximum of the torque cost is at least as costly as where it started, when
    # the maximization ended on its own: cut by its deadline (a share of the budget, from the
    # call) it is only a point on the way.
    if doc['maximization_s'] < RunConfig().maximization_share * doc['budget_s']:
        assert maximum_cost >= doc['nominal_cost'] * (1 - 1e-6)


def displayed(messages: list[MarkerArray]) -> dict[tuple[str, int], Marker]:
    """What a marker display shows after ``messages``, with RViz 2 semantics."""
    shown: dict[tuple[str, int], Marker] = {}
    for msg in messages:
        for m in msg.markers:
            if m.action == Marker.DELETEALL:
                shown = {k: v for k, v in shown.items() if m.ns and k[0] != m.ns}
            elif m.action == Marker.DELETE:
                shown.pop((m.ns, m.id), None)
            else:
                shown[(m.ns, m.id)] = m
    return shown


def final_markers(collector: Collector, start: int, doc: dict) -> list[MarkerArray]:
    """The marker arrays since ``start`` up to the final one of the request summarized by doc."""
    head = f'{doc["postures"]} postures in '
    tail = f'({doc["local_solves"]} local solves, stopped by {doc["stop_reason"]})'

    def final(msg: MarkerArray) -> bool:
        return any(m.ns == 'status' and m.text.startswith(head) and m.text.endswith(tail)
                   for m in msg.markers)
    wait_until(lambda: any(final(msg) for _, msg in collector.since(start)), 10.0,
               'the final posture markers')
    messages = [msg for _, msg in collector.since(start)]
    return messages[:[final(msg) for msg in messages].index(True) + 1]


def test_posture_markers_are_replaced_on_every_result(ros):
    client = ros.client
    markers = Collector(client.node, MarkerArray, '/posture_suggester/posture_markers')
    n_geoms = ros.node.robot().visual_model.ngeoms
    results = client.set_parameters(marker_postures=3, time_budget=LONG_BUDGET_S,
                                    max_postures=3)
    assert all(r.successful for r in results)
    start = markers.count()
    response, doc = client.suggest()
    assert response.success, doc
    first = final_markers(markers, start, doc)
    shown_first = min(doc['postures'], 3)
    for msg in first:
        assert msg.markers[0].action == Marker.DELETEALL and msg.markers[0].ns == ''
        assert all(m.header.frame_id == 'world' for m in msg.markers)
    final = first[-1]
    ghosts = [m for m in final.markers if m.ns.startswith('posture_')]
    assert len(ghosts) == shown_first * n_geoms
    assert sorted({m.ns for m in ghosts}) == [f'posture_{k}' for k in range(1, shown_first + 1)]
    labels = sorted(m.id for m in final.markers if m.ns == 'labels')
    assert labels == list(range(1, shown_first + 1))
    assert any(m.ns == 'status' and m.text.startswith(f'{doc["postures"]} postures')
               for m in final.markers)
    # A smaller result: nothing of the first stays on a display.
    results = client.set_parameters(max_postures=1)
    assert all(r.successful for r in results)
    start = markers.count()
    response, doc = client.suggest()
    assert response.success and doc['postures'] == 1, doc
    shown = displayed(first + final_markers(markers, start, doc))
    expected = {('posture_1', i) for i in range(n_geoms)} | {('labels', 1), ('status', 0)}
    assert set(shown) == expected
    if shown_first > 1:
        assert ('posture_2', 0) not in shown, 'a stale ghost of the previous result'


def test_late_joiner_receives_the_last_result(ros):
    assert all(r.successful for r in ros.client.set_parameters(time_budget=LONG_BUDGET_S,
                                                               max_postures=2))
    response, doc = ros.client.suggest()
    assert response.success, doc
    late = Collector(ros.client.node, JointTrajectory, '/posture_suggester/postures')
    message = late.wait(1)
    assert len(message.points) == doc['postures']
    assert late.count() == 1, 'depth 1: only the last result is kept for late joiners'


def test_postures_republished_as_minima_arrive(ros):
    client = ros.client
    # Two postures, however long they take: the first is published on its own, then both.
    assert all(r.successful for r in client.set_parameters(time_budget=LONG_BUDGET_S,
                                                           max_postures=2))
    markers = Collector(client.node, MarkerArray, '/posture_suggester/posture_markers')
    before = client.postures.count()
    response, doc = client.suggest()
    assert response.success, doc
    # At least one anytime publication (the first minimum) precedes the final one: wait for
    # both, since an anytime message of the final size may arrive before the final one.
    wait_until(lambda: client.postures.count() >= before + 2
               and len(client.postures.last().points) == doc['postures'], 10.0,
               'an anytime publication and the final one')
    received = [msg for _, msg in client.postures.since(before)]
    assert len(received) >= 2
    sizes = [len(m.points) for m in received]
    assert sizes == sorted(sizes) and 1 <= sizes[0] <= sizes[-1] == doc['postures']
    stamps = [(m.header.stamp.sec, m.header.stamp.nanosec) for m in received]
    assert stamps == sorted(stamps)
    # The ghost robots follow, with a progress line while the request runs.
    status = [m.text for _, msg in markers.since(0) for m in msg.markers if m.ns == 'status']
    assert any(t.startswith('searching: ') and 's left' in t for t in status), status


def test_second_call_is_busy_and_cancel_returns_what_was_found(ros):
    client = ros.client
    assert all(r.successful for r in client.set_parameters(time_budget=60.0, max_postures=0))
    before = client.postures.count()
    started = time.monotonic()
    first = client.call_async('suggest')
    try:
        wait_until(lambda: ros.node.busy, 10.0, 'the request to start')
        second = client.call('suggest', timeout=30.0)
        assert not second.success and 'busy' in second.message
        assert not first.done(), 'the busy answer must not wait for the running request'
        wait_until(lambda: client.postures.count() > before, 50.0, 'an anytime publication')
        cancel = client.call('cancel')
        assert cancel.success, cancel.message
        response = wait_future(first, 30.0, 'the cancelled request')
        elapsed = time.monotonic() - started
        doc = json.loads(response.message)
        assert response.success and doc['stop_reason'] == 'cancelled' and doc['postures'] >= 1
        assert elapsed < 55.0, 'cancel must end the request before its budget'
        assert not ros.node.busy
    finally:
        # A failure above must not leave the 60-s request running: later tests would be busy.
        if not first.done():
            wait_until(lambda: ros.node.busy or first.done(), 10.0, 'the request to start')
            client.call('cancel')
        wait_until(lambda: first.done() and not ros.node.busy, 30.0, 'the request to end')


def test_cancel_without_a_request_fails(ros):
    response = ros.client.call('cancel')
    assert not response.success and 'no request' in response.message


@pytest.mark.parametrize('names, positions, reason', [
    (['fl_ankle_roll', 'fr_ankle_roll'], [0.1], '2 names but 1 positions'),
    (['fl_ankle_roll'], [math.nan], 'non-finite'),
    (['fl_ankle_roll'], [-math.inf], 'non-finite'),
    (['fl_ankle_roll', 'fl_ankle_roll'], [0.1, 0.2], 'duplicate'),
    ([f'j{i}' for i in range(1001)], [0.0] * 1001, '1001 names'),
    ([f'absurd_joint_{i}' for i in range(100_000)], [0.0] * 100_000, 'larger than'),
])
def test_unusable_joint_states_are_refused_and_the_next_request_works(ros, names, positions,
                                                                      reason):
    before = ros.node.nominal_overrides()
    ros.joints(names, positions)
    assert ros.node.nominal_overrides() == before
    response, doc = ros.client.suggest()
    assert served(response, doc), doc
    assert any(reason in w for w in doc['input_warnings']), doc['input_warnings']


def test_unknown_joints_ignored_and_out_of_limit_values_clamped(ros):
    robot = ros.node.robot()
    i = robot.joint_index['fl_ankle_roll']
    published = Collector(ros.client.node, JointState, '/posture_suggester/nominal')
    ros.joints(['no_such_joint', 'fl_ankle_roll'], [1.0, 9.0])
    assert ros.node.nominal_overrides()['fl_ankle_roll'] == pytest.approx(robot.upper[i])
    count = published.count()
    response, doc = ros.client.suggest()
    assert served(response, doc), doc
    warnings = ' '.join(doc['input_warnings'])
    assert "'no_such_joint'" in warnings and 'clamped' in warnings
    msg = published.wait(count + 1)
    assert msg.position[i] == pytest.approx(robot.upper[i])


@pytest.mark.parametrize('bad, reason', [
    (marker(type_=Marker.ARROW), 'type ARROW is not an obstacle'),
    (marker(type_=Marker.TEXT_VIEW_FACING), 'TEXT_VIEW_FACING'),
    (marker(scale=(0.0, 0.2, 0.2)), 'positive and finite'),
    (marker(scale=(-1.0, 0.2, 0.2)), 'positive and finite'),
    (marker(scale=(math.nan, 0.2, 0.2)), 'positive and finite'),
    (marker(scale=(math.inf, 0.2, 0.2)), 'positive and finite'),
    (marker(frame='base_link'), "frame_id 'base_link'"),
])
def test_unusable_markers_are_refused_and_the_next_request_works(ros, bad, reason):
    ros.markers(bad)
    assert not ros.node.obstacles()
    response, doc = ros.client.suggest()
    assert served(response, doc), doc
    assert doc['obstacles'] == []
    assert any(reason in w for w in doc['input_warnings']), doc['input_warnings']


def test_absurd_marker_counts_are_capped_or_refused(ros):
    ros.markers(*[marker('many', i, position=(5.0 + i, 0.0, 0.5)) for i in range(1500)])
    assert len(ros.node.obstacles()) == 1000
    # Over the byte cap the array is refused unread.
    ros.markers(*[marker('more', i) for i in range(6000)])
    assert len(ros.node.obstacles()) == 1000
    ros.markers(marker('many', action=Marker.DELETEALL))
    assert not ros.node.obstacles()
    response, doc = ros.client.suggest()
    assert served(response, doc), doc
    warnings = ' '.join(doc['input_warnings'])
    assert 'only the first 1000' in warnings and 'larger than' in warnings


def test_obstacles_are_used_and_deleted_by_ns_and_id(ros):
    ros.markers(marker('table', 0), marker('table', 1, type_=Marker.SPHERE),
                marker('wall', 0, type_=Marker.CYLINDER, position=(0.0, 1.5, 0.5)))
    response, doc = ros.client.suggest()
    assert served(response, doc), doc
    assert doc['obstacles'] == ['table/0', 'table/1', 'wall/0']
    ros.markers(marker('table', 1, action=Marker.DELETE))
    ros.markers(marker('wall', action=Marker.DELETEALL))
    assert sorted(ros.node.obstacles()) == [('table', 0)]


def test_obstacle_in_the_nominal_posture_is_named_then_deleted(ros):
    client = ros.client
    ros.markers(marker('ns', 3, scale=(0.1, 0.1, 0.1), position=(0.0, 0.4, 1.2)))
    before = client.postures.count()
    response, doc = client.suggest()
    assert not response.success
    assert "obstacle 'ns/3'" in doc['error'] and 'penetrate' in doc['error']
    # Earlier suggestions may collide with the new obstacle: they are withdrawn.
    assert len(client.postures.wait(before + 1).points) == 0
    ghosts = Collector(client.node, MarkerArray, '/posture_suggester/posture_markers').wait(1)
    assert ghosts.markers[0].action == Marker.DELETEALL
    assert [m.ns for m in ghosts.markers[1:]] == ['status'], 'no ghost of an old result'
    ros.markers(marker('ns', 3, action=Marker.DELETE))
    response, doc = client.suggest()
    assert served(response, doc), doc


@pytest.mark.parametrize('name, value, reason', [
    ('time_budget', 0.0, 'out of range'),
    ('time_budget', -1.0, 'out of range'),
    ('time_budget', 1e6, 'out of range'),
    ('time_budget', math.inf, 'out of range'),
    ('time_budget', math.nan, 'out of range'),
    ('strategy', 'greedy', "unknown strategy 'greedy'; valid: mpm, nominal, uniform, auto"),
    ('cost', 'energy', "unknown cost 'energy'"),
    ('workers', -1, 'out of range'),
    ('workers', 999, f'out of range. Min: 0, Max: {max_workers()}'),
    ('seed', -2, 'out of range'),
    ('sigma_deg', 120.0, 'out of range'),
    ('collision_margin', 0.9, 'out of range'),
    ('world_frame', '', 'must not be empty'),
    ('robot_config', '/nonexistent/robot.toml', 'nonexistent'),
    ('urdf_path', '/nonexistent/robot.urdf', 'URDF not found'),
    ('use_robot_description', True, 'read-only'),
    ('time_budget', 'three', 'Wrong parameter type'),
])
def test_bad_parameter_values_are_refused_with_a_reason(ros, name, value, reason):
    before = ros.client.get_parameter(name)
    [result] = ros.client.set_parameters(**{name: value})
    assert not result.successful
    assert reason in result.reason, result.reason
    assert ros.client.get_parameter(name) == before


@pytest.fixture(scope='module')
def hostile(tmp_path_factory):
    return hostile_files(tmp_path_factory.mktemp('hostile'))


@pytest.mark.parametrize('name, key, reason', CASES)
def test_files_that_cannot_be_read_safely_are_refused_at_once(ros, hostile, name, key, reason):
    robot = ros.node.robot()
    before = ros.client.get_parameter(name)
    started = time.monotonic()
    [result] = ros.client.set_parameters(**{name: hostile[key]})
    took = time.monotonic() - started
    assert not result.successful
    assert reason in result.reason and '\n' not in result.reason, result.reason
    assert ros.node.robot() is robot and ros.client.get_parameter(name) == before
    # Refused by the file's kind and size before a byte is read (milliseconds here); reading
    # /dev/zero used to grow the node by 1 GB a second until it was killed.
    assert took < 5.0, took


def test_a_robot_with_a_readable_mesh_is_loaded_and_the_old_one_comes_back(ros, tmp_path):
    (tmp_path / 'cube.obj').write_text('v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nv 0 0 0.1\n'
                                       'f 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n')
    urdf = mesh_urdf(tmp_path / 'with_mesh.urdf', 'cube.obj')
    robot = ros.node.robot()
    try:
        [result] = ros.client.set_parameters(urdf_path=str(urdf))
        assert result.successful, result.reason
        changed = ros.node.robot()
        assert changed is not robot and changed.joint_names == robot.joint_names
        assert changed.visual_model.ngeoms == robot.visual_model.ngeoms + 1
    finally:
        [result] = ros.client.set_parameters(urdf_path='')
    assert result.successful, result.reason


def _start_slow_load(ros, tmp_path):
    """Set urdf_path to a URDF pinocchio takes minutes over; the future of set_parameters."""
    slow = slow_urdf(tmp_path / 'slow.urdf')
    future = ros.client.parameters.set_parameters([Parameter('urdf_path', value=str(slow))])
    wait_until(lambda: ros.node.loading_robot() is not None, 10.0, 'the robot load to start')
    return future


def test_the_node_serves_during_a_robot_load_and_cancel_stops_it(ros, tmp_path):
    robot = ros.node.robot()
    [ok] = ros.client.set_parameters(time_budget=0.5)
    assert ok.successful
    future = _start_slow_load(ros, tmp_path)
    # A request is answered meanwhile, with the robot in use, and says what is loading.
    response, doc = ros.client.suggest()
    assert served(response, doc), doc
    assert 'slow.urdf' in doc['loading_robot'] and 'previous robot' in doc['loading_robot']
    assert not future.done()
    started = time.monotonic()
    cancel = ros.client.call('cancel')
    [result] = wait_future(future, 10.0, 'the answer of set_parameters').results
    took = time.monotonic() - started
    assert cancel.success and 'the robot load is stopped' in cancel.message, cancel.message
    assert not result.successful and 'was cancelled' in result.reason, result.reason
    assert ros.node.robot() is robot and ros.node.loading_robot() is None
    assert ros.client.get_parameter('urdf_path').string_value == ''
    print(f'robot load cancelled: set_parameters answered {took:.2f} s after ~/cancel')
    assert took < 5.0, took  # the poll is 20 ms; the load alone would take minutes


def test_a_robot_load_that_takes_too_long_is_refused(ros, tmp_path):
    robot = ros.node.robot()
    future = _start_slow_load(ros, tmp_path)
    [result] = wait_future(future, LOAD_TIMEOUT_S + 20.0, 'the answer of set_parameters').results
    assert not result.successful
    assert f'took longer than {LOAD_TIMEOUT_S:g} s' in result.reason, result.reason
    assert ros.node.robot() is robot
    response, doc = ros.client.suggest()
    assert served(response, doc) and 'loading_robot' not in doc, doc


def test_parameter_changes_take_effect(ros):
    results = ros.client.set_parameters(strategy='nominal', time_budget=LONG_BUDGET_S,
                                        max_postures=1, cost='gravity', sigma_deg=10.0)
    assert all(r.successful for r in results), [r.reason for r in results]
    response, doc = ros.client.suggest()
    assert response.success, doc
    assert doc['strategy'] == 'nominal' and doc['budget_s'] == LONG_BUDGET_S
    assert doc['postures'] == 1 and doc['stop_reason'] == 'max_postures'
    assert doc['sigma_rad'] == pytest.approx(math.radians(10.0), abs=1e-4)
    assert doc['maximization_s'] is None
    assert doc['arm_solves'] == {}


def test_auto_runs_in_the_node_and_reports_its_starts_per_strategy(ros):
    results = ros.client.set_parameters(strategy='auto', time_budget=LONG_BUDGET_S,
                                        max_postures=2)
    assert all(r.successful for r in results), [r.reason for r in results]
    response, doc = ros.client.suggest()
    assert response.success, doc
    assert doc['strategy'] == 'auto' and doc['postures'] == 2
    assert doc['stop_reason'] == 'max_postures'
    assert set(doc['arm_solves']) == {'mpm', 'nominal', 'uniform'}
    assert sum(doc['arm_solves'].values()) >= doc['local_solves'] >= 1
    # The budget holds the maximization: Max-σ-Min's arm made the first start.
    assert doc['arm_solves']['mpm'] >= 1 and doc['maximization_s'] is not None


names = st.lists(st.one_of(st.sampled_from(sorted(NOMINAL)), st.text(max_size=12)),
                 max_size=6)
floats = st.floats(allow_nan=True, allow_infinity=True)
joint_states = st.builds(lambda n, p: JointState(name=n, position=p), names,
                         st.lists(floats, max_size=6))
markers = st.builds(
    lambda ns, i, t, a, s, p, f: marker(ns, i, t, a, s, p, f),
    st.sampled_from(['', 'h', 'x/y']), st.integers(-2**31, 2**31 - 1), st.integers(0, 12),
    st.integers(0, 4), st.tuples(floats, floats, floats), st.tuples(floats, floats, floats),
    st.sampled_from(['', 'world', 'odom']))
garbage = st.binary(max_size=64).map(lambda b: b'\x00\x01\x00\x00' + b)


def test_random_and_malformed_inputs_never_break_the_node(ros):
    client = ros.client

    @settings(max_examples=30, deadline=None, database=None,
              suppress_health_check=[HealthCheck.too_slow])
    @given(st.lists(joint_states, max_size=3), st.lists(markers, max_size=5),
           garbage, garbage)
    def throw(states, marker_list, raw_joints, raw_markers):
        for state in states:
            client.joint_pub.publish(state)
        client.marker_pub.publish(MarkerArray(markers=marker_list))
        client.joint_pub.publish(raw_joints)
        client.marker_pub.publish(raw_markers)

    throw()
    # Keep-last queues may drop some of the burst, never the last message of a topic: a
    # recognizable last message on each shows that the node got through the rest.
    client.publish_joints(['fr_ankle_roll'], [0.0123])
    client.publish_markers(marker('sentinel', 0))
    wait_until(lambda: ros.node.nominal_overrides().get('fr_ankle_roll') == 0.0123, 20.0,
               'the last JointState')
    wait_until(lambda: ('sentinel', 0) in ros.node.obstacles(), 20.0, 'the last MarkerArray')
    ros.reset()
    response, doc = client.suggest()
    assert served(response, doc), doc


def test_robot_description_topic(harness):
    """A second node (namespace rd) that takes its URDF from robot_description."""
    context = harness.context
    node = PostureSuggester(context=context, namespace='rd', parameter_overrides=[
        Parameter('use_robot_description', value=True),
        Parameter('time_budget', value=LONG_BUDGET_S),
        Parameter('max_postures', value=1), Parameter('workers', value=1)])
    client = Client(context, target='/rd/posture_suggester', topic_prefix='/rd/',
                    name='rd_client')
    spinning = OwnExecutor(context, node, client.node)
    republished = Collector(client.node, String, '/rd/posture_suggester/robot_description')
    try:
        client.wait_ready()
        response, doc = client.suggest()
        assert not response.success and 'waiting for a message on robot_description' in \
            doc['error']
        assert republished.count() == 0  # no model: nothing to describe

        def publish(text: str) -> None:
            before = node.received()['robot_description']
            client.description_pub.publish(String(data=text))
            wait_until(lambda: node.received()['robot_description'] > before, 20.0,
                       'robot_description processed')

        publish('<robot name="broken"><link name="a">')
        outside = WARECI_URDF.replace(
            '<link name="torso">',
            '<link name="torso"><visual><geometry><mesh filename="/etc/passwd"/></geometry>'
            '</visual>', 1)
        assert outside != WARECI_URDF
        publish(outside)
        publish('<robot name="big">' + ' ' * (11 * 1024 * 1024) + '</robot>')
        assert node.robot() is None
        publish(WARECI_URDF)
        assert node.robot() is not None and len(node.robot().joint_names) == 28
        response, doc = client.suggest()
        assert response.success, doc
        warnings = ' '.join(doc['input_warnings'])
        assert 'not well-formed' in warnings and 'absolute path' in warnings
        assert 'larger than' in warnings
        # The model of the results, for displays (the operator page draws it).
        assert republished.wait(1).data == WARECI_URDF
    finally:
        node.close()
        spinning.stop()
        node.destroy_node()
        client.destroy()


def test_raw_garbage_does_not_leak_into_results(ros):
    before = ros.node.received()['obstacles']
    ros.client.marker_pub.publish(serialize_message(MarkerArray())[:5])
    ros.wait_processed('obstacles', 1, before)
    response, doc = ros.client.suggest()
    assert served(response, doc), doc
    assert any('cannot deserialize' in w for w in doc['input_warnings'])


# -- ~/suggestions, ~/summary, ~/status, ~/explore_from ------------------------------------


def test_suggestions_are_entries_of_postures_and_the_summary_describes_them(ros):
    client = ros.client
    base_poses = Collector(client.node, PoseArray, '/posture_suggester/suggestion_base_poses')
    all_poses = Collector(client.node, PoseArray, '/posture_suggester/posture_base_poses')
    assert all(r.successful for r in client.set_parameters(time_budget=LONG_BUDGET_S,
                                                           max_postures=10))
    response, doc = client.suggest()
    assert response.success, doc
    summary = client.summary_of_run(doc['run'])
    suggestions = client.suggestions_of(summary)
    wait_until(lambda: client.postures.last() is not None
               and len(client.postures.last().points) == doc['postures'], 10.0,
               'the final postures')
    postures = client.postures.last()
    n = len(suggestions.points)
    rule = doc['suggestion_rule']
    in_band = [c for c in doc['costs'] if c <= rule['cost_limit'] + 1e-3]
    assert n == min(8, len(in_band)) == len(doc['suggestions']) >= 1
    assert rule['k'] == 8 and rule['cost_factor'] == 2.0
    assert rule['cost_floor'] == pytest.approx(0.05 * doc['nominal_cost'], rel=1e-3)
    assert suggestions.joint_names == postures.joint_names
    ranks = [p.time_from_start.sec for p in suggestions.points]
    assert ranks[0] == 1 and ranks == sorted(set(ranks))
    assert ranks == [s['rank'] for s in doc['suggestions']]
    for point, rank in zip(suggestions.points, ranks):
        entry = postures.points[rank - 1]
        assert list(point.positions) == list(entry.positions)
        assert list(point.effort) == list(entry.effort)
    # Base poses: one per suggestion, the pose of that entry of ~/posture_base_poses.
    wait_until(lambda: base_poses.last() is not None
               and base_poses.last().header.stamp == suggestions.header.stamp, 10.0,
               'the suggestion base poses')
    wait_until(lambda: all_poses.last() is not None
               and len(all_poses.last().poses) == doc['postures'], 10.0, 'all base poses')
    assert [p.position.z for p in base_poses.last().poses] == \
        [all_poses.last().poses[r - 1].position.z for r in ranks]
    first = doc['suggestions'][0]
    assert first['cost'] == doc['best_cost']
    assert first['nominal_share'] == pytest.approx(doc['best_cost'] / doc['nominal_cost'],
                                                   rel=1e-3)
    assert first['min_distance_m'] > 0 and len(first['largest_changes']) == 3
    assert first['kkt_residual'] == doc['kkt_residuals'][0]
    name, change = first['largest_changes'][0]
    assert name in postures.joint_names and abs(change) > 0
    # The topic's summary is the service's, with the scene and each posture's details.
    assert summary['postures'] == doc['postures'] and summary['costs'] == doc['costs']
    assert summary['explore_from'] is None and doc['explore_from'] is None
    assert len(summary['support_polygon']) >= 3 and summary['obstacle_shapes'] == []
    assert summary['nominal']['cost'] == pytest.approx(doc['nominal_cost'], rel=1e-6)
    details = summary['suggestions'][0]['posture']
    assert 'base_position' in details and 'positions' not in details


def test_suggestion_count_and_band_are_parameters(ros):
    assert all(r.successful for r in ros.client.set_parameters(
        suggestions=2, time_budget=LONG_BUDGET_S, max_postures=6))
    response, doc = ros.client.suggest()
    assert response.success, doc
    # k, or every posture inside the cost band when fewer are (the rule in core/selection.py).
    limit = doc['suggestion_rule']['cost_limit']
    in_band = sum(cost <= limit + 1e-3 for cost in doc['costs'])
    assert in_band >= 1 and len(doc['suggestions']) == min(2, in_band)
    assert len(ros.client.suggestions_of(ros.client.summary_of_run(doc['run'])).points) == \
        len(doc['suggestions'])
    assert all(r.successful for r in ros.client.set_parameters(suggestions=50,
                                                               suggestion_cost_factor=1.0))
    response, doc = ros.client.suggest()
    assert response.success, doc
    limit = doc['suggestion_rule']['cost_limit']
    assert limit == pytest.approx(doc['best_cost'] + 0.05 * doc['nominal_cost'], rel=1e-3)
    assert all(s['cost'] <= limit + 1e-3 for s in doc['suggestions'])


@pytest.mark.parametrize('name, value', [('suggestions', 0), ('suggestions', 51),
                                         ('suggestion_cost_factor', 0.5)])
def test_bad_suggestion_parameters_are_refused(ros, name, value):
    (result,) = ros.client.set_parameters(**{name: value})
    assert not result.successful and 'range' in result.reason


def test_explore_from_moves_the_centre_not_the_nominal_and_empty_clears_it(ros):
    client = ros.client
    exploring = Collector(client.node, JointState, '/posture_suggester/exploring_from')
    nominal = Collector(client.node, JointState, '/posture_suggester/nominal')
    response, doc = client.suggest()
    assert served(response, doc), doc
    nominal_before = nominal.wait(1)
    centre = dict(NOMINAL, fl_knee_pitch=-0.6, fr_knee_pitch=-0.6)
    ros.explore_from(list(centre), list(centre.values()))
    assert ros.node.explore_from() == pytest.approx(centre)
    def echoed() -> dict[str, float] | None:
        last = exploring.last()
        return None if last is None else dict(zip(last.name, last.position))

    wait_until(lambda: echoed() == centre, 10.0, 'the echo on ~/exploring_from')
    count = nominal.count()
    response, doc = client.suggest()
    assert served(response, doc), doc
    assert doc['explore_from'] == pytest.approx(centre)
    assert client.summary_of_run(doc['run'])['explore_from'] == pytest.approx(centre)
    # The nominal (feet, closeness) is the operator's, unchanged.
    after = nominal.wait(count + 1)
    assert list(after.position) == list(nominal_before.position)
    # It stays for the next runs, until an empty JointState clears it.
    response, doc = client.suggest()
    assert doc['explore_from'] == pytest.approx(centre)
    ros.explore_from([], [])
    assert ros.node.explore_from() == {}
    wait_until(lambda: echoed() == {}, 10.0, 'the cleared echo')
    response, doc = client.suggest()
    assert served(response, doc), doc
    assert doc['explore_from'] is None


@pytest.mark.parametrize('names, positions, reason', [
    (['fl_knee_pitch', 'no_such_joint'], [0.1, 0.2], "unknown joints 'no_such_joint'"),
    (['fl_knee_pitch'], [math.nan], 'non-finite'),
    (['fl_knee_pitch', 'fr_knee_pitch'], [0.1], '2 names but 1 positions'),
])
def test_bad_explore_from_is_refused_and_the_centre_kept(ros, names, positions, reason):
    ros.explore_from(['fl_knee_pitch'], [-0.5])
    ros.explore_from(names, positions)
    assert ros.node.explore_from() == {'fl_knee_pitch': -0.5}
    response, doc = ros.client.suggest()
    assert served(response, doc), doc
    assert any(reason in w for w in doc['input_warnings']), doc['input_warnings']
    assert doc['explore_from'] == {'fl_knee_pitch': -0.5}


def test_status_reports_progress_then_the_outcome(ros):
    status = Collector(ros.client.node, String, '/posture_suggester/status')
    assert ros.client.set_parameters(max_postures=0)[0].successful
    status.wait(1)
    before = status.count()
    response, doc = ros.client.suggest()
    assert served(response, doc), doc
    wait_until(lambda: json.loads(status.last().data).get('run') == doc['run']
               and json.loads(status.last().data)['state'] == 'idle', 10.0, 'the final status')
    states = [json.loads(m.data) for _, m in status.since(before)]
    mine = [s for s in states if s.get('run') == doc['run']]
    assert mine[0]['state'] == 'running' and mine[0]['budget_s'] == BUDGET_S
    # No cap on postures: the budget ends the run, whatever it found.
    assert doc['stop_reason'] == 'budget'
    found = f"{doc['postures']} postures" if doc['postures'] else 'no feasible posture'
    assert mine[-1]['state'] == 'idle' and found in mine[-1]['text']
    assert mine[-1]['suggestions'] == len(doc['suggestions'])


def test_the_robot_of_the_results_is_on_robot_description(ros):
    described = Collector(ros.client.node, String, '/posture_suggester/robot_description')
    assert described.wait(1).data == WARECI_URDF  # latched since the start


def first_suggestion(client, doc):
    """The joint angles of the first suggestion of request ``doc`` (by name)."""
    summary = client.summary_of_run(doc['run'])
    point = client.suggestions_of(summary).points[0]
    return dict(zip(summary['joint_names'], point.positions))


def distance(a, b):
    return math.sqrt(sum((a[name] - b[name]) ** 2 for name in a))


def test_more_like_this_gives_neighbours_whatever_the_strategy(ros):
    client = ros.client
    assert all(r.successful for r in client.set_parameters(time_budget=LONG_BUDGET_S,
                                                           max_postures=3))
    response, doc = client.suggest()
    assert response.success, doc
    chosen = first_suggestion(client, doc)
    chosen_cost = doc['suggestions'][0]['cost']
    ros.explore_from(list(chosen), list(chosen.values()))
    status = Collector(client.node, String, '/posture_suggester/status')
    status.wait(1)
    response, doc = client.suggest()
    assert served(response, doc), doc
    assert doc['strategy'] == 'local' and doc['explore_mode'] == 'local'
    assert doc['maximization_s'] is None and doc['returned'] >= 0
    rule = doc['suggestion_rule']
    assert rule['neighbours_of_cost'] == pytest.approx(chosen_cost, rel=1e-3)
    assert rule['cost_limit'] == pytest.approx(2.0 * chosen_cost, rel=1e-3)
    near = [s['from_centre_rad'] for s in doc['suggestions']]
    assert near == sorted(near) and all(d > 0.0 for d in near)
    assert all(s['cost'] <= rule['cost_limit'] + 1e-3 for s in doc['suggestions'])
    # Each suggestion is that far from the chosen posture, as ~/suggestions has it.
    if doc['suggestions']:
        suggested = first_suggestion(client, doc)
        assert distance(suggested, chosen) == pytest.approx(near[0], abs=1e-3)
    running = [json.loads(m.data) for _, m in status.since(0)]
    assert any(s.get('run') == doc['run'] and s.get('strategy') == 'local' for s in running)
    # The strategy's own exploration from the chosen posture, when asked for.
    assert all(r.successful for r in client.set_parameters(explore_mode='strategy',
                                                           max_postures=1))
    response, doc = client.suggest()
    assert served(response, doc), doc
    assert doc['strategy'] == 'mpm' and doc['explore_mode'] == 'strategy'
    assert doc['maximization_s'] is not None
    assert all('from_centre_rad' not in s for s in doc['suggestions'])
    (result,) = client.set_parameters(explore_mode='nearby')
    assert not result.successful and 'local, strategy' in result.reason


def test_a_running_request_names_its_suggestions_so_far_on_status(ros):
    client = ros.client
    status = Collector(client.node, String, '/posture_suggester/status')
    status.wait(1)
    before, postures_before = status.count(), client.postures.count()
    assert all(r.successful for r in client.set_parameters(time_budget=LONG_BUDGET_S,
                                                           max_postures=3))
    response, doc = client.suggest()
    assert response.success, doc
    wait_until(lambda: json.loads(status.last().data).get('state') == 'idle', 10.0,
               'the final status')
    anytime = [s['anytime'] for s in (json.loads(m.data) for _, m in status.since(before))
               if s.get('run') == doc['run'] and 'anytime' in s]
    assert anytime, 'no status named the suggestions so far'
    stamps = {(m.header.stamp.sec, m.header.stamp.nanosec): m
              for _, m in client.postures.since(postures_before)}
    for part in anytime:
        postures = stamps[(part['stamp']['sec'], part['stamp']['nanosec'])]
        ranks = [s['rank'] for s in part['suggestions']]
        assert ranks and all(1 <= r <= len(postures.points) for r in ranks)
        assert part['nominal']['cost'] > 0 and len(part['soles']) == 2
        assert part['joint_names'] == list(postures.joint_names)
