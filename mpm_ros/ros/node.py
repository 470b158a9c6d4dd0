"""The ``posture_suggester`` node: nominal posture and obstacles in, posture suggestions out.

Subscriptions: ``nominal_joint_states`` (sensor_msgs/JointState), ``obstacles``
(visualization_msgs/MarkerArray), ``~/explore_from`` (sensor_msgs/JointState: the centre of
the next runs' sampling; empty: the nominal) and, with ``use_robot_description``,
``robot_description`` (std_msgs/String, transient local). Services: ``~/suggest_postures`` and
``~/cancel`` (std_srvs/Trigger). Publications (reliable, transient local, depth 1):
``~/postures`` (trajectory_msgs/JointTrajectory), ``~/posture_base_poses``
(geometry_msgs/PoseArray), ``~/suggestions`` and ``~/suggestion_base_poses`` (the k chosen
postures, same layouts), ``~/nominal``, ``~/local_maximum`` and ``~/exploring_from``
(sensor_msgs/JointState), ``~/summary`` and ``~/status`` (std_msgs/String, JSON: the last
request's summary; the progress of the running one), ``~/posture_markers``
(visualization_msgs/MarkerArray: ghost robots of the postures, for RViz or Foxglove).

The node is thin: message validation lives in :mod:`mpm_ros.ros.conversions`, the search in
:mod:`mpm_ros.core.search`. Subscriptions are raw so that oversized messages are refused before
rclpy turns them into Python objects. Files named by parameters are read under the rules of
:mod:`mpm_ros.core.files`; a robot changed while the node runs (``robot_config``, ``urdf_path``,
``robot_description``) is loaded first in a child process (:mod:`mpm_ros.core.isolation`) that
``~/cancel``, a shutdown or :data:`LOAD_TIMEOUT_S` stops, and only then in the node.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Sequence
import dataclasses
import math
import sys
import threading
import time
import traceback
from typing import Any

from geometry_msgs.msg import PoseArray
import numpy as np
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
import rclpy
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.exceptions import InvalidParameterValueException
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSPolicyKind, QoSProfile, ReliabilityPolicy
from rclpy.qos_overriding_options import QoSOverridingOptions
from sensor_msgs.msg import JointState
from std_msgs.msg import Header, String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import MarkerArray

from mpm_ros.core.errors import CancelledError, InvalidInputError, MpmError
from mpm_ros.core.isolation import call_in_child, start_child_server, stop_child_server
from mpm_ros.core.minima import Minimum
from mpm_ros.core.obstacles import Obstacle
from mpm_ros.core.options import OPTIONS, Option, from_parameters, problem_settings, run_config
from mpm_ros.core.posture import Posture
from mpm_ros.core.problem import PostureProblem, PostureSpec
from mpm_ros.core.robot import RobotModel, check_robot, checked_urdf, load_robot_config
from mpm_ros.core.search import RunConfig, RunResult, Search
from mpm_ros.core.selection import (
    Neighbourhood,
    SelectionRule,
    Suggestion,
    select_minima,
)
from mpm_ros.core.strategies import LocalSolve
from mpm_ros.ros.conversions import (
    MAX_JOINT_STATE_BYTES,
    MAX_MARKER_ARRAY_BYTES,
    MAX_MARKER_POSTURES,
    MAX_ROBOT_DESCRIPTION_BYTES,
    POSTURE_MARKER_SPACING_M,
    ObstacleKey,
    apply_marker_array,
    check_robot_description,
    deserialize_bounded,
    explore_from_joint_state,
    nominal_from_joint_state,
    obstacle_to_json,
    posture_markers,
    posture_to_joint_state,
    postures_to_pose_array,
    postures_to_trajectory,
    request_spec,
    run_summary,
    suggestion_summaries,
    suggestions_to_trajectory,
    to_json,
)
from mpm_ros.ros.sigint import take_sigint

NODE_NAME = 'posture_suggester'
MODULE = 'mpm_ros.ros.node'  # how the SIGINT set-up re-executes it: python -m MODULE
# A running request, a busy answer, the subscriptions, cancel, a parameter change and a
# robot_description, each of the last two possibly waiting for a robot load.
EXECUTOR_THREADS = 6
# A robot whose load takes longer (in the child process) is refused: the node loads an accepted
# robot itself afterwards, and pinocchio holds the interpreter while it does (real robots load
# in 0.03–0.2 s here; a URDF of 1000 links took 2.4 s, one of 3000 links 49 s).
LOAD_TIMEOUT_S = 5.0
MAX_STRING_PARAMETER = 4096
INPUT_WARNINGS_KEPT = 20
# Anytime republishing recomputes the whole message; at most this often keeps a long request
# with many minima from spending its budget on messages.
REPUBLISH_INTERVAL_S = 0.2
# The ghost robots cost about 6 ms per posture to build: republished less often.
MARKER_REPUBLISH_INTERVAL_S = 1.0
SHUTDOWN_WAIT_S = 0.8
SPIN_PERIOD_S = 0.1
INPUT_TOPICS = ('nominal_joint_states', 'obstacles', 'robot_description', 'explore_from')

RESULT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)
# Volatile subscriptions match both volatile and transient-local publishers; a latched scene can
# still be received by overriding durability (qos_overrides./obstacles.subscription.durability).
JOINT_STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                             reliability=ReliabilityPolicy.RELIABLE)
# MarkerArrays are incremental (ADD here, DELETE there): a deep queue so a burst loses none.
OBSTACLE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                          reliability=ReliabilityPolicy.RELIABLE)
ROBOT_DESCRIPTION_QOS = RESULT_QOS


# The node's own parameters; those of the search come from mpm_ros.core.options.
NODE_OPTIONS: tuple[Option, ...] = (
    Option('use_robot_description', None, bool, False,
           'take the URDF from the robot_description topic instead of urdf_path (set at '
           'start-up only)'),
    Option('world_frame', None, str, 'world',
           'frame of the obstacles and of the published poses; markers in any other non-empty '
           'frame are refused'),
    Option('marker_spacing', None, float, POSTURE_MARKER_SPACING_M,
           'distance along world y between the ghost robots of ~/posture_markers (0 overlays '
           'them at their own poses)', unit='m', low=0.0, high=20.0),
    Option('marker_postures', None, int, MAX_MARKER_POSTURES,
           'ghost robots drawn on ~/posture_markers, the cheapest first (0: only the status '
           'line)', low=0, high=100),
)
PARAMETERS: dict[str, Option] = {o.name: o for o in NODE_OPTIONS[:1] + OPTIONS + NODE_OPTIONS[1:]
                                 if o.node}
READ_ONLY = ('use_robot_description',)


def _descriptor(option: Option) -> ParameterDescriptor:
    constraints = f'one of: {", ".join(option.choices)}' if option.choices else ''
    descriptor = ParameterDescriptor(name=option.name,
                                     description=option.parameter_description(),
                                     additional_constraints=constraints,
                                     read_only=option.name in READ_ONLY)
    if option.low is not None and option.high is not None:
        if isinstance(option.parameter_default, float):
            descriptor.floating_point_range = [FloatingPointRange(
                from_value=float(option.low), to_value=float(option.high), step=0.0)]
        else:
            descriptor.integer_range = [IntegerRange(
                from_value=int(option.low), to_value=int(option.high), step=1)]
    return descriptor


class _AnytimePublisher:
    """Publishes the minima found so far while a request runs, and once at its end."""

    def __init__(self, node: PostureSuggester, problem: PostureProblem, frame_id: str,
                 budget_s: float, status: dict[str, Any],
                 select: Callable[[Sequence[Minimum]], tuple[Suggestion, ...]],
                 nominal: Posture, scene: dict[str, Any]) -> None:
        self._node = node
        self._problem = problem
        self._select = select
        self._nominal = nominal
        self._scene = scene
        self._frame_id = frame_id
        self._start = time.monotonic()
        self._deadline = self._start + budget_s
        self._status = status
        # Minimum.solve_index is unique within a run, and a minimum's x never changes.
        self._postures: dict[int, Posture] = {}
        self._last_publish: float | None = None
        self._last_markers: float | None = None
        self.published = 0
        self.error: str | None = None

    def postures(self, minima: Sequence[Minimum]) -> list[Posture]:
        """Describe the minima as postures, computing each once."""
        out = []
        for minimum in minima:
            posture = self._postures.get(minimum.solve_index)
            if posture is None:
                posture = self._problem.posture(minimum.x)
                self._postures[minimum.solve_index] = posture
            out.append(posture)
        return out

    def on_solve(self, solve: LocalSolve, minima: tuple[Minimum, ...], is_new: bool) -> None:
        """Search callback: republish on a new minimum (throttled); never raises."""
        if not is_new:
            return
        try:
            postures = self.postures(minima)
            now = time.monotonic()
            if self._last_publish is not None and \
                    now - self._last_publish < REPUBLISH_INTERVAL_S:
                return
            self._last_publish = now
            stamp = self._node.publish_postures(postures, self._frame_id)
            self.published += 1
            left = max(0.0, self._deadline - now)
            # The suggestions so far, as entries of the ~/postures just published: a page can
            # show them while the run goes on (~/suggestions comes at the end).
            anytime = dict(self._scene, stamp=_stamp_json(stamp), suggestions=suggestion_summaries(
                postures, self._select(minima), self._nominal, minima=minima))
            self._node.publish_status(dict(
                self._status, postures=len(postures), best_cost=round(postures[0].cost, 3),
                elapsed_s=round(now - self._start, 3), left_s=round(left, 3),
                text=f'searching: {len(postures)} postures, best {postures[0].cost:.0f} '
                     f'(N·m)², {left:.1f} s left', anytime=anytime))
            if self._last_markers is None or \
                    now - self._last_markers >= MARKER_REPUBLISH_INTERVAL_S:
                self._last_markers = now
                self._node.publish_markers(
                    postures, self._frame_id, self._problem.robot,
                    f'searching: {len(postures)} postures, best {postures[0].cost:.0f} '
                    f'(N·m)², {left:.1f} s left')
        except Exception as exc:  # noqa: BLE001 - an exception here would end the search
            if self.error is None and self._node.context.ok():
                self.error = f'anytime publication failed: {type(exc).__name__}: {exc}'
                self._node.get_logger().error(self.error)

    def finish(self, minima: Sequence[Minimum], result: RunResult) -> list[Posture]:
        """Publish the final result; returns its postures."""
        postures = self.postures(minima)
        self._node.publish_postures(postures, self._frame_id)
        self.published += 1
        stats = result.stats
        found = f'{len(postures)} postures' if postures else 'no feasible posture'
        try:
            self._node.publish_markers(
                postures, self._frame_id, self._problem.robot,
                f'{found} in {stats.elapsed_s:.1f} s ({stats.local_solves} local solves, '
                f'stopped by {result.stop_reason})')
        except Exception as exc:  # noqa: BLE001 - the pictures must not cost the answer
            if self.error is None:
                self.error = f'marker publication failed: {type(exc).__name__}: {exc}'
                self._node.get_logger().error(self.error)
        return postures


class PostureSuggester(Node):
    """The ROS 2 face of the posture search (module docstring)."""

    def __init__(self, search: Search | None = None, **kwargs: Any) -> None:
        """Declare parameters, load the robot, create the interfaces.

        Args:
            search: the search engine to use (and not close); by default the node owns one.
            kwargs: passed to :class:`rclpy.node.Node` (e.g. ``parameter_overrides``,
                ``context``).

        Raises:
            InvalidParameterValueException: a parameter override is out of range.
            MpmError: the robot cannot be loaded.

        """
        super().__init__(NODE_NAME, **kwargs)
        self._search = search if search is not None else Search()
        self._owns_search = search is None
        self._run_lock = threading.Lock()
        self._state_lock = threading.Lock()
        self._cancel: threading.Event | None = None
        # Robot loads in progress: each one's cancel event and what it loads.
        self._loads: dict[threading.Event, str] = {}
        self._closing = False
        self._nominal: dict[str, float] = {}
        self._obstacles: dict[ObstacleKey, Obstacle] = {}
        self._robot_description: str | None = None
        self._robot: RobotModel | None = None
        self._explore_from: dict[str, float] = {}
        self._runs = 0
        self._input_warnings: deque[str] = deque(maxlen=INPUT_WARNINGS_KEPT)
        self._values: dict[str, Any] = {name: p.parameter_default
                                        for name, p in PARAMETERS.items()}
        self.requests_served = 0
        self._received = dict.fromkeys(INPUT_TOPICS, 0)

        self._declaring = True
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.declare_parameters('', [(name, p.parameter_default, _descriptor(p))
                                     for name, p in PARAMETERS.items()])
        self._declaring = False
        if not self._values['use_robot_description']:
            # The operator's start-up parameters: loaded here, the files' rules checked.
            self._robot = self._load_robot(self._values, isolated=False)
        # The process later robot loads fork from (it imports the engine once, now).
        start_child_server()

        workers = run_config(from_parameters(self._values)).effective_workers
        # Spawn now, so the first request does not pay for interpreter start-ups.
        self._search.warm(workers)

        inputs = MutuallyExclusiveCallbackGroup()
        description_group = MutuallyExclusiveCallbackGroup()
        # Reentrant: a second request must reach its callback to be told "busy" at once.
        requests = ReentrantCallbackGroup()
        cancels = MutuallyExclusiveCallbackGroup()
        overrides = QoSOverridingOptions(policy_kinds=(
            QoSPolicyKind.HISTORY, QoSPolicyKind.DEPTH, QoSPolicyKind.RELIABILITY,
            QoSPolicyKind.DURABILITY))
        self.create_subscription(JointState, 'nominal_joint_states', self._on_joint_state,
                                 JOINT_STATE_QOS, callback_group=inputs, raw=True,
                                 qos_overriding_options=overrides)
        self.create_subscription(MarkerArray, 'obstacles', self._on_markers, OBSTACLE_QOS,
                                 callback_group=inputs, raw=True,
                                 qos_overriding_options=overrides)
        self.create_subscription(JointState, '~/explore_from', self._on_explore_from,
                                 JOINT_STATE_QOS, callback_group=inputs, raw=True,
                                 qos_overriding_options=overrides)
        if self._values['use_robot_description']:
            self.create_subscription(String, 'robot_description', self._on_robot_description,
                                     ROBOT_DESCRIPTION_QOS, callback_group=description_group,
                                     raw=True)
        self._postures_pub = self.create_publisher(JointTrajectory, '~/postures', RESULT_QOS)
        self._poses_pub = self.create_publisher(PoseArray, '~/posture_base_poses', RESULT_QOS)
        self._suggestions_pub = self.create_publisher(JointTrajectory, '~/suggestions',
                                                      RESULT_QOS)
        self._suggestion_poses_pub = self.create_publisher(PoseArray, '~/suggestion_base_poses',
                                                           RESULT_QOS)
        self._nominal_pub = self.create_publisher(JointState, '~/nominal', RESULT_QOS)
        self._maximum_pub = self.create_publisher(JointState, '~/local_maximum', RESULT_QOS)
        self._exploring_pub = self.create_publisher(JointState, '~/exploring_from', RESULT_QOS)
        self._markers_pub = self.create_publisher(MarkerArray, '~/posture_markers', RESULT_QOS)
        self._summary_pub = self.create_publisher(String, '~/summary', RESULT_QOS)
        self._status_pub = self.create_publisher(String, '~/status', RESULT_QOS)
        self._description_pub = self.create_publisher(String, '~/robot_description', RESULT_QOS)
        self._described: RobotModel | None = None
        self.create_service(Trigger, '~/suggest_postures', self._on_suggest,
                            callback_group=requests)
        self.create_service(Trigger, '~/cancel', self._on_cancel, callback_group=cancels)
        robot_name = self._robot.config.name if self._robot else '(from robot_description)'
        if self._robot is not None:
            self.publish_robot_description(self._robot, None)
        self._publish_exploring_from({})
        self.publish_status({'state': 'idle', 'run': 0, 'text': 'ready: no request yet'})
        self.get_logger().info(
            f'ready: robot {robot_name}, strategy {self._values["strategy"]}, '
            f'budget {self._values["time_budget"]} s, {workers} worker(s)')

    # -- state, for callers and tests -----------------------------------------------------

    @property
    def busy(self) -> bool:
        """A request is running."""
        return self._run_lock.locked()

    @property
    def search(self) -> Search:
        """The search engine (its worker pool lists the worker processes)."""
        return self._search

    def obstacles(self) -> dict[ObstacleKey, Obstacle]:
        """Return a copy of the current obstacles by (ns, id)."""
        with self._state_lock:
            return dict(self._obstacles)

    def nominal_overrides(self) -> dict[str, float]:
        """Return a copy of the joint values received on nominal_joint_states."""
        with self._state_lock:
            return dict(self._nominal)

    def explore_from(self) -> dict[str, float]:
        """Return a copy of the centre set on ~/explore_from (empty: the nominal)."""
        with self._state_lock:
            return dict(self._explore_from)

    def received(self) -> dict[str, int]:
        """Count the messages each input topic has delivered (used or refused)."""
        with self._state_lock:
            return dict(self._received)

    def robot(self) -> RobotModel | None:
        """Return the robot model in use (None while waiting for robot_description)."""
        return self._robot

    def loading_robot(self) -> str | None:
        """What robot is being loaded (checked in a child process), or None."""
        with self._state_lock:
            return '; '.join(self._loads.values()) or None

    # -- parameters -----------------------------------------------------------------------

    def _load_robot(self, values: dict[str, Any], urdf_xml: str | None = None,
                    isolated: bool = True) -> RobotModel:
        """The robot of ``values`` (and ``urdf_xml``), loaded; with ``isolated``, checked first.

        The files' rules are checked at once here (:func:`~mpm_ros.core.robot.checked_urdf`:
        nothing that could block or grow is read; the meshes are checked, not loaded), then the
        load itself runs in a child process, which ``~/cancel``, :meth:`close` or
        :data:`LOAD_TIMEOUT_S` kills; only a robot that loaded there is loaded in the node.

        Raises:
            MpmError: the robot cannot be used, or its load was stopped (the reason).

        """
        options = from_parameters(values)
        spec = PostureSpec(config_path=options['robot_config'], urdf_path=options['urdf_path'],
                           urdf_xml=urdf_xml)
        if isolated:
            config = load_robot_config(spec.config_path, urdf_override=spec.urdf_path)
            checked_urdf(config, urdf_xml)
            self._check_in_child(spec, 'robot_description' if urdf_xml is not None else
                                 f'URDF {config.urdf_path} of robot config {spec.config_path}')
        robot = spec.robot()
        robot.nominal_configuration()  # the config's nominal names joints of this URDF
        return robot

    def _check_in_child(self, spec: PostureSpec, what: str) -> None:
        """Load the robot of ``spec`` in a child process (:meth:`_load_robot`), as a check."""
        cancel = threading.Event()
        with self._state_lock:
            if self._closing:
                raise CancelledError('the node is shutting down')
            self._loads[cancel] = what
        try:
            verdict = call_in_child(check_robot, (spec.config_path, spec.urdf_path,
                                                  spec.urdf_xml),
                                    f'loading the {what}', LOAD_TIMEOUT_S, cancel)
        finally:
            with self._state_lock:
                del self._loads[cancel]
        self.get_logger().info(f'robot checked in a child process: {verdict}')

    def _on_set_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        try:
            return self._validate_parameters(parameters)
        except Exception as exc:  # noqa: BLE001 - an exception would escape into rclpy
            return SetParametersResult(successful=False,
                                       reason=f'{type(exc).__name__}: {exc}')

    def _validate_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        merged = dict(self._values)
        for parameter in parameters:
            if parameter.name not in PARAMETERS:
                continue  # qos_overrides.* and other read-only parameters rclpy declares
            spec = PARAMETERS[parameter.name]
            value = parameter.value
            if isinstance(value, float) and not math.isfinite(value):
                return SetParametersResult(
                    successful=False, reason=f'{parameter.name} must be finite, got {value}')
            if isinstance(value, str) and len(value) > MAX_STRING_PARAMETER:
                return SetParametersResult(
                    successful=False,
                    reason=f'{parameter.name} longer than {MAX_STRING_PARAMETER} characters')
            if spec.choices and value not in spec.choices:
                return SetParametersResult(
                    successful=False, reason=f'unknown {parameter.name} {value!r}; valid: '
                    f'{", ".join(spec.choices)}')
            merged[parameter.name] = value
        if not merged['world_frame']:
            return SetParametersResult(successful=False, reason='world_frame must not be empty')
        try:
            run_config(from_parameters(merged))
            problem_settings(from_parameters(merged))
        except MpmError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        robot = self._robot
        robot_changed = any(merged[k] != self._values[k] for k in ('robot_config', 'urdf_path'))
        if robot_changed and not self._declaring:
            try:
                if merged['use_robot_description']:
                    load_robot_config(merged['robot_config'])
                    if self._robot_description is not None:
                        robot = self._load_robot(merged, self._robot_description)
                else:
                    robot = self._load_robot(merged)
            except MpmError as exc:
                return SetParametersResult(successful=False, reason=str(exc))
        with self._state_lock:
            self._values = merged
            self._robot = robot
        return SetParametersResult(successful=True)

    # -- inputs ---------------------------------------------------------------------------

    def _guarded(self, what: str, work: Callable[[], list[str]]) -> None:
        warnings: list[str] = []
        try:
            warnings = work()
        except MpmError as exc:
            warnings = [str(exc)]
        except Exception:  # noqa: BLE001 - a subscription callback must never kill the node
            self.get_logger().error(f'{what} callback failed:\n{traceback.format_exc()}')
        finally:
            # Together: a request sees a message counted exactly when it sees its warnings.
            with self._state_lock:
                self._input_warnings.extend(warnings)
                self._received[what] += 1
        for text in warnings:
            # One site, throttled: a hostile publisher must not flood the log.
            self.get_logger().warning(text, throttle_duration_sec=1.0)

    def _loaded_robot(self, what: str) -> RobotModel:
        """The robot model, or a refusal of ``what`` while there is none."""
        robot = self._robot
        if robot is None:
            raise InvalidInputError(
                f'{what} ignored: no robot model yet (waiting for robot_description)')
        return robot

    def _on_joint_state(self, data: bytes) -> None:
        def work() -> list[str]:
            msg = deserialize_bounded(data, JointState, MAX_JOINT_STATE_BYTES, 'JointState')
            robot = self._loaded_robot('JointState')
            values, warnings = nominal_from_joint_state(msg, robot.joint_names, robot.lower,
                                                        robot.upper)
            with self._state_lock:
                self._nominal.update(values)
            return warnings
        self._guarded('nominal_joint_states', work)

    def _on_explore_from(self, data: bytes) -> None:
        def work() -> list[str]:
            msg = deserialize_bounded(data, JointState, MAX_JOINT_STATE_BYTES, 'explore_from')
            robot = self._loaded_robot('explore_from')
            values, warnings = explore_from_joint_state(msg, robot.joint_names, robot.lower,
                                                        robot.upper)
            order = {name: i for i, name in enumerate(robot.joint_names)}
            values = dict(sorted(values.items(), key=lambda item: order[item[0]]))
            with self._state_lock:
                self._explore_from = values
            self._publish_exploring_from(values)
            return warnings
        self._guarded('explore_from', work)

    def _on_markers(self, data: bytes) -> None:
        def work() -> list[str]:
            msg = deserialize_bounded(data, MarkerArray, MAX_MARKER_ARRAY_BYTES, 'MarkerArray')
            with self._state_lock:
                world_frame = self._values['world_frame']
                current = self._obstacles
            obstacles, warnings = apply_marker_array(msg, current, world_frame)
            with self._state_lock:
                self._obstacles = obstacles
            return warnings
        self._guarded('obstacles', work)

    def _on_robot_description(self, data: bytes) -> None:
        def work() -> list[str]:
            # The string's own bytes plus the CDR length prefix and padding.
            msg = deserialize_bounded(data, String, MAX_ROBOT_DESCRIPTION_BYTES + 16,
                                      'robot_description')
            check_robot_description(msg.data)
            with self._state_lock:
                values = dict(self._values)
            robot = self._load_robot(values, msg.data)
            with self._state_lock:
                self._robot_description = msg.data
                self._robot = robot
            self.get_logger().info(
                f'robot_description: {robot.config.name} config, {len(robot.joint_names)} '
                f'joints')
            return []
        self._guarded('robot_description', work)

    # -- outputs --------------------------------------------------------------------------

    def publish_postures(self, postures: Sequence[Posture], frame_id: str) -> Any:
        """Publish ``~/postures`` and ``~/posture_base_poses`` (best first); their stamp."""
        stamp = self.get_clock().now().to_msg()
        robot = self._robot
        names = postures[0].joint_names if postures else (robot.joint_names if robot else ())
        self._postures_pub.publish(postures_to_trajectory(postures, names, frame_id, stamp))
        self._poses_pub.publish(postures_to_pose_array(postures, frame_id, stamp))
        return stamp

    def publish_robot_description(self, robot: RobotModel, description: str | None) -> None:
        """Publish ``~/robot_description``: the URDF of the model results are for (once each)."""
        if robot is self._described:
            return
        try:
            text = description if description is not None else robot.config.urdf_path.read_text()
        except (OSError, UnicodeDecodeError) as exc:
            self.get_logger().warning(f'~/robot_description not published: {exc}')
            return
        self._described = robot
        self._description_pub.publish(String(data=text))

    def publish_markers(self, postures: Sequence[Posture], frame_id: str, robot: RobotModel,
                        status: str | None = None) -> None:
        """Publish ``~/posture_markers``: DELETEALL, then the ghosts of ``postures``."""
        with self._state_lock:
            spacing = float(self._values['marker_spacing'])
            shown = int(self._values['marker_postures'])
        self._markers_pub.publish(posture_markers(
            postures, robot, frame_id, self.get_clock().now().to_msg(), spacing=spacing,
            max_postures=shown, status=status))

    def publish_suggestions(self, postures: Sequence[Posture],
                            suggestions: Sequence[Suggestion], frame_id: str) -> Any:
        """Publish ``~/suggestions`` and ``~/suggestion_base_poses``; returns their stamp."""
        stamp = self.get_clock().now().to_msg()
        robot = self._robot
        names = postures[0].joint_names if postures else (robot.joint_names if robot else ())
        chosen = [postures[s.index] for s in suggestions]
        self._suggestions_pub.publish(
            suggestions_to_trajectory(postures, suggestions, names, frame_id, stamp))
        self._suggestion_poses_pub.publish(postures_to_pose_array(chosen, frame_id, stamp))
        return stamp

    def publish_status(self, document: dict[str, Any]) -> None:
        """Publish ``~/status``: the progress of the running request, or the last outcome."""
        self._status_pub.publish(String(data=to_json(document)))

    def _publish_summary(self, document: dict[str, Any], scene: dict[str, Any]) -> None:
        try:
            text = to_json({**document, **scene})
        except (TypeError, ValueError) as exc:
            text = to_json({'error': f'cannot encode the summary: {exc}', 'run': scene['run']})
        self._summary_pub.publish(String(data=text))

    def _publish_exploring_from(self, values: dict[str, float]) -> None:
        self._exploring_pub.publish(JointState(
            header=Header(stamp=self.get_clock().now().to_msg()), name=list(values),
            position=list(values.values())))

    def _publish_joint_state(self, publisher: Any, posture: Posture, frame_id: str) -> None:
        publisher.publish(posture_to_joint_state(posture, self.get_clock().now().to_msg(),
                                                 frame_id))

    def _withdraw(self, frame_id: str, robot: RobotModel) -> Any:
        """Publish no postures and no suggestions (they may collide with the new input)."""
        self.publish_postures([], frame_id)
        self.publish_markers([], frame_id, robot, 'unusable input: no suggestions')
        return self.publish_suggestions([], [], frame_id)

    # -- services -------------------------------------------------------------------------

    def _on_suggest(self, request: Trigger.Request,
                    response: Trigger.Response) -> Trigger.Response:
        if not self._run_lock.acquire(blocking=False):
            response.success = False
            response.message = to_json({'error': 'busy: a request is already running; call '
                                        '~/cancel to end it early'})
            return response
        try:
            if self._closing:
                ok, document = False, {'error': 'the node is shutting down'}
            else:
                cancel = threading.Event()
                self._cancel = cancel
                ok, document = self._suggest(cancel)
        except Exception as exc:  # noqa: BLE001 - answer, never leave the caller hanging
            if self._closing or not self.context.ok():
                ok, document = False, {'error': 'the node is shutting down'}
            else:
                self.get_logger().error(f'request failed:\n{traceback.format_exc()}')
                ok, document = False, {'error': f'internal error: {type(exc).__name__}: {exc}'}
        finally:
            self._cancel = None
            self.requests_served += 1
            self._run_lock.release()
        loading = self.loading_robot()
        if loading is not None:
            document['loading_robot'] = f'{loading} (this request used the previous robot)'
        response.success = ok
        try:
            response.message = to_json(document)
        except (TypeError, ValueError) as exc:
            response.success = False
            response.message = to_json({'error': f'cannot encode the summary: {exc}'})
        return response

    def _suggest(self, cancel: threading.Event) -> tuple[bool, dict[str, Any]]:
        with self._state_lock:
            values = dict(self._values)
            nominal = dict(self._nominal)
            obstacles = dict(self._obstacles)
            explore = dict(self._explore_from)
            description = self._robot_description
            robot = self._robot
            input_warnings = list(self._input_warnings)
            self._input_warnings.clear()
            received = dict(self._received)
            self._runs += 1
            run = self._runs
        frame_id = values['world_frame']
        if robot is None:
            return False, {'error': 'no robot model yet: waiting for a message on '
                           'robot_description', 'input_warnings': input_warnings}
        explore = self._usable_centre(explore, robot, input_warnings)
        options = from_parameters(values)
        spec, names = request_spec(options, nominal, obstacles, description, robot.joint_names)
        config = dataclasses.replace(run_config(options), explore_from=tuple(explore.items()))
        status: dict[str, Any] = {'state': 'running', 'run': run, 'budget_s': config.budget_s,
                                  'strategy': 'local' if config.local else config.strategy,
                                  'explore_from': bool(explore)}
        self.publish_status(dict(status, postures=0, best_cost=None, elapsed_s=0.0,
                                 left_s=config.budget_s,
                                 text=f'searching ({config.budget_s:g} s budget)'))
        scene: dict[str, Any] = {'run': run, 'frame_id': frame_id, 'robot': robot.config.name}
        try:
            problem, _ = self._search.problem(spec, config.local_solver, config.sqp)
            nominal_posture = problem.posture(problem.nominal_x)
            self._publish_joint_state(self._nominal_pub, nominal_posture, frame_id)
            self.publish_robot_description(robot, description if values[
                'use_robot_description'] else None)
            rule, around = self._selection(values, nominal_posture, problem, config)
            anytime = _AnytimePublisher(
                self, problem, frame_id, config.budget_s, status,
                lambda minima: select_minima(minima, rule, around), nominal_posture,
                dict(self._scene_of(problem, spec, nominal_posture), frame_id=frame_id,
                     explore_from=explore or None, nominal_weight=spec.settings.nominal_weight,
                     suggestion_rule={'k': rule.k}))
            result = self._search.run(spec, config, on_solve=anytime.on_solve, cancel=cancel)
        except MpmError as exc:
            # Suggestions made before this input may collide with it: withdraw them.
            stamp = self._withdraw(frame_id, robot)
            document: dict[str, Any] = {
                'error': f'unusable input: {exc}', 'run': run, 'obstacles': names,
                'explore_from': explore or None, 'input_warnings': input_warnings}
            self._publish_summary(document, dict(scene, stamp=_stamp_json(stamp)))
            self.publish_status({'state': 'idle', 'run': run, 'text': document['error']})
            return False, document
        postures = anytime.finish(result.minima, result)
        maximum = result.local_maximum
        if maximum is not None and np.all(np.isfinite(maximum.x)):
            self._publish_joint_state(self._maximum_pub, problem.posture(maximum.x), frame_id)
        suggestions = select_minima(result.minima, rule, result.neighbourhood)
        stamp = self.publish_suggestions(postures, suggestions, frame_id)
        document = run_summary(result, postures, nominal_posture, names, len(spec.nominal_joints),
                               input_warnings, config.budget_s)
        document['run'] = run
        document['inputs_received'] = received
        document['explore_from'] = dict(result.explore_from) or None
        document['suggestions'] = suggestion_summaries(postures, suggestions, nominal_posture,
                                                       minima=result.minima)
        document['explore_mode'] = config.explore_mode if explore else None
        document['nominal_weight'] = spec.settings.nominal_weight
        chosen = result.neighbourhood
        reference = chosen.cost if chosen is not None else postures[0].cost if postures else None
        document['suggestion_rule'] = {
            'k': rule.k, 'cost_factor': rule.cost_factor, 'cost_floor': round(rule.cost_floor, 3),
            'cost_limit': round(rule.cost_limit(reference), 3) if reference is not None else None,
            'neighbours_of_cost': round(chosen.cost, 3) if chosen is not None else None}
        if anytime.error is not None:
            document['warnings'].append(anytime.error)
        document['warnings'] = document['warnings'][:INPUT_WARNINGS_KEPT]
        stats = result.stats
        found = f'{len(postures)} postures' if postures else 'no feasible posture'
        outcome = (f'{found} in {stats.elapsed_s:.1f} s ({stats.local_solves} local solves, '
                   f'stopped by {result.stop_reason}); {len(suggestions)} suggestions')
        if not postures:
            document = {'error': f'no feasible posture found in {stats.elapsed_s:.2f} s '
                        f'({stats.local_solves} local solves, stopped by '
                        f'{result.stop_reason})', **document}
        self._publish_summary(document, dict(
            scene, stamp=_stamp_json(stamp), **self._scene_of(problem, spec, nominal_posture),
            suggestions=suggestion_summaries(postures, suggestions, nominal_posture,
                                             detailed=True, minima=result.minima)))
        self.publish_status({'state': 'idle', 'run': run, 'postures': len(postures),
                             'suggestions': len(suggestions), 'text': outcome})
        return bool(postures), document

    def _usable_centre(self, explore: dict[str, float], robot: RobotModel,
                       input_warnings: list[str]) -> dict[str, float]:
        """The centre without joints the robot (changed since) does not have; cleared if so."""
        known = set(robot.joint_names)
        if all(name in known for name in explore):
            return explore
        input_warnings.append('explore_from cleared: it names joints the robot model does not '
                              'have (the robot changed); sampling around the nominal')
        with self._state_lock:
            self._explore_from = {}
        self._publish_exploring_from({})
        return {}

    @staticmethod
    def _selection(values: dict[str, Any], nominal: Posture, problem: PostureProblem,
                   config: RunConfig) -> tuple[SelectionRule, Neighbourhood | None]:
        """The suggestions' rule, and the chosen posture of a run looking for its neighbours."""
        k, factor = int(values['suggestions']), float(values['suggestion_cost_factor'])
        if not config.local:
            return SelectionRule.for_nominal(nominal.cost, k=k, cost_factor=factor), None
        centre = problem.with_joints(dict(config.explore_from))
        return (SelectionRule.for_neighbours(problem.cost_resolution, k=k, cost_factor=factor),
                Neighbourhood(problem.coordinates(centre), problem.cost(centre)))

    @staticmethod
    def _scene_of(problem: PostureProblem, spec: PostureSpec,
                  nominal: Posture) -> dict[str, Any]:
        """What a display draws around the postures: nominal, soles, support polygon, obstacles."""
        return {'joint_names': list(problem.joint_names), 'nominal': nominal.to_json(),
                'soles': [{'frame': f.frame, 'sole_x': list(f.sole_x), 'sole_y': list(f.sole_y)}
                          for f in problem.robot.config.feet],
                'support_polygon': np.asarray(problem.support_hull).round(5).tolist(),
                'obstacle_shapes': [obstacle_to_json(o) for o in spec.obstacles]}

    def _on_cancel(self, request: Trigger.Request,
                   response: Trigger.Response) -> Trigger.Response:
        cancel = self._cancel
        with self._state_lock:
            loads = list(self._loads)
        stopping = []
        if cancel is not None:
            cancel.set()
            stopping.append('the running request returns what it has found')
        for load in loads:
            load.set()
        if loads:
            stopping.append('the robot load is stopped (the robot in use stays)')
        response.success = bool(stopping)
        response.message = f'cancelling: {"; ".join(stopping)}' if stopping else \
            'no request is running and no robot is loading'
        return response

    # -- shutdown -------------------------------------------------------------------------

    def close(self, timeout: float = SHUTDOWN_WAIT_S) -> None:
        """Cancel a running request and robot loads, wait briefly, stop the worker processes."""
        with self._state_lock:
            self._closing = True
            loads = list(self._loads)
        for load in loads:
            load.set()
        cancel = self._cancel
        if cancel is not None:
            cancel.set()
        acquired = self._run_lock.acquire(timeout=timeout)
        try:
            if self._owns_search:
                self._search.close()
        finally:
            if acquired:
                self._run_lock.release()


