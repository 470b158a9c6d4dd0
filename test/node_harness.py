"""A client of the posture_suggester node for tests: publishers, service calls, collectors.

The client node is spun by an executor the caller owns (in a background thread), so every
helper here blocks by polling, with timeouts of at least 5 s where discovery is involved.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import threading
import time
from typing import Any

from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import SetParametersResult
import rclpy
from rclpy.context import Context
from rclpy.executors import MultiThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import Marker, MarkerArray

from mpm_ros.core.robot import default_config_path, load_robot_config
from mpm_ros.ros import clients
from mpm_ros.tools.soak import children_of

DISCOVERY_TIMEOUT_S = 15.0
# A node process started on a loaded 2-core machine: interpreter, robot model, discovery.
STARTUP_TIMEOUT_S = 30.0
LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
RELIABLE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                      reliability=ReliabilityPolicy.RELIABLE)
NOMINAL = dict(load_robot_config(default_config_path()).nominal_joints)
# Requests that need postures: a budget no machine runs out of, capped by max_postures so they
# end early (about a second here).
LONG_BUDGET_S = 10.0


def wait_until(predicate: Callable[[], bool], timeout: float, what: str) -> None:
    """Poll until ``predicate()``; fail the test with ``what`` on timeout."""
    if not clients.wait_until(predicate, timeout):
        raise AssertionError(f'timed out after {timeout} s waiting for {what}')


def wait_future(future: Future, timeout: float, what: str) -> Any:
    """Return the result of a future completed by another thread's executor."""
    wait_until(future.done, timeout, what)
    return future.result()


def served(response: Trigger.Response, doc: dict[str, Any]) -> bool:
    """The node answered the request normally: postures, or none feasible within the budget.

    For tests about input handling: whether the search finds a posture in a short budget on a
    loaded 2-core machine is the search's business, not theirs.
    """
    return bool(response.success) or str(doc.get('error', '')).startswith('no feasible posture')


class Collector:
    """Every message of a topic, with its arrival time (monotonic)."""

    def __init__(self, node: rclpy.node.Node, msg_type: type, topic: str,
                 qos: QoSProfile = LATCHED) -> None:
        self._lock = threading.Lock()
        self.items: list[tuple[float, Any]] = []
        self.subscription = node.create_subscription(msg_type, topic, self._on_msg, qos)

    def _on_msg(self, msg: Any) -> None:
        with self._lock:
            self.items.append((time.monotonic(), msg))

    def count(self) -> int:
        with self._lock:
            return len(self.items)

    def since(self, index: int) -> list[tuple[float, Any]]:
        with self._lock:
            return list(self.items[index:])

    def last(self) -> Any:
        with self._lock:
            return self.items[-1][1] if self.items else None

    def wait(self, count: int, timeout: float = DISCOVERY_TIMEOUT_S) -> Any:
        wait_until(lambda: self.count() >= count, timeout, f'{count} messages')
        return self.last()


def marker(ns: str = 'scene', id_: int = 0, type_: int = Marker.CUBE,
           action: int = Marker.ADD, scale: tuple[float, float, float] = (0.2, 0.2, 0.2),
           position: tuple[float, float, float] = (1.5, 0.0, 0.5),
           frame: str = 'world') -> Marker:
    """Build a marker; the default is a small cube well away from the robot."""
    m = Marker(ns=ns, id=id_, type=type_, action=action)
    m.header.frame_id = frame
    m.scale.x, m.scale.y, m.scale.z = scale
    m.pose.position.x, m.pose.position.y, m.pose.position.z = position
    m.pose.orientation.w = 1.0
    return m


