"""The node in its own process (``python -m mpm_ros.ros.node``), talking to the test over DDS."""

from __future__ import annotations

import json
import os
from pathlib import Path
import signal
import subprocess
import threading
import time

from hostile_files import CASES, hostile_files, slow_urdf
from node_harness import (
    LONG_BUDGET_S,
    Collector,
    NodeProcess,
    OwnExecutor,
    alive,
    marker,
    served,
    start_together,
    wait_until,
)
import pytest
import rclpy
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory
from visualization_msgs.msg import Marker, MarkerArray

from mpm_ros.core.search import RunConfig
from mpm_ros.tools.soak import children_of, resources

# The module node's: a request ends at its first posture or after 1.5 s. Tests that need the
# budget to end a run lift the cap (max_postures 0) and put both back.
BUDGET_S = 1.5
MAX_POSTURES = 1


@pytest.fixture(scope='module')
def node_process():
    node = NodeProcess('proc', workers=2, time_budget=BUDGET_S, max_postures=MAX_POSTURES,
                       seed=5)
    yield node
    node.close()


def test_request_across_processes_with_two_workers(node_process):
    client = node_process.client
    results = client.set_parameters(time_budget=LONG_BUDGET_S, max_postures=2)
    assert all(r.successful for r in results)
    try:
        client.publish_markers(marker('table', 4, position=(0.6, 0.0, 0.4),
                                      scale=(0.3, 0.8, 0.05)))
        # The obstacle and the request travel on different entities: ask until the node has it.
        for _ in range(20):
            response, doc = client.suggest()
            if doc.get('obstacles') == ['table/4']:
                break
            time.sleep(0.2)
        assert response.success, doc
        assert doc['obstacles'] == ['table/4'] and doc['workers'] == 2
        assert doc['worker_failures'] == 0 and doc['postures'] >= 1
        late = Collector(client.node, JointTrajectory, f'{client.target}/postures')
        message = late.wait(1, timeout=15.0)
        assert len(message.points) == doc['postures']
        assert len(message.points[0].positions) == 28
    finally:
        results = client.set_parameters(time_budget=BUDGET_S, max_postures=MAX_POSTURES)
        assert all(r.successful for r in results)


def test_absurd_messages_are_refused_unread_and_the_node_keeps_serving(node_process):
    client = node_process.client
    topics = ('nominal_joint_states', 'obstacles')
    response, doc = client.suggest()
    # Other tests of this module's node publish too: count from here.
    before = {t: doc['inputs_received'][t] for t in topics}
    client.publish_joints([f'j{i}' for i in range(1_000_000)], [0.0] * 1_000_000)
    # 2.2 MiB, twice the cap and ten times the marker count cap (100 000 markers would only
    # cost this process 6 s of CPU to build and serialize).
    client.publish_markers(*[Marker(ns='flood', id=i, type=Marker.CUBE)
                             for i in range(10_000)])
    warnings: list[str] = []
    for _ in range(30):
        response, doc = client.suggest()
        assert served(response, doc), doc
        warnings += doc['input_warnings']
        if all(doc['inputs_received'][t] > before[t] for t in topics):
            break
    refused = [w for w in warnings if ' MiB ignored: larger than the ' in w]
    assert [w.split()[0] for w in sorted(refused)] == ['JointState', 'MarkerArray'], warnings
    assert not any(name.startswith('flood/') for name in doc['obstacles'])


def test_parameter_refusal_across_processes(node_process):
    [result] = node_process.client.set_parameters(time_budget=-3.0)
    assert not result.successful and 'out of range' in result.reason
    [result] = node_process.client.set_parameters(strategy='random')
    assert not result.successful and "unknown strategy 'random'" in result.reason


def test_latched_obstacles_with_a_durability_override():
    # A scene published (transient local) before the node starts reaches it only when its
    # subscription is overridden to transient local too.
    context = rclpy.Context()
    rclpy.init(context=context)
    scene = rclpy.create_node('latched_scene', context=context)
    try:
        publisher = scene.create_publisher(MarkerArray, '/latched/obstacles', QoSProfile(
            depth=1, reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL))
        publisher.publish(MarkerArray(markers=[marker('latched', 1)]))
        node = NodeProcess('latched', **{
            'time_budget': 0.5,
            'qos_overrides./latched/obstacles.subscription.durability': 'transient_local'})
        try:
            doc: dict[str, object] = {}
            for _ in range(20):
                response, doc = node.client.suggest()
                if doc.get('obstacles'):
                    break
                time.sleep(0.25)
            assert doc['obstacles'] == ['latched/1'], doc
        finally:
            node.close()
    finally:
        scene.destroy_node()
        rclpy.try_shutdown(context=context)


