"""The operator page without a browser: what it builds from messages, and its node over DDS.

The node runs in this process (its page on a free port, never opened here); the suggester in
its own process, stopped and started again to check that the page waits and comes back. The
browser drives the same page in test_operator_browser.py.
"""

from __future__ import annotations

import json
import math

from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import Pose, PoseArray
from node_harness import Client, Collector, RosProcess, Spinning, wait_until
import pytest
import rclpy
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Header
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from mpm_ros.ros.operator import PostureOperator, answer_text, progress_text, same_centre
from mpm_ros.ros.operator_page import (
    ShownPosture,
    assemble_anytime,
    assemble_result,
    changes_text,
    figures_markdown,
    joint_changes,
    more_markdown,
    settings_text,
    suggestions_table,
)

NAMES = ['a', 'b', 'c']
STARTUP_TIMEOUT_S = 120.0  # the page imports viser and draws the robot: slow on a busy machine


def messages(stamp=(5, 7), count=2):
    header = Header(stamp=Time(sec=stamp[0], nanosec=stamp[1]), frame_id='world')
    trajectory = JointTrajectory(header=header, joint_names=NAMES, points=[
        JointTrajectoryPoint(positions=[0.1 * i, 0.2, 0.3], effort=[1.0, 2.0, float(i)],
                             time_from_start=Duration(sec=2 * i + 1)) for i in range(count)])
    poses = PoseArray(header=header, poses=[Pose() for _ in range(count)])
    for i, pose in enumerate(poses.poses):
        pose.position.z = 1.0 + i
        pose.orientation.w = 1.0
    summary = {
        'run': 4, 'stamp': {'sec': stamp[0], 'nanosec': stamp[1]}, 'frame_id': 'world',
        'postures': 9, 'elapsed_s': 2.0, 'explore_from': None,
        'suggestions': [{'rank': 2 * i + 1, 'cost': 5.0 + i, 'nominal_share': 0.5,
                         'min_distance_m': 0.012, 'largest_changes': [['b', 0.5], ['a', -0.1]],
                         'kkt_residual': 1e-7, 'posture': {'base_position': [0, 0, 1],
                                                           'cop_margins_m': [0.05, 0.04]}}
                        for i in range(count)],
        'nominal': {'cost': 10.0, 'joint_names': NAMES, 'positions': [0.0, 0.0, 0.0],
                    'torques': [1.0, 1.0, 1.0], 'base_position': [0.0, 0.0, 1.0],
                    'base_orientation_xyzw': [0.0, 0.0, 0.0, 1.0]},
        'support_polygon': [[0.1, 0.1], [-0.1, 0.1], [-0.1, -0.1]],
        'obstacle_shapes': [{'name': 'shelf/0', 'shape': 'box', 'dimensions': [0.3, 0.8, 0.1],
                             'position': [0.45, 0.0, 0.8], 'orientation_xyzw': [0, 0, 0, 1]}],
    }
    return summary, trajectory, poses


def test_a_result_is_assembled_from_the_three_messages_of_one_stamp():
    summary, trajectory, poses = messages()
    result = assemble_result(summary, trajectory, poses)
    assert result is not None and result.run == 4 and result.stamp == (5, 7)
    assert [s.rank for s in result.suggestions] == [1, 3]
    second = result.suggestions[1]
    assert second.positions == (0.1, 0.2, 0.3) and second.torques == (1.0, 2.0, 1.0)
    assert second.base_position == (0.0, 0.0, 2.0) and second.cost == 6.0
    assert second.joints() == {'a': 0.1, 'b': 0.2, 'c': 0.3}
    assert result.nominal is not None and result.nominal.cost == 10.0
    assert len(result.obstacles) == 1 and len(result.support_polygon) == 3
    assert result.outcome == 'run 4: 2 suggestions from 9 postures in 2.0 s'
    _, other_trajectory, _ = messages(stamp=(5, 8))
    assert assemble_result(summary, other_trajectory, poses) is None
    _, short_trajectory, _ = messages(count=1)
    assert assemble_result(summary, short_trajectory, poses) is None


def test_missing_and_extra_fields_are_tolerated():
    summary, trajectory, poses = messages()
    bare = {'stamp': summary['stamp'], 'error': 'no feasible posture found in 0.1 s'}
    result = assemble_result(bare, trajectory, poses)
    assert result is not None and result.nominal is None and result.obstacles == ()
    assert result.suggestions[1].cost == 1.0 + 4.0 + 1.0  # Σ effort² without a summary cost
    assert result.outcome.startswith('no feasible posture')
    posture = result.suggestions[1]
    assert changes_text(posture, None) == '–'
    assert '**cost** 6 (N·m)²' in figures_markdown(posture, None)
    assert '**closest distance** –' in figures_markdown(posture, None)
    assert assemble_result({'stamp': 'garbage'}, trajectory, poses) is None


