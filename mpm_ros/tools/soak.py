"""``mpm-soak``: many short requests, a burst of clients and hostile inputs against a node.

The node runs in its own process (``python -m mpm_ros.ros.node``) on a private ROS domain (loopback
only, a free id reserved with ``domain_coordinator``) unless ``--here`` keeps the current
environment's domain (the tests do, their session domain being private already). This process
is the client and reads the node's resources from ``/proc/<pid>``: resident memory
(``VmRSS``, peak ``VmHWM``), open file descriptors, threads and child processes.

Phases:

1. ``--requests`` sequential ``~/suggest_postures`` calls with ``--budget`` s each (an obstacle
   is moved every ``--vary`` requests, so problems are rebuilt and the caches turn over);
2. ``--burst`` clients call at the same moment: one must run, the others be told "busy" at
   once, and the next call must work;
3. with ``--hostile``, the hostile inputs of the reliability issue, one after the other: the
   time until a request's answer reports the refusal, the node's peak memory, and a good
   request afterwards.

Exit status 0 when every request was answered and the node stopped cleanly.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Sequence
import contextlib
from dataclasses import asdict, dataclass, field
import json
import math
import os
from pathlib import Path
import signal
import subprocess
import sys
import threading
import time
from typing import Any

from mpm_ros.ros.clients import private_domain, wait_until

NODE_NAME = 'posture_suggester'
DISCOVERY_TIMEOUT_S = 30.0
# A request is answered within its budget plus problem building and DDS; beyond this it hangs.
ANSWER_SLACK_S = 30.0
TABLE = (0.6, 0.0, 0.4)
TRACE_EVERY = 20  # requests between RSS samples


@dataclass
class Resources:
    """What /proc says about a process."""

    rss_mb: float
    peak_rss_mb: float
    threads: int
    fds: int
    children: int


def children_of(pid: int) -> list[int]:
    """Live (non-zombie) child processes of ``pid``."""
    found = []
    for entry in Path('/proc').iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / 'stat').read_text()
        except OSError:
            continue
        state, ppid = stat.rsplit(')', 1)[1].split()[:2]
        if int(ppid) == pid and state != 'Z':
            found.append(int(entry.name))
    return found


def resources(pid: int) -> Resources:
    """Resident and peak memory, threads, open fds and children of ``pid``, from /proc."""
    fields: dict[str, str] = {}
    for line in Path(f'/proc/{pid}/status').read_text().splitlines():
        key, _, value = line.partition(':')
        fields[key] = value.strip()
    return Resources(rss_mb=int(fields['VmRSS'].split()[0]) / 1024.0,
                     peak_rss_mb=int(fields['VmHWM'].split()[0]) / 1024.0,
                     threads=int(fields['Threads']), fds=len(os.listdir(f'/proc/{pid}/fd')),
                     children=len(children_of(pid)))


@dataclass
class Hostile:
    """One hostile input: how long until an answer reported it, and the node's peak memory."""

    name: str
    refused_after_s: float | None
    evidence: str
    peak_rss_mb: float
    next_request_ok: bool


