"""The operator page in a real browser: Debian's chromium, headless, driven by playwright.

The suggester (taking its URDF from ``robot_description``, which this test publishes) and the
page's node run in their own processes on the session's private ROS domain; this process
drives the browser, listens to the topics and sets the suggester's parameters. Playwright
comes from PyPI and uses the system's chromium (``executable_path``); no browser is
downloaded. Without chromium the tests are skipped with the way to enable them, except under
CI (``CI`` set), where they must run. The tests share one suggester and one page and run in
file order (the last stops the page).

Times are measured and printed (``-s`` shows them), never asserted.
"""

from __future__ import annotations

from contextlib import contextmanager
import io
import json
import math
import os
import shutil
import statistics
import threading
import time
import urllib.error
import urllib.request

from node_harness import Client, Collector, RosProcess, wait_until
import numpy as np
import pytest
import rclpy
from rclpy.executors import MultiThreadedExecutor
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from mpm_ros.core.robot import default_config_path
from mpm_ros.ros.demo_client import CHROMIUM_ARGS

NAMESPACE = 'browser'
SUGGESTER = f'/{NAMESPACE}/posture_suggester'
OPERATOR = f'/{NAMESPACE}/posture_operator'
STARTUP_TIMEOUT_S = 120.0  # the page imports viser and draws the robot: slow on a busy machine
RUN_TIMEOUT_S = 90.0
UI_TIMEOUT_MS = 60_000
HOW_TO_ENABLE = ("the browser tests need Debian's chromium and playwright: as root, `make "
                 'test` installs chromium (apt-get install chromium); playwright comes with '
                 "pip install -e '.[test]'")
# Chromium draws the 3D view in software (SwiftShader), at a cost that grows with the view's
# pixels: measured on 2 busy cores, five screenshots took 22 s at 1280×860 and 0.5 s at 640×430,
# a second tab 23 s and 9 s. The pages run in a small window, and the size of an operator's
# screen is set only while a picture of the view is measured (:func:`picture_size`).
VIEWPORT = {'width': 800, 'height': 640}
PICTURE_VIEWPORT = {'width': 1280, 'height': 860}
WARECI_URDF = (default_config_path().parent / 'warec1.urdf').read_text()
# The same robot, renamed and with green actuators: what the page must follow.
GREEN_URDF = WARECI_URDF.replace('<robot name="warec1"', '<robot name="warec1_green"', 1) \
    .replace('rgba="0.75 0.12 0.1 1"', 'rgba="0.1 0.65 0.2 1"')
PAGE_SETTINGS = {'time_budget': 10.0, 'strategy': 'mpm', 'nominal_weight': 0.0,
                 'suggestions': 8, 'explore_mode': 'local'}


# In the page: when 'Suggest again' is clicked, and when a suggestion is first shown.
CLOCK_JS = """() => {
  window.mpmClicked = null; window.mpmShown = null;
  document.addEventListener('click', (event) => {
    if (window.mpmClicked === null && event.target.closest('button')
        && event.target.closest('button').innerText.includes('Suggest again')) {
      window.mpmClicked = performance.now();
    }
  }, {capture: true});
  new MutationObserver(() => {
    if (window.mpmClicked !== null && window.mpmShown === null
        && document.body.innerText.includes('Suggestion 1 of')) {
      window.mpmShown = performance.now();
    }
  }).observe(document.body, {subtree: true, childList: true, characterData: true});
}"""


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


def view_pixels(png: bytes) -> dict[str, np.ndarray]:
    """Masks of the 3D view (the panel on the right left out) in the robots' colours.

    ``red``: the actuators (saturated red); ``green``: the same in the green model; ``ghost``:
    the nominal's pale translucent blue. The ground grid is grey, the background white.
    """
    from PIL import Image

    image = np.asarray(Image.open(io.BytesIO(png)).convert('RGB')).astype(int)
    view = image[:, : int(image.shape[1] * 0.6)]
    r, g, b = view[..., 0], view[..., 1], view[..., 2]
    return {'red': (r > 120) & (r - np.maximum(g, b) > 60),
            'green': (g > 100) & (g - np.maximum(r, b) > 50),
            'ghost': (b > 150) & (b - r > 25) & (b - g > 10)}