class Client:
    """Publishers and clients of one posture_suggester node."""

    def __init__(self, context: Context, target: str = '/posture_suggester',
                 topic_prefix: str = '/', name: str = 'test_client') -> None:
        self.node = rclpy.create_node(name, context=context)
        self.target = target
        self.suggest_client = self.node.create_client(Trigger, f'{target}/suggest_postures')
        self.cancel_client = self.node.create_client(Trigger, f'{target}/cancel')
        self.joint_pub = self.node.create_publisher(
            JointState, f'{topic_prefix}nominal_joint_states', RELIABLE)
        # Transient local matches volatile and transient-local subscriptions alike.
        self.marker_pub = self.node.create_publisher(
            MarkerArray, f'{topic_prefix}obstacles', QoSProfile(
                depth=100, reliability=ReliabilityPolicy.RELIABLE,
                durability=DurabilityPolicy.TRANSIENT_LOCAL))
        self.description_pub = self.node.create_publisher(
            String, f'{topic_prefix}robot_description',
            QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL))
        self.explore_pub = self.node.create_publisher(
            JointState, f'{target}/explore_from', RELIABLE)
        self.parameters = AsyncParameterClient(self.node, target)
        self.postures = Collector(self.node, JointTrajectory, f'{target}/postures')
        self.suggestions = Collector(self.node, JointTrajectory, f'{target}/suggestions')
        self.summaries = Collector(self.node, String, f'{target}/summary')

    def destroy(self) -> None:
        self.node.destroy_node()

    def wait_ready(self, timeout: float = DISCOVERY_TIMEOUT_S) -> None:
        """Wait for both services and for the node's subscriptions to match our publishers."""
        for client in (self.suggest_client, self.cancel_client):
            assert client.wait_for_service(timeout_sec=timeout), f'{client.srv_name} missing'
        for pub in (self.joint_pub, self.marker_pub, self.explore_pub):
            wait_until(lambda p=pub: p.get_subscription_count() > 0, timeout,
                       f'a subscriber on {pub.topic_name}')
        wait_until(lambda: self.postures.subscription.get_publisher_count() > 0, timeout,
                   'the ~/postures publisher')

    def call_async(self, client_name: str = 'suggest') -> Future:
        client = self.suggest_client if client_name == 'suggest' else self.cancel_client
        return client.call_async(Trigger.Request())

    def call(self, client_name: str = 'suggest', timeout: float = 60.0) -> Trigger.Response:
        return wait_future(self.call_async(client_name), timeout, f'{client_name} response')

    def suggest(self, timeout: float = 60.0) -> tuple[Trigger.Response, dict[str, Any]]:
        """Call ~/suggest_postures; the response and its decoded JSON message."""
        response = self.call('suggest', timeout)
        return response, json.loads(response.message)

    def set_parameters(self, **values: Any) -> list[SetParametersResult]:
        params = [Parameter(k, value=v) for k, v in values.items()]
        future = self.parameters.set_parameters(params)
        return list(wait_future(future, DISCOVERY_TIMEOUT_S, 'set_parameters').results)

    def get_parameter(self, name: str) -> ParameterMsg:
        future = self.parameters.get_parameters([name])
        return wait_future(future, DISCOVERY_TIMEOUT_S, 'get_parameters').values[0]

    def publish_joints(self, names: list[str], positions: list[float]) -> None:
        self.joint_pub.publish(JointState(name=names, position=positions))

    def publish_explore_from(self, names: list[str], positions: list[float]) -> None:
        self.explore_pub.publish(JointState(name=names, position=positions))

    def summary_of_run(self, run: int, timeout: float = DISCOVERY_TIMEOUT_S) -> dict[str, Any]:
        """The ~/summary message of request ``run`` (decoded)."""
        found: list[dict[str, Any]] = []

        def arrived() -> bool:
            found[:] = [doc for doc in (json.loads(m.data) for _, m in self.summaries.since(0))
                        if doc.get('run') == run]
            return bool(found)
        wait_until(arrived, timeout, f'the summary of run {run}')
        return found[-1]

    def suggestions_of(self, summary: dict[str, Any],
                       timeout: float = DISCOVERY_TIMEOUT_S) -> JointTrajectory:
        """The ~/suggestions message published with ``summary`` (same stamp)."""
        stamp = summary['stamp']
        found: list[JointTrajectory] = []

        def arrived() -> bool:
            found[:] = [m for _, m in self.suggestions.since(0)
                        if (m.header.stamp.sec, m.header.stamp.nanosec)
                        == (stamp['sec'], stamp['nanosec'])]
            return bool(found)
        wait_until(arrived, timeout, 'the suggestions of a summary')
        return found[-1]

    def publish_markers(self, *markers: Marker) -> None:
        self.marker_pub.publish(MarkerArray(markers=list(markers)))