@dataclass
class Report:
    """The figures of a soak run."""

    requests: int
    budget_s: float
    workers: int
    answered: int = 0
    succeeded: int = 0
    errors: dict[str, int] = field(default_factory=dict)
    latencies_s: list[float] = field(default_factory=list)
    rss_trace_mb: list[float] = field(default_factory=list)
    start: Resources | None = None
    warm: Resources | None = None
    end: Resources | None = None
    burst_clients: int = 0
    burst_ran: int = 0
    burst_busy: int = 0
    burst_unanswered: int = 0
    burst_busy_worst_s: float | None = None
    burst_next_ok: bool | None = None
    hostile: list[Hostile] = field(default_factory=list)
    before_hostile: Resources | None = None
    shutdown_s: float | None = None
    exit_status: int | None = None
    children_left: int | None = None

    @property
    def worst_latency_s(self) -> float | None:
        """The slowest sequential request, s."""
        return max(self.latencies_s) if self.latencies_s else None

    def ok(self) -> bool:
        """Every request answered, the burst behaved, the node exited cleanly."""
        return (self.answered == self.requests and self.burst_unanswered == 0
                and self.burst_next_ok is not False and self.exit_status == 0
                and not self.children_left
                and all(h.refused_after_s is not None and h.next_request_ok
                        for h in self.hostile))

    def as_dict(self) -> dict[str, Any]:
        """Everything, for ``--json``."""
        out = asdict(self)
        out['worst_latency_s'] = self.worst_latency_s
        out['ok'] = self.ok()
        del out['latencies_s']
        if self.latencies_s:
            ordered = sorted(self.latencies_s)
            out['median_latency_s'] = ordered[len(ordered) // 2]
        return out

    def lines(self) -> list[str]:
        """The human-readable summary."""
        out = [f'{self.answered}/{self.requests} requests answered ({self.succeeded} with '
               f'postures; errors {self.errors or "none"}), budget {self.budget_s} s, '
               f'{self.workers} worker(s)']
        if self.latencies_s:
            ordered = sorted(self.latencies_s)
            out.append(f'latency: median {ordered[len(ordered) // 2]:.3f} s, worst '
                       f'{ordered[-1]:.3f} s')
        for label, sample in (('at start', self.start), ('after 1st request', self.warm),
                              ('at end', self.end)):
            if sample is not None:
                out.append(f'node {label:>17}: RSS {sample.rss_mb:7.1f} MB (peak '
                           f'{sample.peak_rss_mb:.1f}), {sample.threads} threads, '
                           f'{sample.fds} fds, {sample.children} child processes')
        if self.rss_trace_mb:
            out.append(f'RSS every {TRACE_EVERY} requests (MB): '
                       f'{" ".join(f"{v:.0f}" for v in self.rss_trace_mb)}')
        if self.start and self.end:
            out.append(f'growth over the run: RSS {self.end.rss_mb - self.start.rss_mb:+.1f} '
                       f'MB, threads {self.end.threads - self.start.threads:+d}, fds '
                       f'{self.end.fds - self.start.fds:+d}')
        if self.burst_clients:
            worst = f'{self.burst_busy_worst_s:.3f}' if self.burst_busy_worst_s is not None \
                else '-'
            out.append(f'burst of {self.burst_clients} clients: {self.burst_ran} ran, '
                       f'{self.burst_busy} busy (worst busy answer {worst} s), '
                       f'{self.burst_unanswered} unanswered; next call '
                       f'{"ok" if self.burst_next_ok else "FAILED"}')
        if self.before_hostile is not None:
            out.append(f'before the hostile inputs: RSS {self.before_hostile.rss_mb:.1f} MB '
                       f'(peak {self.before_hostile.peak_rss_mb:.1f})')
        for h in self.hostile:
            took = f'{h.refused_after_s:.2f} s' if h.refused_after_s is not None else 'NEVER'
            out.append(f'hostile {h.name}: refused within {took} (peak RSS '
                       f'{h.peak_rss_mb:.0f} MB), next request '
                       f'{"ok" if h.next_request_ok else "FAILED"}: {h.evidence[:100]}')
        if self.shutdown_s is not None:
            out.append(f'SIGINT: node exited in {self.shutdown_s:.2f} s with status '
                       f'{self.exit_status}, {self.children_left} child processes left')
        return out


class Soak:
    """A node process and the client side of every phase."""

    def __init__(self, namespace: str, parameters: dict[str, object]) -> None:
        """Start the node and a client; raises RuntimeError when the node does not appear."""
        import rclpy
        from rclpy.executors import MultiThreadedExecutor
        from rclpy.parameter_client import AsyncParameterClient
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState
        from std_msgs.msg import String
        from std_srvs.srv import Trigger
        from visualization_msgs.msg import MarkerArray

        args = [sys.executable, '-m', 'mpm_ros.ros.node', '--ros-args',
                '-r', f'__ns:=/{namespace}']
        for name, value in parameters.items():
            args += ['-p', f'{name}:={value}']
        self.process = subprocess.Popen(args, env=dict(os.environ), stdout=subprocess.DEVNULL,
                                        stderr=subprocess.DEVNULL)
        self.pid = self.process.pid  # the node re-executes itself once: same pid
        self.target = f'/{namespace}/{NODE_NAME}'
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node('mpm_soak', context=self.context)
        self.trigger = Trigger
        self.suggest_client = self.node.create_client(Trigger, f'{self.target}/suggest_postures')
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.joint_pub = self.node.create_publisher(
            JointState, f'/{namespace}/nominal_joint_states', 10)
        self.marker_pub = self.node.create_publisher(MarkerArray, f'/{namespace}/obstacles',
                                                     latched)
        self.description_pub = self.node.create_publisher(
            String, f'/{namespace}/robot_description', latched)
        self.parameters = AsyncParameterClient(self.node, self.target)
        self.executor = MultiThreadedExecutor(num_threads=4, context=self.context)
        self.executor.add_node(self.node)
        self.spinner = threading.Thread(target=self.executor.spin, daemon=True)
        self.spinner.start()
        if not (self.suggest_client.wait_for_service(timeout_sec=DISCOVERY_TIMEOUT_S)
                and wait_until(lambda: self.marker_pub.get_subscription_count() > 0
                               and self.joint_pub.get_subscription_count() > 0,
                               DISCOVERY_TIMEOUT_S)):
            self.close()
            raise RuntimeError(f'{self.target} did not appear within {DISCOVERY_TIMEOUT_S} s')

    def call(self, client: Any = None,
             timeout: float = ANSWER_SLACK_S) -> tuple[float, dict[str, Any] | None]:
        """Call ~/suggest_postures; the latency and the JSON (None when unanswered)."""
        client = client or self.suggest_client
        started = time.monotonic()
        future = client.call_async(self.trigger.Request())
        if not wait_until(future.done, timeout):
            client.remove_pending_request(future)
            return time.monotonic() - started, None
        latency = time.monotonic() - started
        response = future.result()
        doc = json.loads(response.message) if response.message.startswith('{') else \
            {'error': response.message}
        doc['_success'] = bool(response.success)
        return latency, doc

    def publish_table(self, y: float = 0.0) -> None:
        """The obstacle of the sequential phase: a table in front of the robot."""
        from visualization_msgs.msg import Marker, MarkerArray
        table = Marker(ns='soak', id=0, type=Marker.CUBE, action=Marker.ADD)
        table.header.frame_id = 'world'
        table.pose.position.x, table.pose.position.y, table.pose.position.z = (
            TABLE[0], TABLE[1] + y, TABLE[2])
        table.pose.orientation.w = 1.0
        table.scale.x, table.scale.y, table.scale.z = 0.3, 0.8, 0.05
        self.marker_pub.publish(MarkerArray(markers=[table]))

    def set_parameters(self, **values: object) -> list[Any]:
        """Set parameters of the node; the results."""
        from rclpy.parameter import Parameter
        future = self.parameters.set_parameters([Parameter(k, value=v)
                                                 for k, v in values.items()])
        if not wait_until(future.done, DISCOVERY_TIMEOUT_S):
            return []
        return list(future.result().results)

    def sequential(self, report: Report, vary: int) -> None:
        """Phase 1: ``report.requests`` calls one after the other."""
        report.start = resources(self.pid)
        self.publish_table()
        for i in range(report.requests):
            if vary and i and i % vary == 0:
                self.publish_table(y=0.01 * (i // vary % 5))
            latency, doc = self.call(timeout=report.budget_s + ANSWER_SLACK_S)
            if doc is None:
                continue
            report.answered += 1
            report.latencies_s.append(latency)
            if doc['_success']:
                report.succeeded += 1
            else:
                # 'no feasible posture', 'unusable input: the', 'busy: a request', ...
                kind = ' '.join(str(doc.get('error', '?')).split()[:3])
                report.errors[kind] = report.errors.get(kind, 0) + 1
            if i == 0:
                report.warm = resources(self.pid)
            if i % TRACE_EVERY == TRACE_EVERY - 1:
                report.rss_trace_mb.append(round(resources(self.pid).rss_mb, 1))
        report.end = resources(self.pid)

    def burst(self, report: Report, clients: int) -> None:
        """Phase 2: ``clients`` client nodes call at the same moment."""
        import rclpy
        nodes = [rclpy.create_node(f'mpm_soak_burst_{i}', context=self.context)
                 for i in range(clients)]
        try:
            callers = [n.create_client(self.trigger, f'{self.target}/suggest_postures')
                       for n in nodes]
            for n in nodes:
                self.executor.add_node(n)
            for caller in callers:
                caller.wait_for_service(timeout_sec=DISCOVERY_TIMEOUT_S)
            barrier = threading.Barrier(clients)
            answers: list[tuple[float, dict[str, Any] | None]] = [(0.0, None)] * clients

            def one(i: int) -> None:
                barrier.wait()
                answers[i] = self.call(callers[i], timeout=report.budget_s + ANSWER_SLACK_S)

            threads = [threading.Thread(target=one, args=(i,)) for i in range(clients)]
            for t in threads:
                t.start()
            for t in threads:
                t.join()
            report.burst_clients = clients
            busy = [lat for lat, doc in answers
                    if doc is not None and str(doc.get('error', '')).startswith('busy')]
            report.burst_busy = len(busy)
            report.burst_busy_worst_s = max(busy) if busy else None
            report.burst_unanswered = sum(1 for _, doc in answers if doc is None)
            report.burst_ran = clients - report.burst_busy - report.burst_unanswered
            _, doc = self.call(timeout=report.budget_s + ANSWER_SLACK_S)
            report.burst_next_ok = doc is not None and doc['_success']
        finally:
            for n in nodes:
                self.executor.remove_node(n)
                n.destroy_node()

    def hostile(self, report: Report) -> None:
        """Phase 3: each hostile input, then a good request."""
        from sensor_msgs.msg import JointState
        from std_msgs.msg import String
        from visualization_msgs.msg import Marker, MarkerArray

        from mpm_ros.core.robot import default_config_path
        urdf = (default_config_path().parent / 'warec1.urdf').read_text()
        report.before_hostile = resources(self.pid)
        self.description_pub.publish(String(data=urdf))

        def served() -> bool:
            # Answered, and not about the input: postures, or none feasible in the budget.
            doc = self.call()[1]
            return doc is not None and (doc['_success'] or str(doc.get('error', '')).startswith(
                'no feasible posture'))

        def refusal(name: str, topic: str | None, needle: str, send: Callable[[], Any]) -> None:
            before = self.call()[1] or {}
            count = before.get('inputs_received', {}).get(topic, 0) if topic else 0
            started = time.monotonic()  # the message is built: time the node, not us
            sent = send()
            refused_after: float | None = None
            evidence = ''
            if topic is None:  # a parameter: the answer of set_parameters is the refusal
                reasons = [r.reason for r in sent if not r.successful]
                if reasons and needle in reasons[0]:
                    refused_after, evidence = time.monotonic() - started, reasons[0]
            else:
                end = started + ANSWER_SLACK_S
                while time.monotonic() < end:
                    _, doc = self.call()
                    if doc is None:
                        continue
                    text = ' '.join([str(doc.get('error', ''))] + doc.get('input_warnings', []))
                    if needle in text and (topic == 'request' or
                                           doc.get('inputs_received', {}).get(topic, 0) > count):
                        refused_after = time.monotonic() - started
                        evidence = next(w for w in [str(doc.get('error', ''))]
                                        + doc.get('input_warnings', []) if needle in w)
                        break
            peak = resources(self.pid).peak_rss_mb
            if topic == 'request':
                self.marker_pub.publish(MarkerArray(markers=[Marker(
                    ns='swallow', action=Marker.DELETEALL)]))
            ok = wait_until(served, 10.0)
            report.hostile.append(Hostile(name=name, refused_after_s=refused_after,
                                          evidence=evidence, peak_rss_mb=peak,
                                          next_request_ok=ok))

        def publish_description(text: str) -> Callable[[], None]:
            msg = String(data=text)
            return lambda: self.description_pub.publish(msg)

        wait_until(served, DISCOVERY_TIMEOUT_S)
        mesh = urdf.replace('<link name="torso">', '<link name="torso"><visual><geometry>'
                            '<mesh filename="/etc/passwd"/></geometry></visual>', 1)
        million = [f'j{i}' for i in range(1_000_000)]
        joints = JointState(name=million, position=[0.0] * len(million))
        flood = MarkerArray(markers=[Marker(ns='flood', id=i, type=Marker.CUBE)
                                     for i in range(100_000)])
        swallow = Marker(ns='swallow', id=0, type=Marker.CUBE, action=Marker.ADD)
        swallow.header.frame_id = 'world'
        swallow.pose.position.z = 1.0
        swallow.pose.orientation.w = 1.0
        swallow.scale.x = swallow.scale.y = swallow.scale.z = 4.0
        cases: list[tuple[str, str | None, str, Callable[[], Any]]] = [
            ('robot_description of 50 MB', 'robot_description', 'larger than',
             publish_description('<robot name="big">' + ' ' * (50 * 1024 * 1024)
                                 + '</robot>')),
            ('malformed XML', 'robot_description', 'not well-formed',
             publish_description('<robot name="broken"><link name="a">')),
            ('mesh outside the package', 'robot_description', 'absolute path',
             publish_description(mesh)),
            ('JointState of 1M names', 'nominal_joint_states', 'larger than',
             lambda: self.joint_pub.publish(joints)),
            ('MarkerArray of 100k markers', 'obstacles', 'larger than',
             lambda: self.marker_pub.publish(flood)),
            ('obstacle swallowing the robot', 'request', 'in collision',
             lambda: self.marker_pub.publish(MarkerArray(markers=[swallow]))),
            ('time_budget inf', None, 'out of range',
             lambda: self.set_parameters(time_budget=math.inf)),
            ('time_budget NaN', None, 'out of range',
             lambda: self.set_parameters(time_budget=math.nan)),
        ]
        for name, topic, needle, send in cases:
            refusal(name, topic, needle, send)

    def close(self, report: Report | None = None) -> None:
        """SIGINT the node (timing its exit), stop the client."""
        spawned = children_of(self.pid) if self.process.poll() is None else []
        if self.process.poll() is None:
            started = time.monotonic()
            self.process.send_signal(signal.SIGINT)
            try:
                status = self.process.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                self.process.kill()
                status = self.process.wait()
            if report is not None:
                report.shutdown_s = time.monotonic() - started
                report.exit_status = status
        time.sleep(0.5)
        left = [p for p in spawned if Path(f'/proc/{p}').exists() and 'Z' not in
                Path(f'/proc/{p}/stat').read_text().rsplit(')', 1)[1].split()[:1]]
        if report is not None:
            report.children_left = len(left)
        for pid in left:
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGKILL)
        import rclpy
        self.executor.shutdown(timeout_sec=5.0)
        # A spinning thread left at interpreter exit aborts the process (std::terminate).
        self.spinner.join(timeout=5.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def soak(requests: int = 200, budget: float = 0.1, workers: int = 1, burst: int = 8,
         hostile: bool = False, vary: int = 10, namespace: str = 'soak') -> Report:
    """Run the phases against a fresh node in the current ROS environment; the report."""
    report = Report(requests=requests, budget_s=budget, workers=workers)
    parameters: dict[str, object] = {'time_budget': budget, 'workers': workers}
    if hostile:
        parameters['use_robot_description'] = 'true'
    runner = Soak(namespace, parameters)
    try:
        if hostile:
            runner.hostile(report)
        runner.sequential(report, vary)
        if burst > 1:
            # Long enough for every busy answer to arrive while the one request runs.
            if runner.set_parameters(time_budget=max(budget, 2.0)):
                runner.burst(report, burst)
            runner.set_parameters(time_budget=budget)
    finally:
        runner.close(report)
    return report


def build_parser() -> argparse.ArgumentParser:
    """Command-line options."""
    parser = argparse.ArgumentParser(prog='mpm-soak', description=__doc__.split('\n')[0])
    parser.add_argument('--requests', type=int, default=200, help='sequential requests')
    parser.add_argument('--budget', type=float, default=0.1, help='time_budget, s')
    parser.add_argument('--workers', type=int, default=1, help='workers of the node')
    parser.add_argument('--burst', type=int, default=8,
                        help='clients calling at once (0: no burst)')
    parser.add_argument('--vary', type=int, default=10,
                        help='move the obstacle every this many requests (0: never)')
    parser.add_argument('--hostile', action='store_true', help='send the hostile inputs first')
    parser.add_argument('--here', action='store_true',
                        help="use the environment's ROS domain instead of reserving one")
    parser.add_argument('--json', action='store_true', help='print the report as JSON')
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``mpm-soak``."""
    args = build_parser().parse_args(argv)
    with contextlib.nullcontext() if args.here else private_domain(required=True):
        report = soak(args.requests, args.budget, args.workers, args.burst, args.hostile,
                      args.vary)
    if args.json:
        print(json.dumps(report.as_dict(), indent=1))
    else:
        print('\n'.join(report.lines()))
    return 0 if report.ok() else 1


if __name__ == '__main__':
    sys.exit(main())