def height_share(mask: np.ndarray) -> float:
    """The share of the view's height from the mask's top row to its bottom one.

    A row counts with three pixels or more.
    """
    rows = np.flatnonzero(mask.sum(axis=1) >= 3)
    return 0.0 if rows.size == 0 else float(rows[-1] - rows[0] + 1) / mask.shape[0]


class System:
    """The suggester, the page's node, a listener, and a headless browser on the page."""

    def __init__(self, executable: str) -> None:
        from playwright.sync_api import sync_playwright

        # Long enough to find postures with chromium on the cores; the cap ends each run early.
        self.suggester = RosProcess('mpm_ros.ros.node', NAMESPACE, time_budget=10.0,
                                    max_postures=4, seed=7, workers=1,
                                    use_robot_description=True)
        # Without shadows: SwiftShader draws a frame of the page in a fraction of the time.
        self.operator = RosProcess('mpm_ros.ros.operator', NAMESPACE, port=0,
                                   suggester=SUGGESTER, shadows=False)
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.client = Client(self.context, target=SUGGESTER, topic_prefix=f'/{NAMESPACE}/',
                             name='browser_test_client')
        self.client.description_pub.publish(String(data=WARECI_URDF))  # latched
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
        self.page = self.open()

    def open(self, url: str | None = None) -> object:
        page = self.browser.new_page(viewport=VIEWPORT)
        page.set_default_timeout(UI_TIMEOUT_MS)
        page.goto(url or self.url.last().data)
        page.get_by_text('Posture suggestions').wait_for()
        return page

    def summary(self, run: int) -> dict:
        return self.client.summary_of_run(run, timeout=RUN_TIMEOUT_S)

    def last_run(self) -> int:
        last = self.client.summaries.last()
        return json.loads(last.data).get('run', 0) if last is not None else 0

    def wait_run(self, after: int) -> dict:
        """The summary of the first request after run ``after``."""
        wait_until(lambda: self.last_run() > after, RUN_TIMEOUT_S, f'a run after run {after}')
        return self.summary(self.last_run())

    def set_parameters(self, **values: object) -> None:
        results = self.client.set_parameters(**values)
        assert all(r.successful for r in results), [r.reason for r in results]

    def parameter(self, name: str) -> object:
        value = self.client.get_parameter(name)
        return {1: value.bool_value, 2: value.integer_value, 3: value.double_value,
                4: value.string_value}[value.type]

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


@contextmanager
def picture_size(page):
    """The page at the size of an operator's screen, while a picture is measured."""
    view_width = 'document.querySelector("canvas").clientWidth'
    small = page.evaluate(f'() => {view_width}')
    page.set_viewport_size(PICTURE_VIEWPORT)
    page.wait_for_function(f'(small) => {view_width} > small', arg=small)
    page.wait_for_timeout(300)  # the tab reports its view's new size with its camera
    try:
        yield
    finally:
        page.set_viewport_size(VIEWPORT)


def dismiss_notifications(page) -> None:
    """Close viser's notices (software WebGL) so they do not cover the view."""
    for button in page.locator('.mantine-Notification-closeButton').all():
        button.click()


def wait_final(page, run: int) -> None:
    """Until the page shows the final result of ``run`` (not what it had found so far)."""
    page.wait_for_function(
        '(run) => { const t = document.body.innerText;'
        ' return t.includes(`· run ${run}`) && !t.includes("so far (the run goes on)"); }',
        arg=run, timeout=RUN_TIMEOUT_S * 1000)


