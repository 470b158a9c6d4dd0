"""``mpm-demo``: start the node, send it a nominal posture and an obstacle, print its suggestions.

This is also the reference for calling the node from any rclpy program:

1. publish a ``sensor_msgs/JointState`` on ``nominal_joint_states`` (joints matched by name;
   the joints you leave out keep their last value) and a ``visualization_msgs/MarkerArray`` on
   ``obstacles`` (RViz semantics, world frame);
2. call ``/posture_suggester/suggest_postures`` (``std_srvs/Trigger``); ``message`` is a JSON
   summary (``success`` false with ``error`` when nothing feasible was found or the input is
   unusable);
3. read ``/posture_suggester/postures`` (``trajectory_msgs/JointTrajectory``, transient local:
   one point per suggestion, best first, ``effort`` = static torques).

By default the node runs in a subprocess on a private ROS domain (loopback only), so the demo
never talks to other ROS 2 programs on the machine; ``--attach`` uses a node already running in
the current environment instead. ``--operator`` also starts the operator page (``mpm-operator``
in a subprocess), prints its URL and keeps both running until Ctrl-C; ``--screenshot OUT``
saves a picture of that page (headless chromium) and stops instead.
"""

from __future__ import annotations

import argparse
from collections.abc import Iterator, Sequence
import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from typing import Any

from mpm_ros.ros.clients import private_domain, wait_until

DEMO_NOMINAL = {'fl_hip_pitch': 0.5, 'fr_hip_pitch': 0.5}  # arms swung back, off the shelf
# A shelf in front of the robot at arm height: marker demo/0, a box (metres).
OBSTACLE_POSITION = (0.45, 0.0, 0.8)
OBSTACLE_SCALE = (0.3, 0.8, 0.1)
NODE = '/posture_suggester'
OPERATOR = '/posture_operator'
DISCOVERY_TIMEOUT_S = 30.0
SCREENSHOT_SIZE = (1200, 720)
CHROMIUM_ARGS = ['--no-sandbox', '--use-gl=swiftshader', '--enable-unsafe-swiftshader',
                 '--disable-background-networking', '--disable-component-update',
                 '--no-first-run', '--disable-dev-shm-usage']


def build_parser() -> argparse.ArgumentParser:
    """Command-line options."""
    parser = argparse.ArgumentParser(prog='mpm-demo', description=__doc__.split('\n')[0])
    parser.add_argument('--budget', type=float, default=2.0, help='time_budget of the node, s')
    parser.add_argument('--workers', type=int, default=1, help='workers of the node')
    parser.add_argument('--top', type=int, default=8, help='suggestions printed')
    parser.add_argument('--attach', action='store_true',
                        help='use a running node instead of starting one (its own parameters)')
    parser.add_argument('--png', metavar='OUT', default=None,
                        help='save a gallery picture of what the node sent (nominal, local '
                             'maximum, suggestions) to this PNG')
    parser.add_argument('--operator', action='store_true',
                        help='also start the operator page, print its URL and keep the node '
                             'and the page running until Ctrl-C')
    parser.add_argument('--port', type=int, default=8080,
                        help='port of the operator page (the next free one when taken)')
    parser.add_argument('--screenshot', metavar='OUT', default=None,
                        help='with the operator page: save a PNG of it (headless chromium) and '
                             'stop instead of serving')
    return parser


@contextlib.contextmanager
def node_process(budget: float, workers: int) -> Iterator[subprocess.Popen[bytes]]:
    """``python -m mpm_ros.ros.node`` with the demo's parameters; stopped with SIGINT on exit."""
    with _ros_process('mpm_ros.ros.node', f'time_budget:={budget}', f'workers:={workers}',
                      'seed:=1') as process:
        yield process


@contextlib.contextmanager
def operator_process(port: int | None) -> Iterator[subprocess.Popen[bytes] | None]:
    """``python -m mpm_ros.ros.operator`` on ``port`` (None: no page); SIGINT on exit."""
    if port is None:
        yield None
        return
    with _ros_process('mpm_ros.ros.operator', f'port:={port}') as process:
        yield process