def test_texts_of_the_page():
    summary, trajectory, poses = messages()
    result = assemble_result(summary, trajectory, poses)
    assert result is not None
    posture = result.suggestions[0]
    assert changes_text(posture, result.nominal) == 'b +29°, a -6°'
    computed = ShownPosture(rank=1, joint_names=('a', 'b'), positions=(0.0, -1.0),
                            torques=(), base_position=(0, 0, 1),
                            base_orientation_xyzw=(0, 0, 0, 1), cost=1.0)
    assert changes_text(computed, result.nominal) == 'b -57°, a +0°'
    figures = figures_markdown(posture, result.nominal)
    assert '50 %' in figures and '12 mm' in figures and 'b +29°' in figures
    small = ShownPosture(**{**posture.__dict__, 'details': {'nominal_share': 0.00714}})
    assert '0.71 %' in figures_markdown(small, None)
    more = more_markdown(posture)
    assert 'kkt_residual: 1e-07' in more and 'cop_margins_m: [0.05, 0.04]' in more
    assert 'base_position' not in more and 'largest_changes' not in more
    table = suggestions_table(result, 1, (result.stamp, 3))
    assert table.count('<tr') == 3 and 'background' in table.split('data-suggestion="2"')[0]
    assert table.split('data-suggestion="2"')[1].count('✓') == 1
    assert '✓' not in table.split('data-suggestion="2"')[0]


def test_a_running_requests_suggestions_so_far_come_from_its_status_and_postures():
    summary, _, poses = messages(count=3)
    header = poses.header
    postures = JointTrajectory(header=header, joint_names=NAMES, points=[
        JointTrajectoryPoint(positions=[0.1 * i, 0.2, 0.3], effort=[1.0, 2.0, float(i)],
                             time_from_start=Duration(sec=i + 1)) for i in range(3)])
    scene = {k: summary[k] for k in ('nominal', 'support_polygon', 'obstacle_shapes',
                                     'frame_id')}
    status = {'state': 'running', 'run': 6, 'postures': 3, 'strategy': 'local',
              'budget_s': 3.0, 'anytime': dict(
                  scene, stamp=summary['stamp'], nominal_weight=10.0,
                  suggestion_rule={'k': 4}, explore_from={'a': 0.2},
                  soles=[{'frame': 'l', 'sole_x': [-0.1, 0.1], 'sole_y': [-0.05, 0.05]}],
                  suggestions=[{'rank': 3, 'cost': 7.0, 'from_centre_rad': 0.4},
                               {'rank': 1, 'cost': 5.0}])}
    result = assemble_anytime(status, postures, poses)
    assert result is not None and result.provisional and result.run == 6
    assert [s.rank for s in result.suggestions] == [3, 1]  # the status's order: nearest first
    assert result.suggestions[0].positions == tuple(postures.points[2].positions)
    assert result.suggestions[0].base_position == (0.0, 0.0, 3.0)
    assert result.outcome == 'run 6: 2 suggestions so far from 3 postures'
    assert settings_text(result) == 'neighbours of the chosen posture · 3 s · w 10 · k 4'
    assert len(result.soles) == 1 and result.explore_from == {'a': 0.2}
    assert '**0.40 rad** from the chosen posture' in \
        figures_markdown(result.suggestions[0], result.nominal)
    # Not (yet) matching messages, a finished request, a rank it has not published: nothing.
    later = dict(status, anytime=dict(status['anytime'], stamp={'sec': 9, 'nanosec': 0}))
    assert assemble_anytime(later, postures, poses) is None
    assert assemble_anytime(dict(status, state='idle'), postures, poses) is None
    beyond = dict(status, anytime=dict(status['anytime'], suggestions=[{'rank': 4}]))
    assert assemble_anytime(beyond, postures, poses) is None
    assert joint_changes(result.suggestions[0], result.nominal)[0] == ('c', pytest.approx(0.3))


def test_progress_answer_and_centre_helpers():
    running = {'state': 'running', 'postures': 3, 'best_cost': 4210.0, 'left_s': 1.5,
               'text': 'searching'}
    assert progress_text(running, 10.0, 10.5) == \
        'searching: 3 postures, best 4,210 (N·m)², 1.0 s left'
    assert progress_text(dict(running, postures=0), 10.0, 20.0) == \
        'searching: no posture yet, 0.0 s left'
    assert progress_text({'state': 'idle', 'text': '12 postures'}, 0.0, 1.0) == '12 postures'
    assert progress_text(None, 0.0, 1.0) == 'ready'
    ok = Trigger.Response(success=True, message=json.dumps(
        {'run': 2, 'postures': 12, 'suggestions': [{}] * 8, 'elapsed_s': 2.0}))
    assert answer_text(ok) == 'run 2: 8 suggestions from 12 postures in 2.0 s'
    busy = Trigger.Response(success=False, message=json.dumps({'error': 'busy: a request'}))
    assert answer_text(busy) == 'the suggester answered: busy: a request'
    assert answer_text(Trigger.Response(message='not json')).endswith('not json')
    assert same_centre({'a': 1.0}, {'a': 1.0 + 1e-12}) and not same_centre({'a': 1.0}, {})
    assert not same_centre({'a': 1.0}, {'a': 1.1}) and same_centre({}, {})