def distances_to(system: System, summary: dict, chosen: dict[str, float]) -> list[float]:
    """Joint-space distances (rad) from ``chosen`` to every posture a request found."""
    points = system.client.postures.since(0)
    final = [m for _, m in points if len(m.points) == summary['postures']
             and (m.header.stamp.sec, m.header.stamp.nanosec)
             <= (summary['stamp']['sec'], summary['stamp']['nanosec'])]
    assert final, 'the final ~/postures of the request'
    names = list(final[-1].joint_names)
    return [math.sqrt(sum((p - chosen[n]) ** 2 for n, p in zip(names, point.positions)))
            for point in final[-1].points]


def test_pick_a_suggestion_with_the_keyboard_select_it_and_ask_for_more_like_it(system,
                                                                              tmp_path):
    page = system.page
    page.get_by_text(f'{SUGGESTER}').first.wait_for()
    # No result yet: Select says why and publishes nothing.
    page.get_by_role('button', name='Select').click()
    page.get_by_text('nothing to select: no suggestions').wait_for()
    assert system.selected.count() == 0

    # Anytime: the first certified suggestion is drawn while the run goes on. The browser
    # times it: from the click to the page's first 'Suggestion 1 of' (a mutation observer).
    dismiss_notifications(page)
    page.evaluate(CLOCK_JS)
    clicked = time.monotonic()
    page.get_by_role('button', name='Suggest again').click()
    page.get_by_text('Suggestion 1 of').wait_for(timeout=RUN_TIMEOUT_S * 1000)
    seen = time.monotonic() - clicked
    summary = system.wait_run(0)
    wait_final(page, summary['run'])
    drawn = page.evaluate('() => (window.mpmShown - window.mpmClicked) / 1000')
    print(f'\nclick on Suggest again -> first suggestion drawn: {drawn:.2f} s by the '
          f'browser ({seen:.2f} s until playwright saw it); final result seen after '
          f"{time.monotonic() - clicked:.2f} s; the request's first certified minimum at "
          f"{summary['time_to_first_s']} s, {summary['elapsed_s']} s in all")
    suggestions = system.client.suggestions_of(summary)
    count = len(suggestions.points)
    assert count >= 1 and page.get_by_text(f'Suggestion 1 of {count}').count() == 1
    page.get_by_text('mpm · 10 s · w 0 · k 8').first.wait_for()
    # The model drawn is the suggester's, the one the results are for.
    page.wait_for_function('(topic) => document.body.innerText.includes(topic)',
                           arg=f'from {SUGGESTER}/robot_description')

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

    # The camera frames the robot: the suggestion and the nominal's ghost fill most of the
    # view's height (at the default camera the robot filled about a sixth of it). The software
    # renderer draws the posture within a frame or two: look until it shows.
    with picture_size(page):
        page.get_by_role('button', name='Frame the robot').click()
        screenshots: list[bytes] = []

        def robot_drawn() -> bool:
            screenshots.append(page.screenshot(path=str(tmp_path / 'operator.png')))
            return int(view_pixels(screenshots[-1])['red'].sum()) > 1500

        wait_until(robot_drawn, 15.0, 'the robot drawn (more than 1500 red pixels)')
        page.wait_for_timeout(1000)  # the framing's camera move settles
        masks = view_pixels(page.screenshot(path=str(tmp_path / 'operator.png')))
    assert masks['red'].sum() > 1500, 'the robot is not drawn'
    robots = height_share(masks['red'] | masks['ghost'])
    print(f'the robots fill {robots:.0%} of the view height')
    assert robots > 0.6
    # The joint changes and the feet loads, drawn for the posture on screen.
    assert page.locator('svg rect').count() > 5
    page.get_by_role('tab', name='Feet loads').click()
    page.get_by_text('feet loads, seen from above').wait_for()
    page.get_by_text('rl_sole').first.wait_for()
    page.get_by_role('tab', name='Joint changes').click()

    # Side by side: the suggestion and the next one, both labelled.
    page.get_by_label('View').click()
    page.get_by_role('option', name='side by side').click()
    page.get_by_text('Beside it').wait_for()
    page.wait_for_timeout(2500)
    page.screenshot(path=str(tmp_path / 'side_by_side.png'))
    page.get_by_label('View').click()
    page.get_by_role('option', name='over the nominal').click()

    # More like this: the next run's centre is the posture on screen, and what it suggests
    # are that posture's neighbours (nearest first).
    before = summary['run']
    page.get_by_role('button', name='More like this').click()
    local = system.wait_run(before)
    chosen = dict(zip(suggestions.joint_names, shown.positions))
    assert local['explore_from'] == chosen and local['strategy'] == 'local'
    wait_final(page, local['run'])
    page.get_by_text('neighbours of the chosen posture').first.wait_for()
    near = [s['from_centre_rad'] for s in local['suggestions']]
    assert near == sorted(near) and all(d > 0.0 for d in near)
    # The strategy's own exploration from the same centre (what More like this did before).
    system.set_parameters(explore_mode='strategy')
    try:
        page.get_by_role('button', name='Suggest again').click()
        far = system.wait_run(local['run'])
    finally:
        system.set_parameters(explore_mode='local')
    assert far['explore_from'] == chosen and far['strategy'] == 'mpm'
    local_distances = distances_to(system, local, chosen)
    far_distances = distances_to(system, far, chosen)
    print(f'distance to the chosen posture, local: {np.round(sorted(local_distances), 2)} '
          f'rad; mpm from it: {np.round(sorted(far_distances), 2)} rad')
    assert statistics.median(local_distances) < statistics.median(far_distances)


