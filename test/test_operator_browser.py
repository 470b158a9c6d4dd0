"""The operator page in a real browser: Debian's chromium, headless, driven by playwright.

The suggester and the page's node run in their own processes on the session's private ROS
domain; this process drives the browser and listens to the topics. Playwright comes from PyPI
and uses the system's chromium (``executable_path``); no browser is downloaded. Without
chromium the tests are skipped with the way to enable them, except under CI (``CI`` set),
where they must run.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import threading

from node_harness import Client, Collector, RosProcess, wait_until
import numpy as np
import pytest
import rclpy
from rclpy.executors import MultiThreadedExecutor
from sensor_msgs.msg import JointState
from std_msgs.msg import String

NAMESPACE = 'browser'
SUGGESTER = f'/{NAMESPACE}/posture_suggester'
OPERATOR = f'/{NAMESPACE}/posture_operator'
STARTUP_TIMEOUT_S = 30.0
RUN_TIMEOUT_S = 60.0
UI_TIMEOUT_MS = 30_000
CHROMIUM_ARGS = ['--no-sandbox', '--use-gl=swiftshader', '--enable-unsafe-swiftshader',
                 '--disable-background-networking', '--disable-component-update',
                 '--no-first-run', '--disable-dev-shm-usage']
HOW_TO_ENABLE = ("the browser tests need Debian's chromium and playwright: as root, `make "
                 'test` installs chromium (apt-get install chromium); playwright comes with '
                 "pip install -e '.[test]'")


def chromium() -> str:
    """The system chromium, or skip (fail under CI) saying how to get it."""
    path = shutil.which('chromium') or shutil.which('chromium-browser')
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        path = None
    if path is None:
        if os.environ.get('CI'):
            pytest.fail(f'CI must run the browser tests: {HOW_TO_ENABLE}')
        pytest.skip(HOW_TO_ENABLE)
    return path


def robot_pixels(png: bytes) -> int:
    """Pixels of the 3D view drawn in the robot's saturated colours (its red actuators).

    The ground grid is grey, the background white, the nominal ghost a pale translucent blue:
    none of them counts. The control panel on the right is left out.
    """
    from PIL import Image

    image = np.asarray(Image.open(io.BytesIO(png)).convert('RGB')).astype(int)
    view = image[:, : int(image.shape[1] * 0.6)]
    red = (view[..., 0] > 120) & (view[..., 0] - np.maximum(view[..., 1], view[..., 2]) > 60)
    return int(red.sum())


class System:
    """The suggester, the page's node, a listener, and a headless browser on the page."""

    def __init__(self, executable: str) -> None:
        from playwright.sync_api import sync_playwright

        # Long enough to find postures with chromium on the cores; the cap ends each run early.
        self.suggester = RosProcess('mpm_ros.ros.node', NAMESPACE, time_budget=10.0,
                                    max_postures=4, seed=7, workers=1)
        self.operator = RosProcess('mpm_ros.ros.operator', NAMESPACE, port=0,
                                   suggester=SUGGESTER)
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.client = Client(self.context, target=SUGGESTER, topic_prefix=f'/{NAMESPACE}/',
                             name='browser_test_client')
        self.selected = Collector(self.client.node, JointState,
                                  f'{OPERATOR}/selected_posture')
        self.url = Collector(self.client.node, String, f'{OPERATOR}/url')
        self.executor = MultiThreadedExecutor(num_threads=4, context=self.context)
        self.executor.add_node(self.client.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()
        self.playwright = sync_playwright().start()
        self.browser = self.playwright.chromium.launch(executable_path=executable,
                                                       headless=True, args=CHROMIUM_ARGS)
        try:
            self.url.wait(1, timeout=STARTUP_TIMEOUT_S)
        except AssertionError as exc:
            raise AssertionError('the page did not start:\n' + self.operator.log()) from exc

    def open(self) -> object:
        page = self.browser.new_page(viewport={'width': 1280, 'height': 800})
        page.set_default_timeout(UI_TIMEOUT_MS)
        page.goto(self.url.last().data)
        page.get_by_text('Posture suggestions').wait_for()
        return page

    def close(self) -> None:
        self.browser.close()
        self.playwright.stop()
        self.operator.stop()
        self.suggester.stop()
        self.executor.shutdown(timeout_sec=5.0)
        self.client.destroy()
        rclpy.try_shutdown(context=self.context)
        self.thread.join(timeout=5.0)


@pytest.fixture(scope='module')
def system():
    running = System(chromium())
    yield running
    running.close()


def dismiss_notifications(page) -> None:
    """Close viser's notices (software WebGL) so they do not cover the view."""
    for button in page.locator('.mantine-Notification-closeButton').all():
        button.click()


def test_pick_a_suggestion_with_the_keyboard_select_it_and_ask_for_more_like_it(system,
                                                                              tmp_path):
    page = system.open()
    page.get_by_text(f'{SUGGESTER}').first.wait_for()
    # No result yet: Select says why and publishes nothing.
    page.get_by_role('button', name='Select').click()
    page.get_by_text('nothing to select: no suggestions').wait_for()
    assert system.selected.count() == 0

    page.get_by_role('button', name='Suggest again').click()
    page.get_by_text('Suggestion 1 of').wait_for(timeout=RUN_TIMEOUT_S * 1000)
    wait_until(lambda: system.client.summaries.count() > 0, 15.0, 'the summary')
    summary = system.client.summary_of_run(json.loads(system.client.summaries.last().data)['run'])
    suggestions = system.client.suggestions_of(summary)
    count = len(suggestions.points)
    assert count >= 1 and page.get_by_text(f'Suggestion 1 of {count}').count() == 1

    # Arrows step through the suggestions (focus on the 3D view, not on a control).
    dismiss_notifications(page)
    page.mouse.click(300, 600)
    steps = min(2, count - 1)
    for _ in range(steps + 1):
        page.keyboard.press('ArrowRight')
    page.keyboard.press('ArrowLeft')  # wraps around: right past the end, back
    page.get_by_text(f'Suggestion {steps + 1} of {count}').wait_for()
    shown = suggestions.points[steps]

    page.get_by_role('button', name='Select').click()
    selected = system.selected.wait(1, timeout=15.0)
    assert list(selected.name) == list(suggestions.joint_names)
    assert list(selected.position) == list(shown.positions)
    assert list(selected.effort) == list(shown.effort)
    page.get_by_text('selected suggestion').wait_for()

    # A second tab shows the same state.
    other = system.open()
    other.get_by_text(f'Suggestion {steps + 1} of {count}').wait_for()
    other.close()

    # Enter selects too (the same posture again).
    page.mouse.click(300, 600)
    page.keyboard.press('Enter')
    wait_until(lambda: system.selected.count() >= 2, 15.0, 'a second selection')
    assert list(system.selected.last().position) == list(shown.positions)

    # The software renderer draws the posture within a frame or two: look until it shows.
    screenshots: list[bytes] = []

    def robot_drawn() -> bool:
        screenshots.append(page.screenshot(path=str(tmp_path / 'operator.png')))
        return robot_pixels(screenshots[-1]) > 1500

    wait_until(robot_drawn, 15.0, 'the robot drawn (more than 1500 red pixels)')

    # More like this: the next run's centre is the posture on screen.
    page.get_by_role('button', name='More like this').click()
    wait_until(lambda: json.loads(system.client.summaries.last().data).get('run', 0)
               > summary['run'], RUN_TIMEOUT_S, 'the run of More like this')
    nxt = json.loads(system.client.summaries.last().data)
    assert nxt['explore_from'] == dict(zip(suggestions.joint_names, shown.positions))
    page.get_by_text(f'run {nxt["run"]}').first.wait_for()
    page.get_by_text('sampled around a chosen posture').wait_for()

    # The page's process stops at once on SIGINT, even with a request of its own pending.
    page.get_by_role('button', name='Suggest again').click()
    page.get_by_text('asking').first.wait_for()
    assert system.operator.stop(timeout=10.0) == 0, system.operator.log()
