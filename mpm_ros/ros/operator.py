"""``mpm-operator``: the ``posture_operator`` node, which serves the operator's web page.

The page (:mod:`mpm_ros.ros.operator_page`, viser) shows the suggester's k suggestions one at a
time in 3D, the nominal posture as a translucent ghost, the obstacles and the support polygon,
with a list of the suggestions and the buttons **Select**, **More like this**, **Suggest
again** and **Around the nominal** (keys: arrows step, Enter selects).

Subscribes (reliable, transient local, so a page started late gets the last result) to the
suggester's ``~/suggestions``, ``~/suggestion_base_poses``, ``~/summary``, ``~/status``,
``~/postures`` and ``~/posture_base_poses`` (with ``~/status``: the suggestions of a running
request, shown as they come), ``~/exploring_from`` and ``~/robot_description`` (the model the
page draws). Publishes ``~/selected_posture`` (sensor_msgs/JointState) and
``~/selected_base_pose`` (geometry_msgs/PoseStamped), both reliable + transient local — what a
teleoperation stack consumes —, ``~/url`` (std_msgs/String, transient local: where the page
is, with its token) and the suggester's ``~/explore_from``; calls its ``~/suggest_postures``
and its parameter services (the page's settings: ``time_budget``, ``strategy``,
``nominal_weight``, ``suggestions``; the suggester validates them), and follows its
``/parameter_events``.

Without a suggester the page says it is waiting for one and keeps what it showed; when the
suggester (re)starts, its latched outputs arrive and the page goes on. Off the loopback the
page needs a token (:mod:`mpm_ros.ros.page_gate`): the ``token`` parameter, or one generated
and printed with the page's URL.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Mapping
from functools import partial
import json
import signal
import sys
import threading
import time
from typing import Any

from geometry_msgs.msg import PoseArray, PoseStamped
from rcl_interfaces.msg import IntegerRange, ParameterDescriptor, ParameterEvent
import rclpy
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Header, String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from mpm_ros.core.errors import MpmError
from mpm_ros.core.robot import checked_urdf, default_config_path, load_robot_config
from mpm_ros.ros.conversions import check_robot_description
from mpm_ros.ros.page_gate import check_token, is_loopback, new_token

try:  # viser and yourdfpy are the [operator] extra: main() says so when they are missing
    from mpm_ros.ros.operator_page import (
        SETTINGS,
        OperatorPage,
        PageCallbacks,
        ShownPosture,
        assemble_anytime,
        assemble_result,
    )
    _MISSING: ImportError | None = None
except ImportError as exc:  # pragma: no cover - depends on the installation
    _MISSING = exc

NODE_NAME = 'posture_operator'
SUGGESTER = '/posture_suggester'
DEFAULT_PORT = 8080
EXECUTOR_THREADS = 4
STATUS_PERIOD_S = 0.5
# A More-like-this waits this long for the suggester to confirm the new centre on
# ~/exploring_from before asking for suggestions (republishing every second meanwhile).
CENTRE_CONFIRM_S = 10.0
CENTRE_REPUBLISH_S = 1.0
CENTRE_TOLERANCE_RAD = 1e-9
# Messages of the suggester kept while waiting for the others of the same result.
KEPT_MESSAGES = 8
# The longest a page waits for the answer of ~/suggest_postures (the suggester's budget is at
# most 600 s).
ANSWER_TIMEOUT_S = 660.0


def declared_parameters() -> list[tuple[str, Any, ParameterDescriptor]]:
    """The node's parameters (name, default, descriptor), all read at start-up.

    New descriptors on every call: rclpy fills in their name and type when declaring.
    """
    return [
        ('suggester', SUGGESTER, ParameterDescriptor(
            description='Full name of the posture_suggester node whose outputs are shown.',
            read_only=True)),
        ('host', '127.0.0.1', ParameterDescriptor(
            description='Address the web page listens on (127.0.0.1: this machine only; '
            '0.0.0.0: every interface, then with a token).', read_only=True)),
        ('token', '', ParameterDescriptor(
            description='What every request to the page must carry (its URL has ?token=...); '
            'empty: none on 127.0.0.1 / ::1 / localhost, a generated one on any other host '
            '(printed with the URL).', read_only=True)),
        ('port', DEFAULT_PORT, ParameterDescriptor(
            description='Port of the web page; the next free one when taken; 0: any free '
            'port.', integer_range=[IntegerRange(from_value=0, to_value=65535, step=1)],
            read_only=True)),
        ('robot_config', str(default_config_path()), ParameterDescriptor(
            description="Robot config (TOML) whose URDF is drawn: the suggester's "
            'robot_config; default: the shipped WAREC-1.', read_only=True)),
        ('urdf_path', '', ParameterDescriptor(
            description="URDF overriding the config's (the suggester's urdf_path); empty: the "
            "config's.", read_only=True)),
        ('shadows', True, ParameterDescriptor(
            description='The robots cast shadows in the 3D view; false for a browser that '
            'draws in software (headless Chromium: SwiftShader spends seconds a frame on '
            'them).', read_only=True)),
    ]


LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
INPUT = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                   reliability=ReliabilityPolicy.RELIABLE)


def _stamp_key(msg: Any) -> tuple[int, int]:
    return int(msg.header.stamp.sec), int(msg.header.stamp.nanosec)


def same_centre(a: Mapping[str, float], b: Mapping[str, float],
                tolerance: float = CENTRE_TOLERANCE_RAD) -> bool:
    """Whether two centres name the same joints with the same angles (rad)."""
    return a.keys() == b.keys() and all(abs(a[k] - b[k]) <= tolerance for k in a)


def answer_text(response: Trigger.Response) -> str:
    """One line about the suggester's answer to ~/suggest_postures."""
    try:
        doc = json.loads(response.message)
    except (TypeError, ValueError):
        return f'the suggester answered: {response.message[:200]}'
    if not response.success:
        return f'the suggester answered: {str(doc.get("error", "failure"))[:300]}'
    return (f'run {doc.get("run", "?")}: {len(doc.get("suggestions") or [])} suggestions '
            f'from {doc.get("postures", 0)} postures in {float(doc.get("elapsed_s") or 0):.1f} s')