def test_settings_set_the_suggesters_parameters_and_show_its_refusals(system):
    page = system.page
    page.get_by_text('Settings of the suggester').click()
    budget = page.get_by_label('Time budget (s)')
    wait_until(lambda: budget.input_value() == '10', 15.0, "the suggester's time budget")
    try:
        budget.fill('1000')
        page.get_by_role('button', name='Apply settings').click()
        page.get_by_text('time_budget = 1000.0').wait_for()
        page.get_by_text('refused').first.wait_for()
        assert system.parameter('time_budget') == 10.0
        page.wait_for_function('() => document.body.innerText.includes("Max: 600")')
        wait_until(lambda: budget.input_value() == '10', 15.0, 'the budget back at 10')

        budget.fill('3')
        page.get_by_label('Strategy').click()
        page.get_by_role('option', name='nominal', exact=True).click()
        page.get_by_label('Closeness weight').fill('10')
        page.get_by_label('Suggestions (k)').fill('5')
        page.get_by_role('button', name='Apply settings').click()
        page.get_by_text('set on').wait_for()
        wait_until(lambda: system.parameter('suggestions') == 5, 15.0, 'k on the suggester')
        assert system.parameter('time_budget') == 3.0
        assert system.parameter('strategy') == 'nominal'
        assert system.parameter('nominal_weight') == 10.0

        # The page follows the suggester's parameters whoever sets them.
        system.set_parameters(time_budget=4.0)
        wait_until(lambda: budget.input_value() == '4', 15.0, 'the budget set elsewhere')

        # The summary line says what a request ran with (whatever it found).
        before = system.last_run()
        page.get_by_role('button', name='Around the nominal').click()
        system.wait_run(before)
        page.get_by_text('nominal · 4 s · w 10 · k 5').first.wait_for()
    finally:
        system.set_parameters(**PAGE_SETTINGS)


def test_the_page_draws_the_robot_of_the_suggesters_robot_description(system, tmp_path):
    page = system.page
    page.get_by_text('warec1 (28 joints)').first.wait_for()
    described = system.suggester.log().count('robot_description: ')
    system.client.description_pub.publish(String(data=GREEN_URDF))
    wait_until(lambda: system.suggester.log().count('robot_description: ') > described, 30.0,
               'the suggester taking the new robot_description')
    before = system.last_run()
    page.get_by_role('button', name='Suggest again').click()
    summary = system.wait_run(before)
    page.get_by_text('warec1_green (28 joints)').first.wait_for()
    wait_final(page, summary['run'])
    with picture_size(page):
        page.get_by_role('button', name='Frame the robot').click()
        page.wait_for_timeout(2500)
        masks = view_pixels(page.screenshot(path=str(tmp_path / 'green.png')))
    assert masks['green'].sum() > 1500 and masks['red'].sum() < 0.1 * masks['green'].sum()