def _stamp_json(stamp: Any) -> dict[str, int]:
    return {'sec': int(stamp.sec), 'nanosec': int(stamp.nanosec)}


def main(args: list[str] | None = None) -> int:
    """Run the node until SIGINT/SIGTERM; returns the exit status.

    Args:
        args: command-line arguments for rclpy; None (the executable) uses ``sys.argv`` and
            takes over SIGINT (:func:`mpm_ros.ros.sigint.take_sigint`), which re-executes the
            process once.

    """
    stop = take_sigint(MODULE) if args is None else threading.Event()
    rclpy.init(args=args)
    node: PostureSuggester | None = None
    executor: MultiThreadedExecutor | None = None
    status = 0
    try:
        node = PostureSuggester()
        executor = MultiThreadedExecutor(num_threads=EXECUTOR_THREADS)
        executor.add_node(node)
        # Not executor.spin(): rclpy's signal handler can wake a waiting executor before it
        # shuts the context down, and spin() then waits forever (seen with a request running).
        while node.context.ok() and not stop.is_set():
            try:
                executor.spin_once(timeout_sec=SPIN_PERIOD_S)
            except Exception:
                # A signal can shut the context down inside spin_once (RCLError, ...).
                if node.context.ok():
                    raise
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (MpmError, InvalidParameterValueException) as exc:
        print(f'{NODE_NAME}: cannot start: {exc}', file=sys.stderr)
        status = 1
    finally:
        if node is not None:
            node.close()
        stop_child_server()
        if executor is not None:
            executor.shutdown(timeout_sec=SHUTDOWN_WAIT_S)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return status


if __name__ == '__main__':
    sys.exit(main())