class Spinning:
    """A node under test and a client in one context, spun by a multi-threaded executor."""

    def __init__(self, context: Context, node: Node, client: Client, threads: int = 6) -> None:
        self.context, self.node, self.client = context, node, client
        self.executor = MultiThreadedExecutor(num_threads=threads, context=context)
        self.executor.add_node(node)
        self.executor.add_node(client.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.node.close()  # type: ignore[attr-defined]
        self.executor.shutdown(timeout_sec=5.0)
        self.node.destroy_node()
        self.client.destroy()
        rclpy.try_shutdown(context=self.context)
        self.thread.join(timeout=5.0)


class OwnExecutor:
    """Nodes spun by an executor of their own (a thread); :meth:`stop` joins it.

    For nodes a test adds beside a module's: destroyed while an executor still waits on them
    (removing them from a spinning executor is not enough, it may be building its wait set from
    them), they end that executor's thread (InvalidHandle), and with the module's executor
    every later test of the module. Stop this one, then destroy its nodes.
    """

    def __init__(self, context: Context, *nodes: Node, threads: int = 4) -> None:
        self.executor = MultiThreadedExecutor(num_threads=threads, context=context)
        for node in nodes:
            self.executor.add_node(node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def stop(self) -> None:
        self.executor.shutdown(timeout_sec=5.0)
        self.thread.join(timeout=5.0)


class RosProcess:
    """A ROS program in its own process with ``--ros-args ...``, its output kept."""

    def __init__(self, program: str | Sequence[str], namespace: str = '', *,
                 ros_args: Sequence[str] = (), env: Mapping[str, str] | None = None,
                 cwd: Path | None = None, **parameters: object) -> None:
        """Start ``program``: a module (run as ``python -m program``) or a command line.

        ``ros_args`` (e.g. ``--params-file F``) come before the ``-p`` of ``parameters``, which
        therefore win; ``env`` replaces this process's environment; ``cwd``: its directory
        (Python puts it first on the module path).
        """
        args = [sys.executable, '-m', program] if isinstance(program, str) else list(program)
        args.append('--ros-args')
        if namespace:
            args += ['-r', f'__ns:=/{namespace}']
        args += list(ros_args)
        for name, value in parameters.items():
            args += ['-p', f'{name}:={value}']
        self.process = subprocess.Popen(args, env=dict(os.environ if env is None else env),
                                        cwd=cwd, stdout=subprocess.PIPE,
                                        stderr=subprocess.STDOUT, text=True)
        self.output: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.process.stdout is not None
        for line in self.process.stdout:
            self.output.append(line)

    def log(self) -> str:
        return ''.join(self.output)

    def stop(self, timeout: float = 10.0) -> int:
        """SIGINT, then SIGKILL after ``timeout``; the exit status."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
            try:
                self.process.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        self._reader.join(timeout=5.0)
        return self.process.returncode


def alive(pid: int) -> bool:
    """The process exists and is not a zombie."""
    try:
        state = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[0]
    except OSError:
        return False
    return state != 'Z'


class NodeProcess:
    """The posture_suggester in its own process, and a client of it in this process."""

    def __init__(self, namespace: str = '', program: str | Sequence[str] = 'mpm_ros.ros.node',
                 *, ros_args: Sequence[str] = (), env: Mapping[str, str] | None = None,
                 cwd: Path | None = None, **parameters: object) -> None:
        """Start ``program`` (:class:`RosProcess`) and wait until the client reaches it."""
        # Nodes of one test session share a domain: a namespace keeps a test's node its own.
        self.node = RosProcess(program, namespace, ros_args=ros_args, env=env, cwd=cwd,
                               **parameters)
        self.process = self.node.process
        self.output = self.node.output
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        prefix = f'/{namespace}/' if namespace else '/'
        self.client = Client(self.context, target=f'{prefix}posture_suggester',
                             topic_prefix=prefix, name=f'process_client_{namespace}')
        self.executor = MultiThreadedExecutor(num_threads=3, context=self.context)
        self.executor.add_node(self.client.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()
        try:
            self.client.wait_ready(timeout=STARTUP_TIMEOUT_S)
        except AssertionError as exc:
            self.close()
            raise AssertionError('node did not start:\n' + self.node.log()) from exc

    def close(self) -> None:
        spawned = children_of(self.process.pid) if self.process.poll() is None else []
        self.node.stop()
        # Only after a failure can these outlive the node; never leave them running.
        for pid in spawned:
            if alive(pid):
                os.kill(pid, signal.SIGKILL)
        self.executor.shutdown(timeout_sec=5.0)
        self.client.destroy()
        rclpy.try_shutdown(context=self.context)
        self.thread.join(timeout=5.0)


def start_together(*configs: Mapping[str, Any]) -> list[NodeProcess]:
    """Start a :class:`NodeProcess` per keyword set at once; all are closed if one fails.

    Each start waits for its node (interpreter, robot model, discovery): started one after
    another, a test with several nodes would wait that long for each.
    """
    with ThreadPoolExecutor(len(configs)) as pool:
        futures = [pool.submit(NodeProcess, **config) for config in configs]
    started, failures = [], []
    for future in futures:
        try:
            started.append(future.result())
        except Exception as exc:  # noqa: BLE001 - re-raised below, after the others close
            failures.append(exc)
    if failures:
        for node in started:
            node.close()
        raise failures[0]
    return started