def fetch(url: str, headers: dict[str, str] | None = None) -> tuple[int, str]:
    """Status and start of the body of a GET, following redirects with the cookies set."""
    request = urllib.request.Request(url, headers=headers or {})
    opener = urllib.request.build_opener(urllib.request.HTTPCookieProcessor())
    try:
        with opener.open(request, timeout=15.0) as response:
            return response.status, response.read(2000).decode(errors='replace')
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read().decode(errors='replace')


def websocket(url: str, headers: dict[str, str] | None = None) -> str:
    """'served' when the page's websocket sends its state, else why it was refused."""
    import viser
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    try:
        with connect(url, additional_headers=headers or {}, open_timeout=15.0,
                     subprotocols=[f'viser-v{viser.__version__}']) as connection:
            connection.recv(timeout=15.0)
            return 'served'
    except InvalidStatus as exc:
        return f'refused: HTTP {exc.response.status_code}'


def test_off_the_loopback_the_page_needs_its_token(system):
    # 127.0.0.2 is this machine, but not the loopback address the rule lets through.
    gated = RosProcess('mpm_ros.ros.operator', 'gated', port=0, host='127.0.0.2',
                       suggester=SUGGESTER, shadows=False)
    # A token too short to be one is refused at start-up (checked at the end): started now,
    # its start-up overlaps the gated page's.
    refused = RosProcess('mpm_ros.ros.operator', 'refused', port=0, host='127.0.0.2',
                         token='short', suggester=SUGGESTER)
    url = Collector(system.client.node, String, '/gated/posture_operator/url')
    try:
        link = url.wait(1, timeout=STARTUP_TIMEOUT_S).data
        assert link.startswith('http://127.0.0.2:') and '/?token=' in link
        base, token = link.split('/?token=')
        assert len(token) >= 16
        wait_until(lambda: 'generated the token' in gated.log(), 10.0, 'the log line')
        # Without it: nothing (HTTP and websocket); a wrong one neither.
        status, body = fetch(base + '/')
        assert status == 403 and 'token' in body and '<html' not in body.lower()
        assert fetch(f'{base}/?token=x{token}')[0] == 403
        assert websocket(base.replace('http', 'ws')) == 'refused: HTTP 403'
        # With it: the page, and its websocket (a program passes it as a bearer token).
        assert fetch(link)[0] == 200
        assert websocket(base.replace('http', 'ws'), {'Authorization': f'Bearer {token}'}) \
            == 'served'
        # A browser with the link: the token becomes a cookie, the page works.
        page = system.browser.new_page(viewport=VIEWPORT)
        page.set_default_timeout(UI_TIMEOUT_MS)
        page.goto(base + '/')
        assert 'needs its token' in page.content()
        page.goto(link)
        page.get_by_text('Posture suggestions').wait_for()
        page.get_by_text(SUGGESTER).first.wait_for()
        assert 'token' not in page.url  # the redirect took it out of the address bar
        page.close()
    finally:
        stopped = gated.stop()
        refused.process.wait(timeout=STARTUP_TIMEOUT_S)
        assert stopped == 0, gated.log()
    # The too-short token: refused at start-up, with the reason.
    assert refused.stop() == 1 and 'token must be 16 to 256 characters' in refused.log()


def test_the_page_stops_at_once_on_sigint_with_a_request_pending(system):
    page = system.page
    # Pending for sure: a request of the suggester's default cap (4 postures) can end before
    # the page draws its 'asking' line (seen in CI, both updates in one frame of a busy page).
    system.set_parameters(max_postures=0, time_budget=60.0)
    page.get_by_role('button', name='Suggest again').click()
    page.get_by_text('asking').first.wait_for()
    assert system.operator.stop(timeout=10.0) == 0, system.operator.log()