@contextlib.contextmanager
def _ros_process(module: str, *parameters: str) -> Iterator[subprocess.Popen[bytes]]:
    args = [sys.executable, '-m', module, '--ros-args']
    for parameter in parameters:
        args += ['-p', parameter]
    process = subprocess.Popen(args, env=dict(os.environ))
    try:
        yield process
    finally:
        if process.poll() is None:
            process.send_signal(signal.SIGINT)
            try:
                process.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()


def format_suggestions(doc: dict[str, Any], trajectory: Any, nominal: dict[str, float],
                       top: int) -> str:
    """Format the table: cost, largest torque, the joints that move most per suggestion."""
    lines = [f'{doc["postures"]} postures in {doc["elapsed_s"]:.2f} s '
             f'(first after {doc["time_to_first_s"]:.2f} s, {doc["local_solves"]} local solves, '
             f'strategy {doc["strategy"]}); nominal cost {doc["nominal_cost"]:.0f} (N·m)²',
             f'{"rank":>4} {"cost (N·m)²":>12} {"vs nominal":>10} {"max |τ| N·m":>11}  '
             'largest joint changes from the nominal (deg)']
    names = list(trajectory.joint_names)
    for rank, point in enumerate(trajectory.points[:top], start=1):
        cost = sum(t * t for t in point.effort)
        changes = sorted(((math.degrees(q - nominal[n]), n) for n, q in
                          zip(names, point.positions) if n in nominal),
                         key=lambda c: -abs(c[0]))[:3]
        moved = ', '.join(f'{n} {d:+.0f}' for d, n in changes)
        lines.append(f'{rank:>4} {cost:>12.0f} {cost / doc["nominal_cost"]:>9.0%} '
                     f'{max(abs(t) for t in point.effort):>11.1f}  {moved}')
    if len(trajectory.points) > top:
        lines.append(f'  ... {len(trajectory.points) - top} more on {NODE}/postures')
    return '\n'.join(lines)


def save_gallery(path: str, doc: dict[str, Any], trajectory: Any,
                 messages: dict[str, Any]) -> None:
    """Draw the received postures with :mod:`mpm_ros.viz`, as they were sent.

    The scene is the demo's (default robot, its nominal, the shelf). Suggestions stand on their
    ``~/posture_base_poses``; the nominal and the local maximum (``JointState``: joints only)
    are placed on the nominal's feet. Costs are Σ effort² (the static torques).
    """
    from mpm_ros.core.obstacles import Obstacle
    from mpm_ros.core.problem import PostureSpec
    from mpm_ros.core.robot import default_config_path
    from mpm_ros.viz import configuration, cost_label, render_postures

    problem = PostureSpec(str(default_config_path()), nominal_joints=tuple(DEMO_NOMINAL.items()),
                          obstacles=(Obstacle('demo/0', 'box', OBSTACLE_SCALE,
                                              OBSTACLE_POSITION),)).build()
    known = problem.robot.joint_index

    def joints(names: Sequence[str], values: Sequence[float]) -> dict[str, float]:
        return {n: v for n, v in zip(names, values) if n in known}

    panels = []
    for key, title, note in (('nominal', 'nominal', 'reference: the posture asked for'),
                             ('maximum', 'local maximum', 'reference')):
        if (state := messages.get(key)) is not None:
            cost = sum(t * t for t in state.effort)
            panels.append((cost_label(title, cost, doc['nominal_cost'] if key == 'maximum'
                                      else None, note),
                           configuration(problem, joints(state.name, state.position))))
    references = len(panels)
    poses = list(getattr(messages.get('poses'), 'poses', []))
    for rank, point in enumerate(trajectory.points[:12], start=1):
        base: tuple[Any, ...] = ()
        if len(poses) == len(trajectory.points):
            p, o = poses[rank - 1].position, poses[rank - 1].orientation
            base = ((p.x, p.y, p.z), (o.x, o.y, o.z, o.w))
        panels.append((cost_label(f'#{rank}', sum(t * t for t in point.effort),
                                  doc['nominal_cost']),
                       configuration(problem, joints(trajectory.joint_names, point.positions),
                                     *base)))
    render_postures(problem, panels, path, reference_panels=references)


