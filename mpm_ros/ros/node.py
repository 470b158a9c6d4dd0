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

The node is its wiring: parameters, subscriptions, services, callback groups, the state they
share under a lock, and :func:`main`. What it wires lives elsewhere: the parameters' table and
checks in :mod:`mpm_ros.ros.parameters`, message validation in :mod:`mpm_ros.ros.conversions`,
a request's run in :mod:`mpm_ros.ros.run_request` (the search itself in
:mod:`mpm_ros.core.search`, anytime results in :mod:`mpm_ros.ros.anytime`), the publishers in
:mod:`mpm_ros.ros.outputs`, robot loads in :mod:`mpm_ros.ros.robot_loads`. Subscriptions are
raw so that oversized messages are refused before rclpy turns them into Python objects. Files
named by parameters are read under the rules of :mod:`mpm_ros.core.files`; a robot changed
while the node runs (``robot_config``, ``urdf_path``, ``robot_description``) is loaded first in
a child process that ``~/cancel``, a shutdown or :data:`LOAD_TIMEOUT_S` stops, and only then in
the node.
"""

from __future__ import annotations

if __name__ == '__main__':
    # python -m mpm_ros.ros.node: SIGINT blocked and the process re-executed (take_sigint)
    # before the imports below, which the first process would otherwise pay for nothing.
    from mpm_ros.ros.sigint import reexecute_with_sigint_blocked

    reexecute_with_sigint_blocked('mpm_ros.ros.node')

from collections import deque
from collections.abc import Callable
import sys
import threading
import traceback
from typing import Any

from rcl_interfaces.msg import SetParametersResult
import rclpy
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.exceptions import InvalidParameterValueException
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSPolicyKind, QoSProfile, ReliabilityPolicy
from rclpy.qos_overriding_options import QoSOverridingOptions
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from mpm_ros.core.errors import InvalidInputError, MpmError
from mpm_ros.core.isolation import start_child_server, stop_child_server
from mpm_ros.core.obstacles import Obstacle
from mpm_ros.core.options import from_parameters, run_config
from mpm_ros.core.robot import RobotModel
from mpm_ros.core.search import Search
from mpm_ros.ros.conversions import (
    MAX_JOINT_STATE_BYTES,
    MAX_MARKER_ARRAY_BYTES,
    MAX_ROBOT_DESCRIPTION_BYTES,
    ObstacleKey,
    apply_marker_array,
    check_robot_description,
    deserialize_bounded,
    explore_from_joint_state,
    nominal_from_joint_state,
    to_json,
)
from mpm_ros.ros.outputs import RESULT_QOS, Outputs
from mpm_ros.ros.parameters import PARAMETERS, checked_values, defaults, descriptor
from mpm_ros.ros.robot_loads import LOAD_TIMEOUT_S, RobotLoads
from mpm_ros.ros.run_request import WARNINGS_KEPT, RequestInputs, run_request
from mpm_ros.ros.sigint import take_sigint

__all__ = ['EXECUTOR_THREADS', 'LOAD_TIMEOUT_S', 'NODE_NAME', 'PARAMETERS', 'PostureSuggester',
           'main']

NODE_NAME = 'posture_suggester'
MODULE = 'mpm_ros.ros.node'  # how the SIGINT set-up re-executes it: python -m MODULE
# A running request, a busy answer, the subscriptions, cancel, a parameter change and a
# robot_description, each of the last two possibly waiting for a robot load.
EXECUTOR_THREADS = 6
SHUTDOWN_WAIT_S = 0.8
SPIN_PERIOD_S = 0.1
INPUT_TOPICS = ('nominal_joint_states', 'obstacles', 'robot_description', 'explore_from')

# Volatile subscriptions match both volatile and transient-local publishers; a latched scene can
# still be received by overriding durability (qos_overrides./obstacles.subscription.durability).
JOINT_STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                             reliability=ReliabilityPolicy.RELIABLE)
# MarkerArrays are incremental (ADD here, DELETE there): a deep queue so a burst loses none.
OBSTACLE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                          reliability=ReliabilityPolicy.RELIABLE)
ROBOT_DESCRIPTION_QOS = RESULT_QOS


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
        self._loads = RobotLoads(self.get_logger().info)
        self._closing = False
        self._nominal: dict[str, float] = {}
        self._obstacles: dict[ObstacleKey, Obstacle] = {}
        self._robot_description: str | None = None
        self._robot: RobotModel | None = None
        self._explore_from: dict[str, float] = {}
        self._runs = 0
        self._input_warnings: deque[str] = deque(maxlen=WARNINGS_KEPT)
        self._values: dict[str, Any] = defaults()
        self.requests_served = 0
        self._received = dict.fromkeys(INPUT_TOPICS, 0)

        self._declaring = True
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.declare_parameters('', [(name, p.parameter_default, descriptor(p))
                                     for name, p in PARAMETERS.items()])
        self._declaring = False
        if not self._values['use_robot_description']:
            # The operator's start-up parameters: loaded here, the files' rules checked.
            self._robot = self._loads.load(self._values, isolated=False)
        # The process later robot loads fork from (it imports the engine once, now).
        start_child_server()

        workers = run_config(from_parameters(self._values)).effective_workers
        # Spawn now, so the first request does not pay for interpreter start-ups.
        self._search.warm(workers)

        self._outputs = Outputs(self, self._marker_settings)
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
        self.create_service(Trigger, '~/suggest_postures', self._on_suggest,
                            callback_group=requests)
        self.create_service(Trigger, '~/cancel', self._on_cancel, callback_group=cancels)
        robot_name = self._robot.config.name if self._robot else '(from robot_description)'
        if self._robot is not None:
            self._outputs.robot_description(self._robot, None)
        self._outputs.exploring_from({})
        self._outputs.status({'state': 'idle', 'run': 0, 'text': 'ready: no request yet'})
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
        return self._loads.loading()

    # -- parameters -----------------------------------------------------------------------

    def _on_set_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        try:
            return self._validate_parameters(parameters)
        except Exception as exc:  # noqa: BLE001 - an exception would escape into rclpy
            return SetParametersResult(successful=False,
                                       reason=f'{type(exc).__name__}: {exc}')

    def _validate_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        try:
            merged = checked_values(self._values, parameters)
        except MpmError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        robot = self._robot
        if not self._declaring:
            try:
                robot = self._loads.after_change(self._values, merged, self._robot_description,
                                                 robot)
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
            self._outputs.exploring_from(values)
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
            robot = self._loads.load(values, msg.data)
            with self._state_lock:
                self._robot_description = msg.data
                self._robot = robot
            self.get_logger().info(
                f'robot_description: {robot.config.name} config, {len(robot.joint_names)} '
                f'joints')
            return []
        self._guarded('robot_description', work)

    def _marker_settings(self) -> tuple[float, int]:
        """The ghost robots' spacing (m) and how many are drawn (their parameters, now)."""
        with self._state_lock:
            return float(self._values['marker_spacing']), int(self._values['marker_postures'])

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
        if robot is None:
            return False, {'error': 'no robot model yet: waiting for a message on '
                           'robot_description', 'input_warnings': input_warnings}
        explore = self._usable_centre(explore, robot, input_warnings)
        inputs = RequestInputs(run=run, values=values, nominal=nominal, obstacles=obstacles,
                               explore_from=explore, robot_description=description, robot=robot,
                               input_warnings=tuple(input_warnings), received=received)
        return run_request(inputs, self._search, self._outputs, cancel,
                           self.get_logger().error, self.context.ok)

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
        self._outputs.exploring_from({})
        return {}

    def _on_cancel(self, request: Trigger.Request,
                   response: Trigger.Response) -> Trigger.Response:
        cancel = self._cancel
        stopping = []
        if cancel is not None:
            cancel.set()
            stopping.append('the running request returns what it has found')
        if self._loads.cancel():
            stopping.append('the robot load is stopped (the robot in use stays)')
        response.success = bool(stopping)
        response.message = f'cancelling: {"; ".join(stopping)}' if stopping else \
            'no request is running and no robot is loading'
        return response

    # -- shutdown -------------------------------------------------------------------------

    def close(self, timeout: float = SHUTDOWN_WAIT_S) -> None:
        """Cancel a running request and robot loads, wait briefly, stop the worker processes."""
        self._closing = True
        self._loads.close()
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