def test_a_signal_during_a_request_ends_the_node_and_its_workers():
    # SIGINT to one node, SIGTERM to another: both started, asked and signalled at once.
    signums = (signal.SIGINT, signal.SIGTERM)
    nodes = start_together(*[dict(namespace=f'signal{signum}', workers=2, time_budget=60.0)
                             for signum in signums])
    try:
        for node in nodes:
            wait_until(lambda node=node: len(children_of(node.process.pid)) >= 2, 10.0,
                       'a worker process and the resource tracker')
        workers = [children_of(node.process.pid) for node in nodes]
        before = [node.client.postures.count() for node in nodes]
        for node in nodes:
            node.client.call_async('suggest')
        for node, count in zip(nodes, before):
            wait_until(lambda node=node, count=count: node.client.postures.count() > count, 30.0,
                       f'the request of {node.client.target} to find a first posture')
        started = time.monotonic()
        for node, signum in zip(nodes, signums):
            node.process.send_signal(signum)
        for node, signum, spawned in zip(nodes, signums, workers):
            name = signal.Signals(signum).name
            try:
                status = node.process.wait(timeout=20.0)
            except subprocess.TimeoutExpired:
                raise AssertionError(f'no exit after {name}:\n' + ''.join(node.output)) from None
            took = time.monotonic() - started
            assert status == 0, f'{name}: ' + ''.join(node.output)
            wait_until(lambda spawned=spawned: not any(alive(w) for w in spawned), 10.0,
                       f'the worker processes to exit after {name}')
            print(f'{name}: node exited {took:.2f} s after the signal')
    finally:
        for node in nodes:
            node.close()


def worker_processes(pid: int) -> list[int]:
    """The node's live worker processes (its other child is multiprocessing's tracker)."""
    found = []
    for child in children_of(pid):
        try:
            command = Path(f'/proc/{child}/cmdline').read_bytes()
        except OSError:
            continue
        if b'multiprocessing.spawn' in command:
            found.append(child)
    return found


def test_a_worker_killed_mid_request_costs_only_its_share(node_process):
    client = node_process.client
    pid = node_process.process.pid
    # No posture cap: the run lasts its whole budget, so the kill lands inside it.
    budget = 8.0
    assert all(r.successful for r in client.set_parameters(time_budget=budget, max_postures=0))
    try:
        wait_until(lambda: len(worker_processes(pid)) == 1, 20.0, 'the worker process')
        [victim] = worker_processes(pid)
        before = client.postures.count()
        started = time.monotonic()
        future = client.call_async('suggest')
        # The maximization takes up to half the budget; the worker solves after it.
        # A posture, not merely a message: the final one of a run that found none is empty.
        wait_until(lambda: client.postures.count() > before
                   and len(client.postures.last().points) > 0, 20.0, 'a first posture')
        time.sleep(max(0.0, started + 0.5 * budget - time.monotonic()))
        assert not future.done(), 'the run ended before the worker was killed: nothing tested'
        os.kill(victim, signal.SIGKILL)
        wait_until(future.done, budget + 20.0, 'the answer after the worker was killed')
        took = time.monotonic() - started
        doc = json.loads(future.result().message)
        assert future.result().success, doc
        assert doc['worker_failures'] == 1 and doc['postures'] >= 1, doc
        # The dead worker does not hold the run past its deadline (and the grace for solves in
        # flight): generous slack for problem building and DDS on a shared machine.
        assert took < budget + RunConfig(budget_s=budget).grace_s + 2.0, took
        assert client.set_parameters(max_postures=2)[0].successful  # postures, soon
        response, doc = client.suggest()
        assert response.success and doc['worker_failures'] == 0 and doc['workers'] == 2, doc
        workers = worker_processes(pid)
        assert len(workers) == 1 and workers != [victim], 'the pool is full again'
        print(f'request with a killed worker answered in {took:.2f} s (budget {budget} s)')
    finally:
        results = client.set_parameters(time_budget=BUDGET_S, max_postures=MAX_POSTURES)
        assert all(r.successful for r in results)