def save_screenshot(url: str, path: str) -> None:
    """A PNG of the operator page as a browser shows it (headless Debian chromium)."""
    import shutil

    from playwright.sync_api import sync_playwright

    executable = shutil.which('chromium') or shutil.which('chromium-browser')
    if executable is None:
        raise RuntimeError('no chromium on this machine (apt-get install chromium)')
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=executable, headless=True,
                                             args=CHROMIUM_ARGS)
        try:
            width, height = SCREENSHOT_SIZE
            page = browser.new_page(viewport={'width': width, 'height': height})
            page.goto(url)
            page.get_by_text('Suggestion 1 of').wait_for(timeout=60_000)
            for button in page.locator('.mantine-Notification-closeButton').all():
                button.click()  # the notice about software WebGL
            page.wait_for_timeout(2500)  # the software renderer draws the scene
            page.screenshot(path=path)
        finally:
            browser.close()


def serve(url: str) -> None:
    """Keep the node and the page running until Ctrl-C."""
    print(f'operator page: {url}  (Ctrl-C stops the node and the page)', flush=True)
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        print()


def run_client(top: int, png: str | None = None, operator: bool = False,
               screenshot: str | None = None) -> int:
    """Publish the demo inputs, call the service, print the suggestions; the exit status."""
    from geometry_msgs.msg import PoseArray
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String
    from std_srvs.srv import Trigger
    from trajectory_msgs.msg import JointTrajectory
    from visualization_msgs.msg import Marker, MarkerArray

    from mpm_ros.core.robot import default_config_path, load_robot_config

    rclpy.init()
    node = rclpy.create_node('mpm_demo')
    try:
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        joints_pub = node.create_publisher(JointState, 'nominal_joint_states', 10)
        obstacles_pub = node.create_publisher(MarkerArray, 'obstacles', 10)
        received: list[JointTrajectory] = []
        lock = threading.Lock()

        def on_postures(msg: JointTrajectory) -> None:
            with lock:
                received.append(msg)

        node.create_subscription(JointTrajectory, f'{NODE}/postures', on_postures, latched)
        latest: dict[str, Any] = {}  # the gallery's other inputs and the page's URL, by key

        def keep(key: str) -> Any:
            def store(msg: Any) -> None:
                with lock:
                    latest[key] = msg
            return store

        if png:
            node.create_subscription(PoseArray, f'{NODE}/posture_base_poses', keep('poses'),
                                     latched)
            node.create_subscription(JointState, f'{NODE}/nominal', keep('nominal'), latched)
            node.create_subscription(JointState, f'{NODE}/local_maximum', keep('maximum'),
                                     latched)
        if operator:
            node.create_subscription(String, f'{OPERATOR}/url', keep('url'), latched)
        client = node.create_client(Trigger, f'{NODE}/suggest_postures')
        def spin() -> None:
            try:
                rclpy.spin(node)
            except ExternalShutdownException:
                pass  # Ctrl-C: rclpy's handler shut the context down

        spinner = threading.Thread(target=spin, daemon=True)
        spinner.start()

        print(f'waiting for {NODE} ...', flush=True)
        if not client.wait_for_service(timeout_sec=DISCOVERY_TIMEOUT_S) or not wait_until(
                lambda: joints_pub.get_subscription_count() > 0
                and obstacles_pub.get_subscription_count() > 0, DISCOVERY_TIMEOUT_S):
            print(f'mpm-demo: {NODE} did not appear within {DISCOVERY_TIMEOUT_S:.0f} s',
                  file=sys.stderr)
            return 1

        nominal = dict(load_robot_config(default_config_path()).nominal_joints)
        nominal.update(DEMO_NOMINAL)
        joints_pub.publish(JointState(name=list(nominal), position=list(nominal.values())))
        box = Marker(ns='demo', id=0, type=Marker.CUBE, action=Marker.ADD)
        box.header.frame_id = 'world'
        box.pose.position.x, box.pose.position.y, box.pose.position.z = OBSTACLE_POSITION
        box.pose.orientation.w = 1.0
        box.scale.x, box.scale.y, box.scale.z = OBSTACLE_SCALE
        obstacles_pub.publish(MarkerArray(markers=[box]))
        print(f'published a nominal posture ({", ".join(DEMO_NOMINAL)} swung back) and obstacle '
              f'demo/0 (box {OBSTACLE_SCALE} m at {OBSTACLE_POSITION})',
              flush=True)

        # Topics and the service are separate channels: confirm in the summary that the
        # request saw our inputs, and ask again if it ran before they were processed.
        doc: dict[str, Any] = {}
        response = None
        for _ in range(5):
            time.sleep(0.3)
            future = client.call_async(Trigger.Request())
            if not wait_until(future.done, 120.0):
                print('mpm-demo: no answer from the service', file=sys.stderr)
                return 1
            response = future.result()
            doc = json.loads(response.message)
            if 'demo/0' in doc.get('obstacles', []) and doc.get('nominal_overrides'):
                break
        assert response is not None
        if not response.success:
            print(f'mpm-demo: the node found no posture: {doc.get("error")}', file=sys.stderr)
            return 1
        if not wait_until(lambda: bool(received)
                          and len(received[-1].points) == doc['postures'], 10.0):
            print(f'mpm-demo: no {NODE}/postures message received', file=sys.stderr)
            return 1
        with lock:
            trajectory = received[-1]
        print(format_suggestions(doc, trajectory, nominal, top))
        if png:
            wait_until(lambda: len(getattr(latest.get('poses'), 'poses', ()))
                       == len(trajectory.points) and 'nominal' in latest, 5.0)
            with lock:
                messages = dict(latest)
            save_gallery(png, doc, trajectory, messages)
            print(f'gallery of the suggestions: {png}')
        if operator:
            if not wait_until(lambda: 'url' in latest, DISCOVERY_TIMEOUT_S):
                print(f'mpm-demo: the operator page did not start within '
                      f'{DISCOVERY_TIMEOUT_S:.0f} s', file=sys.stderr)
                return 1
            url = latest['url'].data
            if screenshot:
                save_screenshot(url, screenshot)
                print(f'screenshot of the operator page ({url}): {screenshot}')
            else:
                serve(url)
        return 0
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``mpm-demo``."""
    args = build_parser().parse_args(argv)
    if args.png:
        try:
            import mpm_ros.viz  # noqa: F401 - fail before the node runs, not after
        except ImportError as exc:
            print(f"mpm-demo: --png needs matplotlib: pip install 'mpm_ros[viz]' ({exc})",
                  file=sys.stderr)
            return 2
    operator = args.operator or args.screenshot is not None
    if operator:
        try:
            import mpm_ros.ros.operator_page  # noqa: F401 - fail before the node runs
            if args.screenshot:
                import playwright  # noqa: F401
        except ImportError as exc:
            print(f"mpm-demo: the operator page needs pip install 'mpm_ros[operator]' (and "
                  f"'[test]' for --screenshot) ({exc})", file=sys.stderr)
            return 2
    port = args.port if operator else None
    if args.attach:
        with operator_process(port):
            return run_client(args.top, args.png, operator, args.screenshot)
    with private_domain(), node_process(args.budget, args.workers), operator_process(port):
        return run_client(args.top, args.png, operator, args.screenshot)


if __name__ == '__main__':
    sys.exit(main())