def progress_text(status: Mapping[str, Any] | None, received_at: float,
                  now: float) -> str:
    """The live progress line from the suggester's last ``~/status`` (left time counted down)."""
    if not status:
        return 'ready'
    text = str(status.get('text', ''))
    if status.get('state') == 'running':
        left = status.get('left_s')
        postures = int(status.get('postures') or 0)
        best = status.get('best_cost')
        if isinstance(left, (int, float)):
            remaining = max(0.0, float(left) - (now - received_at))
            found = f'{postures} postures, best {float(best):,.0f} (N·m)²' \
                if postures and isinstance(best, (int, float)) else 'no posture yet'
            text = f'searching: {found}, {remaining:.1f} s left'
    return text


class PostureOperator(Node):
    """The operator page's node (module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        """Declare the parameters, start the web page, connect to the suggester.

        Args:
            kwargs: passed to :class:`rclpy.node.Node` (e.g. ``parameter_overrides``,
                ``context``).

        Raises:
            MpmError: the robot config or URDF cannot be read.
            OSError: the page cannot listen on ``host:port``.

        """
        super().__init__(NODE_NAME, **kwargs)
        # A list display: rclpy types the argument as a list of a union (lists are invariant).
        self.declare_parameters('', [*declared_parameters()])
        suggester = str(self.get_parameter('suggester').value).rstrip('/')
        self.suggester = suggester if suggester.startswith('/') else '/' + suggester
        urdf_override = str(self.get_parameter('urdf_path').value) or None
        config = load_robot_config(str(self.get_parameter('robot_config').value),
                                   urdf_override=urdf_override)
        # yourdfpy reads the URDF and its meshes itself: only once the files' rules passed.
        checked_urdf(config)
        host = str(self.get_parameter('host').value)
        given = str(self.get_parameter('token').value)
        token = check_token(given) if given else None if is_loopback(host) else new_token()

        self._lock = threading.Lock()
        self._summaries: OrderedDict[tuple[int, int], dict[str, Any]] = OrderedDict()
        self._trajectories: OrderedDict[tuple[int, int], JointTrajectory] = OrderedDict()
        self._poses: OrderedDict[tuple[int, int], PoseArray] = OrderedDict()
        self._shown: tuple[int, int] | None = None
        self._status: dict[str, Any] | None = None
        self._status_at = time.monotonic()
        self._centre: dict[str, float] | None = None
        self._centre_changed = threading.Condition(self._lock)
        self._seen_suggester = False
        self._last_status_line = ''
        self._acting = threading.Lock()
        self._stopping = threading.Event()
        self._anytime: dict[str, Any] = {}  # the running request's ~/postures, poses, status
        self._settings: dict[str, Any] = {}  # the suggester's values of the page's settings
        self._settings_asked = False

        self.page = OperatorPage(
            config.urdf_path, PageCallbacks(select=self._select, more_like_this=self._more,
                                            suggest_again=self._again,
                                            around_nominal=self._around_nominal,
                                            apply_settings=self._apply_settings),
            host=host, port=int(self.get_parameter('port').value), token=token,
            shadows=bool(self.get_parameter('shadows').value))

        inputs = MutuallyExclusiveCallbackGroup()
        for msg_type, topic, callback in (
                (JointTrajectory, 'suggestions', self._on_suggestions),
                (PoseArray, 'suggestion_base_poses', self._on_poses),
                (String, 'summary', self._on_summary),
                (String, 'status', self._on_status),
                (JointTrajectory, 'postures', partial(self._on_anytime, 'postures')),
                (PoseArray, 'posture_base_poses', partial(self._on_anytime, 'poses')),
                (JointState, 'exploring_from', self._on_exploring_from)):
            self.create_subscription(msg_type, f'{self.suggester}/{topic}', callback, LATCHED,
                                     callback_group=inputs)
        # Its own group: drawing a new model must not hold up the results.
        self.create_subscription(String, f'{self.suggester}/robot_description',
                                 self._on_robot_description, LATCHED,
                                 callback_group=MutuallyExclusiveCallbackGroup())
        self._suggester_parameters = AsyncParameterClient(
            self, self.suggester, callback_group=MutuallyExclusiveCallbackGroup())
        self._suggester_parameters.on_parameter_event(self._on_parameter_event,
                                            callback_group=MutuallyExclusiveCallbackGroup())
        self._selected_pub = self.create_publisher(JointState, '~/selected_posture', LATCHED)
        self._selected_pose_pub = self.create_publisher(PoseStamped, '~/selected_base_pose',
                                                        LATCHED)
        self._explore_pub = self.create_publisher(JointState, f'{self.suggester}/explore_from',
                                                  INPUT)
        self._url_pub = self.create_publisher(String, '~/url', LATCHED)
        self._suggest_client = self.create_client(
            Trigger, f'{self.suggester}/suggest_postures',
            callback_group=MutuallyExclusiveCallbackGroup())
        self.create_timer(STATUS_PERIOD_S, self._refresh_status,
                          callback_group=MutuallyExclusiveCallbackGroup())
        self.url = self.page.url
        self._url_pub.publish(String(data=self.url))
        self.get_logger().info(f'operator page: {self.url} (showing {self.suggester})')
        if token is not None and not given:
            self.get_logger().info(f'generated the token of the page (host {host} is not this '
                                   f'machine only): open {self.url}')
        self._refresh_status()

    def close(self) -> None:
        """Stop the web page; a running action gives up (its thread is a daemon)."""
        self._stopping.set()
        with self._centre_changed:
            self._centre_changed.notify_all()
        self.page.stop()

    # -- the suggester's outputs ---------------------------------------------------------------

    def _keep(self, store: OrderedDict[tuple[int, int], Any], key: tuple[int, int],
              value: Any) -> None:
        store[key] = value
        store.move_to_end(key)
        while len(store) > KEPT_MESSAGES:
            store.popitem(last=False)

    def _guarded(self, what: str, work: Any) -> None:
        try:
            work()
        except Exception as exc:  # noqa: BLE001 - a bad message must not stop the page
            self.get_logger().warning(f'{what} ignored: {type(exc).__name__}: {exc}',
                                      throttle_duration_sec=1.0)

    def _on_suggestions(self, msg: JointTrajectory) -> None:
        def work() -> None:
            with self._lock:
                self._keep(self._trajectories, _stamp_key(msg), msg)
            self._assemble()
        self._guarded('~/suggestions', work)

    def _on_poses(self, msg: PoseArray) -> None:
        def work() -> None:
            with self._lock:
                self._keep(self._poses, _stamp_key(msg), msg)
            self._assemble()
        self._guarded('~/suggestion_base_poses', work)

    def _on_summary(self, msg: String) -> None:
        def work() -> None:
            doc = json.loads(msg.data)
            stamp = doc.get('stamp') or {}
            key = (int(stamp.get('sec', -1)), int(stamp.get('nanosec', -1)))
            with self._lock:
                self._keep(self._summaries, key, doc)
            self._assemble()
        self._guarded('~/summary', work)

    def _assemble(self) -> None:
        """Show the newest summary whose suggestions and poses have all arrived."""
        with self._lock:
            if not self._summaries:
                return
            key, doc = next(reversed(self._summaries.items()))
            if key == self._shown:
                return
            trajectory, poses = self._trajectories.get(key), self._poses.get(key)
            if trajectory is None or poses is None:
                return
            result = assemble_result(doc, trajectory, poses)
            if result is None:
                return
            self._shown = key
        self.page.show(result)

    def _on_status(self, msg: String) -> None:
        def work() -> None:
            doc = json.loads(msg.data)
            with self._lock:
                self._status = doc if isinstance(doc, dict) else None
                self._status_at = time.monotonic()
            self._refresh_status()
            self._on_anytime('status', doc)
        self._guarded('~/status', work)

    def _on_anytime(self, what: str, msg: Any) -> None:
        """Show what a running request has found so far, once its three messages agree."""
        def work() -> None:
            with self._lock:
                self._anytime[what] = msg
                status, postures, poses = (self._anytime.get(k)
                                           for k in ('status', 'postures', 'poses'))
                if not isinstance(status, dict) or postures is None or poses is None:
                    return
                result = assemble_anytime(status, postures, poses)
                # Never over a final result: a request's ~/postures are all older than its
                # ~/suggestions (late messages of a finished request are left alone).
                if result is None or result.stamp <= self._final_stamp() or \
                        self._shown == result.stamp:
                    return
                self._shown = result.stamp
            self.page.show(result)
        self._guarded(f'~/{what} (anytime)', work)

    def _final_stamp(self) -> tuple[int, int]:
        """The stamp of the final result on the page ((-1, -1): none)."""
        shown, _ = self.page.current()
        return shown.stamp if shown is not None and not shown.provisional else (-1, -1)

    def _on_robot_description(self, msg: String) -> None:
        def work() -> None:
            check_robot_description(msg.data)
            self.page.set_model(msg.data, f'`{self.suggester}/robot_description`')
            self.get_logger().info(f'drawing the robot of {self.suggester}/robot_description')
        self._guarded('~/robot_description', work)

    # -- the suggester's parameters (the page's settings) ------------------------------------

    def _fetch_settings(self) -> None:
        """Ask the suggester for the settings' values (once it is there)."""
        if self._settings_asked or not self._suggester_parameters.services_are_ready():
            return
        self._settings_asked = True

        def done(future: Any) -> None:
            try:
                values = [parameter_value_to_python(v) for v in future.result().values]
            except Exception:  # noqa: BLE001 - a failed answer: ask again later
                self._settings_asked = False
                return
            with self._lock:
                self._settings.update(zip(SETTINGS, values))
                settings = dict(self._settings)
            self.page.show_settings(settings)
        self._suggester_parameters.get_parameters(list(SETTINGS), callback=done)

    def _on_parameter_event(self, event: ParameterEvent) -> None:
        if event.node != self.suggester:
            return
        changed = {p.name: parameter_value_to_python(p.value)
                   for p in (*event.new_parameters, *event.changed_parameters)
                   if p.name in SETTINGS}
        if changed:
            with self._lock:
                self._settings.update(changed)
            self.page.show_settings(changed)

    def _apply_settings(self, values: dict[str, Any]) -> None:
        """Set the suggester's parameters that differ from the page's; say how it took them."""
        if not self._suggester_parameters.services_are_ready():
            self.page.settings_answer(f'cannot apply: waiting for {self.suggester}')
            return
        with self._lock:
            known = dict(self._settings)
        wanted = {k: v for k, v in values.items() if known.get(k) != v}
        if not wanted:
            self.page.settings_answer('nothing to change: the suggester has these settings')
            return
        names = list(wanted)

        def done(future: Any) -> None:
            try:
                results = future.result().results
            except Exception as exc:  # noqa: BLE001 - the page says why
                self.page.settings_answer(f'the suggester did not answer: {exc}')
                return
            accepted = {n: wanted[n] for n, r in zip(names, results) if r.successful}
            refused = [f'**{n} = {wanted[n]}** refused: {r.reason}'
                       for n, r in zip(names, results) if not r.successful]
            with self._lock:
                self._settings.update(accepted)
                settings = dict(self._settings)
            self.page.show_settings(settings)  # a refused value goes back to the suggester's
            text = ', '.join(f'{n} = {v}' for n, v in accepted.items())
            self.page.settings_answer('  \n'.join(
                ([f'set on {self.suggester}: {text} (from the next request)'] if accepted
                 else []) + refused))
        self.page.settings_answer('asking the suggester …')
        self._suggester_parameters.set_parameters(
            [Parameter(n, value=v) for n, v in wanted.items()], callback=done)

    def _on_exploring_from(self, msg: JointState) -> None:
        with self._centre_changed:
            self._centre = {str(n): float(p) for n, p in zip(msg.name, msg.position)}
            self._centre_changed.notify_all()

    def _refresh_status(self) -> None:
        """The page's status line: whether the suggester is there, and its progress."""
        connected = self._suggest_client.service_is_ready()
        if connected:
            self._fetch_settings()
        else:
            self._settings_asked = False  # a suggester that comes back: its values again
        with self._lock:
            status, received_at = self._status, self._status_at
            self._seen_suggester |= connected
            seen = self._seen_suggester
        if connected:
            line = f'**{self.suggester}**: {progress_text(status, received_at, time.monotonic())}'
        elif seen:
            line = (f'**lost {self.suggester}**: waiting for it to come back (what is shown '
                    'is its last result)')
        else:
            line = f'**waiting for {self.suggester}** (start it: mpm_node)'
        if line != self._last_status_line:
            self._last_status_line = line
            self.page.status(line)

    # -- the buttons ---------------------------------------------------------------------------

    def _select(self, posture: ShownPosture) -> None:
        result, index = self.page.current()
        frame = result.frame_id if result is not None else ''
        header = Header(stamp=self.get_clock().now().to_msg(), frame_id=frame)
        self._selected_pub.publish(JointState(header=header, name=list(posture.joint_names),
                                              position=list(posture.positions),
                                              effort=list(posture.torques)))
        pose = PoseStamped(header=header)
        pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = posture.base_position
        o = pose.pose.orientation
        o.x, o.y, o.z, o.w = posture.base_orientation_xyzw
        self._selected_pose_pub.publish(pose)
        run = result.run if result is not None else 0
        if result is not None:
            self.page.mark_selected(result, posture.rank)
        self.page.say(f'selected suggestion {index + 1} (posture #{posture.rank} of run {run}, '
                      f'{posture.cost:,.0f} (N·m)²): published on '
                      f'{self.resolve_topic_name("~/selected_posture")}')

    def _act(self, what: str, work: Any) -> None:
        """Run a slow action (centre, then a request) in a thread of its own, one at a time.

        A daemon thread: a request still running when the page stops must not keep the
        process alive (its answer would never come).
        """
        if self._stopping.is_set():
            return
        if not self._acting.acquire(blocking=False):
            self.page.say(f'{what}: still busy with the previous action')
            return

        def run() -> None:
            try:
                work()
            except Exception as exc:  # noqa: BLE001 - the page must stay usable
                self.get_logger().error(f'{what} failed: {type(exc).__name__}: {exc}')
                self.page.say(f'{what} failed: {exc}')
            finally:
                self._acting.release()
        threading.Thread(target=run, name='operator-action', daemon=True).start()

    def _more(self, posture: ShownPosture) -> None:
        self._act('More like this', lambda: self._explore_then_ask(
            posture.joints(), f'around posture #{posture.rank}'))

    def _around_nominal(self) -> None:
        self._act('Around the nominal', lambda: self._explore_then_ask({}, 'around the nominal'))

    def _again(self) -> None:
        self._act('Suggest again', lambda: self._ask('new suggestions'))

    def _explore_then_ask(self, centre: dict[str, float], what: str) -> None:
        """Set the suggester's centre, wait for its confirmation, then ask for suggestions."""
        if not self._suggest_client.service_is_ready():
            self.page.say(f'cannot ask {what}: waiting for {self.suggester}')
            return
        self.page.say(f'setting the centre {what} …')
        message = JointState(name=list(centre), position=list(centre.values()))
        deadline = time.monotonic() + CENTRE_CONFIRM_S
        with self._centre_changed:
            while not (self._centre is not None and same_centre(self._centre, centre)):
                now = time.monotonic()
                if self._stopping.is_set():
                    return
                if now >= deadline:
                    self.page.say(f'{self.suggester} did not confirm the centre within '
                                  f'{CENTRE_CONFIRM_S:.0f} s (see its log); not asking')
                    return
                self._explore_pub.publish(message)
                self._centre_changed.wait(min(CENTRE_REPUBLISH_S, deadline - now))
        self._ask(what)

    def _ask(self, what: str) -> None:
        """Call ~/suggest_postures and report the answer (from the action thread)."""
        if not self._suggest_client.service_is_ready():
            self.page.say(f'cannot ask for {what}: waiting for {self.suggester}')
            return
        # The answer comes after the result's topics: it must not hide what was said since
        # (a Select on the new result).
        asked = self.page.say(f'asking {self.suggester} for {what} …')
        done = threading.Event()
        future = self._suggest_client.call_async(Trigger.Request())
        future.add_done_callback(lambda _: done.set())
        deadline = time.monotonic() + ANSWER_TIMEOUT_S
        while not done.wait(STATUS_PERIOD_S):
            if self._stopping.is_set():
                return
            if time.monotonic() > deadline:
                self.page.say_again(asked, f'no answer from {self.suggester} within '
                                    f'{ANSWER_TIMEOUT_S:.0f} s')
                return
        response = future.result()
        self.page.say_again(asked, answer_text(response) if response is not None else
                            f'no answer from {self.suggester}')


def main(args: list[str] | None = None) -> int:
    """Run the page's node until SIGINT/SIGTERM; returns the exit status."""
    if _MISSING is not None:
        print(f"{NODE_NAME}: the page needs the [operator] extra: pip install 'mpm_ros[operator]' "
              f'({_MISSING})', file=sys.stderr)
        return 2
    rclpy.init(args=args)
    node: PostureOperator | None = None
    executor: MultiThreadedExecutor | None = None
    status = 0
    try:
        node = PostureOperator()
        executor = MultiThreadedExecutor(num_threads=EXECUTOR_THREADS)
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (MpmError, OSError, ValueError) as exc:
        print(f'{NODE_NAME}: cannot start: {exc}', file=sys.stderr)
        status = 1
    finally:
        # Ctrl-C in a terminal reaches every process of the group, and mpm-demo then sends its
        # own SIGINT: a second one must not interrupt the clean-up.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        if node is not None:
            node.close()
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return status


__all__ = ['PostureOperator', 'answer_text', 'declared_parameters', 'main', 'progress_text',
           'same_centre']

if __name__ == '__main__':
    sys.exit(main())