def test_many_clients_at_once_one_runs_the_others_are_busy(node_process):
    count = 8
    context = node_process.context
    nodes = [rclpy.create_node(f'crowd_{i}', context=context) for i in range(count)]
    # Long enough that every busy answer is back before the one request ends, even under load
    # (no posture cap: the budget ends it).
    assert all(r.successful for r in node_process.client.set_parameters(time_budget=3.0,
                                                                         max_postures=0))
    crowd: OwnExecutor | None = None
    try:
        callers = [n.create_client(Trigger, '/proc/posture_suggester/suggest_postures')
                   for n in nodes]
        crowd = OwnExecutor(context, *nodes)  # stopped before the nodes go
        for caller in callers:
            assert caller.wait_for_service(timeout_sec=15.0)
        barrier = threading.Barrier(count)
        answers: list[tuple[float, Trigger.Response | None]] = [(0.0, None)] * count

        def call(i: int) -> None:
            barrier.wait()
            started = time.monotonic()
            future = callers[i].call_async(Trigger.Request())
            wait_until(future.done, 30.0, f'the answer to client {i}')
            answers[i] = (time.monotonic() - started, future.result())

        threads = [threading.Thread(target=call, args=(i,)) for i in range(count)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(timeout=60.0)
        assert not any(t.is_alive() for t in threads), 'a caller never got an answer'
        ran = [(t, r) for t, r in answers if r is not None and not r.message.startswith(
            '{"error":"busy')]
        busy = [(t, r) for t, r in answers if r is not None and r.message.startswith(
            '{"error":"busy')]
        assert len(ran) == 1 and len(busy) == count - 1, [r.message[:80] for _, r in answers]
        # Served: its postures, or none feasible in the budget (not this test's business).
        assert served(ran[0][1], json.loads(ran[0][1].message)), ran[0][1].message
        # "Immediate": every busy answer came back before the one request ended.
        assert max(t for t, _ in busy) < ran[0][0], (busy, ran)
        response, doc = node_process.client.suggest()
        assert served(response, doc), doc
    finally:
        if crowd is not None:
            crowd.stop()
        for n in nodes:
            n.destroy_node()
        assert all(r.successful for r in node_process.client.set_parameters(
            time_budget=BUDGET_S, max_postures=MAX_POSTURES))


def descendants(pid: int) -> list[int]:
    """Every live process below ``pid``."""
    found = children_of(pid)
    for child in list(found):
        found += descendants(child)
    return found


def test_hostile_files_cost_no_memory_and_sigterm_ends_a_robot_load(tmp_path):
    files = hostile_files(tmp_path)
    node = NodeProcess('files', workers=1, time_budget=0.5)
    try:
        client, pid = node.client, node.process.pid
        assert served(*client.suggest())
        before = resources(pid)
        rows = []
        for name, key, reason in CASES:
            started = time.monotonic()
            [result] = client.set_parameters(**{name: files[key]})
            took = time.monotonic() - started
            assert not result.successful and reason in result.reason, result.reason
            rows.append(f'{name}:={key}: refused in {took * 1000:.0f} ms, node peak RSS '
                        f'{resources(pid).peak_rss_mb:.1f} MB: {result.reason}')
        after = resources(pid)
        assert served(*client.suggest())
        print(f'\nbefore: RSS {before.rss_mb:.1f} MB, peak {before.peak_rss_mb:.1f} MB')
        print('\n'.join(rows))
        print(f'after: RSS {after.rss_mb:.1f} MB, peak {after.peak_rss_mb:.1f} MB')
        # Reading /dev/zero used to take 16 GB in 15 s.
        assert after.peak_rss_mb - before.peak_rss_mb < 50.0

        # A load pinocchio would take minutes over, in its child process: SIGTERM ends it.
        slow = slow_urdf(tmp_path / 'slow.urdf')
        future = client.parameters.set_parameters([Parameter('urdf_path', value=str(slow))])
        wait_until(lambda: any(children_of(c) for c in children_of(pid)), 20.0,
                   'the child process of the robot load')
        spawned = descendants(pid)
        started = time.monotonic()
        node.process.send_signal(signal.SIGTERM)
        try:
            status = node.process.wait(timeout=20.0)
        except subprocess.TimeoutExpired:
            raise AssertionError('no exit after SIGTERM:\n' + node.node.log()) from None
        took = time.monotonic() - started
        assert status == 0, node.node.log()
        wait_until(lambda: not any(alive(p) for p in spawned), 10.0,
                   'the load, the fork server and the tracker to exit')
        assert not future.done() or not future.result().results[0].successful
        print(f'SIGTERM during a robot load: node exited {took:.2f} s after the signal, '
              f'{len(spawned)} processes below it gone')
        assert took < 5.0, took  # the load itself would take minutes
    finally:
        node.close()