# -- the node, with a suggester that comes and goes -------------------------------------------


class OperatorHarness(Spinning):
    """The posture_operator node in this process, and a client of the suggester."""

    def __init__(self, namespace: str) -> None:
        self.namespace = namespace
        self.suggester = f'/{namespace}/posture_suggester'
        context = rclpy.Context()
        rclpy.init(context=context)
        node = PostureOperator(context=context, parameter_overrides=[
            Parameter('port', value=0), Parameter('suggester', value=self.suggester)])
        client = Client(context, target=self.suggester, topic_prefix=f'/{namespace}/',
                        name='operator_test_client')
        self.selected = Collector(client.node, JointState, '/posture_operator/selected_posture')
        super().__init__(context, node, client)

    def texts(self) -> dict[str, str]:
        return self.node.page.texts()

    def wait_text(self, key: str, fragment: str, timeout: float = STARTUP_TIMEOUT_S) -> None:
        wait_until(lambda: fragment in self.texts()[key], timeout,
                   f'{fragment!r} in the {key} line (now {self.texts()[key]!r})')

    def final_result(self, timeout: float):
        """The first final (not provisional) result the page shows."""
        wait_until(lambda: (shown := self.node.page.current()[0]) is not None
                   and not shown.provisional, timeout, 'a final result on the page')
        return self.node.page.current()[0]

    def start_suggester(self) -> RosProcess:
        # Long enough to find postures on any machine; the cap ends each run early.
        process = RosProcess('mpm_ros.ros.node', self.namespace, time_budget=10.0,
                             max_postures=3, seed=3, workers=1)
        try:
            self.wait_text('status', f'**{self.suggester}**:')
        except AssertionError as exc:
            process.stop()
            raise AssertionError(process.log()) from exc
        return process



@pytest.fixture
def operator():
    harness = OperatorHarness('op_restart')
    yield harness
    harness.close()


def test_the_page_waits_for_the_suggester_and_survives_its_restart(operator):
    assert operator.node.url.startswith('http://127.0.0.1:')
    operator.wait_text('status', f'waiting for {operator.suggester}', 10.0)
    operator.node.page.press('select')
    assert operator.texts()['message'] == \
        'nothing to select: no suggestions (no result received yet)'
    operator.node.page.press('next')
    assert 'no suggestions' in operator.texts()['message']
    # A late answer does not hide what was said since.
    page = operator.node.page
    asked = page.say('asking')
    assert page.say_again(asked, 'answered') and operator.texts()['message'] == 'answered'
    page.say('selected')
    assert not page.say_again(asked, 'late') and operator.texts()['message'] == 'selected'

    suggester = operator.start_suggester()
    try:
        operator.node.page.press('again')
        result = operator.final_result(60.0)
        assert result is not None and result.suggestions
        # The page draws the suggester's model, and shows its settings.
        operator.wait_text('model', f'{operator.suggester}/robot_description')
        wait_until(lambda: operator.node.page.settings()['time_budget'] == 10.0, 15.0,
                   "the suggester's time budget in the settings")
        count = operator.selected.count()
        operator.node.page.press('next')
        _, index = operator.node.page.current()
        assert index == (1 if len(result.suggestions) > 1 else 0)
        operator.node.page.press('select')
        selected = operator.selected.wait(count + 1)
        assert list(selected.position) == list(result.suggestions[index].positions)
        assert list(selected.name) == list(result.suggestions[index].joint_names)
        assert 'selected suggestion' in operator.texts()['message']
    finally:
        suggester.stop()
    operator.wait_text('status', f'lost {operator.suggester}', 30.0)
    assert operator.node.page.current()[0] is result  # still shown
    operator.node.page.press('again')
    wait_until(lambda: 'waiting for' in operator.texts()['message'], 10.0, 'a refusal')

    suggester = operator.start_suggester()
    try:
        operator.node.page.press('again')
        wait_until(lambda: operator.node.page.current()[0] is not result
                   and 'Suggestion 1 of' in operator.texts()['current'], 60.0,
                   'a result of the restarted suggester')
        assert not math.isnan(operator.node.page.current()[0].suggestions[0].cost)
    finally:
        suggester.stop()
