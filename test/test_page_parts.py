"""The operator page's parts without a browser: its token gate, its pictures, its camera.

The gate is tested in front of a real viser server (HTTP and websocket); the pictures and the
camera are plain functions of numbers.
"""

from __future__ import annotations

import http.cookiejar
import math
import re
import urllib.error
import urllib.request

import numpy as np
import pytest

from mpm_ros.ros.page_figures import box_corners, feet_svg, framing, joint_changes_svg
from mpm_ros.ros.page_gate import (
    TokenGate,
    check_token,
    cookie_name,
    is_loopback,
    judge,
    new_token,
    parse_head,
)

TOKEN = 'abcdefghijklmnop-0123'
COOKIE = cookie_name(8080)


def head(target: str = '/', **headers: str) -> bytes:
    lines = [f'GET {target} HTTP/1.1', 'Host: robot:8080',
             *(f'{k.replace("_", "-")}: {v}' for k, v in headers.items())]
    return ('\r\n'.join(lines) + '\r\n\r\n').encode()


def verdict(target: str = '/', **headers: str):
    return judge(parse_head(head(target, **headers)), TOKEN, COOKIE)


def test_the_gate_lets_through_only_requests_that_carry_the_token():
    assert verdict().action == 'refuse' and verdict().reason == 'no token'
    assert verdict(f'/?token={TOKEN}x').reason == 'a wrong token'
    # The link's token becomes a cookie; the other query parameters stay.
    redirect = verdict(f'/?darkMode&token={TOKEN}')
    assert redirect.action == 'redirect' and redirect.location == '/?darkMode='
    assert verdict(f'/?token={TOKEN}').location == '/'
    assert verdict(Cookie=f'other=1; {COOKIE}={TOKEN}').action == 'relay'
    assert verdict(Cookie=f'{cookie_name(8081)}={TOKEN}').action == 'refuse'  # another page
    assert verdict(Authorization=f'Bearer {TOKEN}').action == 'relay'
    assert verdict(Authorization=f'Bearer {TOKEN[:-1]}').action == 'refuse'
    # A websocket: the token in its cookie, header or URL, and from the page's own origin.
    upgrade = {'Upgrade': 'websocket', 'Cookie': f'{COOKIE}={TOKEN}'}
    assert verdict(**upgrade).action == 'relay'
    assert verdict(**upgrade, Origin='http://robot:8080').action == 'relay'
    assert verdict(**upgrade, Origin='http://evil.example').reason == \
        'a websocket from another origin'
    assert verdict(f'/?token={TOKEN}', Upgrade='websocket').action == 'relay'
    assert verdict(Upgrade='websocket').action == 'refuse'
    assert judge(parse_head(b'\x16\x03\x01 not http\r\n\r\n'), TOKEN, COOKIE).action == 'refuse'
    assert parse_head(b'GET / HTTP/1.1\r\nno colon\r\n\r\n') is None


def test_tokens_and_hosts():
    assert is_loopback('127.0.0.1') and is_loopback('::1') and is_loopback('localhost')
    assert not is_loopback('0.0.0.0') and not is_loopback('127.0.0.2')
    assert check_token(TOKEN) == TOKEN and len(new_token()) >= 32
    assert new_token() != new_token()
    for bad in ('short', 'x' * 300, 'spaces are not allowed here', 'semi;colon;is;no;good!'):
        with pytest.raises(ValueError, match='16 to 256 characters'):
            check_token(bad)


def test_the_gate_in_front_of_a_viser_page():
    import viser
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    server = viser.ViserServer(host='127.0.0.1', port=0, verbose=False)
    gate = TokenGate('127.0.0.2', 0, server.get_port(), TOKEN)
    base = f'http://127.0.0.2:{gate.port}'
    try:
        with pytest.raises(urllib.error.HTTPError) as refused:
            urllib.request.urlopen(base + '/', timeout=15.0)
        assert refused.value.code == 403 and gate.refused == 1
        jar = http.cookiejar.CookieJar()
        browser = urllib.request.build_opener(urllib.request.HTTPCookieProcessor(jar))
        with browser.open(f'{base}/?token={TOKEN}', timeout=15.0) as page:
            assert page.status == 200 and page.geturl() == base + '/'
            assert b'<html' in page.read(4096).lower()
        assert [c.name for c in jar] == [gate.cookie]
        protocol = [f'viser-v{viser.__version__}']
        with connect(base.replace('http', 'ws'), subprotocols=protocol,
                     additional_headers={'Cookie': f'{gate.cookie}={TOKEN}'}) as socket:
            assert socket.recv(timeout=15.0)
        with pytest.raises(InvalidStatus):
            connect(base.replace('http', 'ws'), subprotocols=protocol, open_timeout=15.0)
    finally:
        gate.stop()
        server.stop()
    with pytest.raises(OSError):
        urllib.request.urlopen(base + '/', timeout=5.0)


# -- the pictures -----------------------------------------------------------------------------


def test_the_joint_chart_draws_the_largest_changes_each_way():
    changes = [('hip', 0.5), ('knee', -1.0), ('still', 0.001), *((f'j{i}', 0.1 * i)
                                                                 for i in range(1, 12))]
    svg = joint_changes_svg(changes)
    assert '10 of 13 joints' in svg and 'still' not in svg
    labels = re.findall(r'text-anchor="end" font-weight="normal" fill="#222">([^<]+)</text>', svg)
    assert labels[0::2][:3] == ['j11', 'knee', 'j10'] and labels[1::2][:2] == ['+63°', '-57°']
    # A lowered joint's bar ends at the axis, a raised one starts there.
    bars = re.findall(r'<rect x="([\d.]+)" y="[\d.]+" width="([\d.]+)"', svg)
    knee_x, knee_width = (float(v) for v in bars[1])
    j11_x, _ = (float(v) for v in bars[0])
    assert knee_x + knee_width == pytest.approx(j11_x, abs=0.2)
    assert 'no joint moves' in joint_changes_svg([('a', 0.0)])


def test_the_feet_picture_puts_the_centre_of_pressure_where_the_wrench_says():
    soles = [{'frame': 'left_sole', 'sole_x': [-0.1, 0.1], 'sole_y': [-0.05, 0.05]},
             {'frame': 'right_sole', 'sole_x': [-0.1, 0.1], 'sole_y': [-0.05, 0.05]}]
    # Left: CoP 5 cm forward (-m_y / f_z), centred sideways; right: at the outer edge.
    feet = [{'wrench': [0, 0, 600.0, 0.0, -30.0, 0], 'normal_force_n': 600.0,
             'cop_margin_m': 0.05, 'friction_use': 0.1},
            {'wrench': [0, 0, 200.0, -12.0, 0.0, 0], 'normal_force_n': 200.0,
             'cop_margin_m': -0.01, 'friction_use': None}]
    svg = feet_svg(feet, soles)
    assert 'left_sole' in svg and '600 N (75 %)' in svg and '200 N (25 %)' in svg
    assert 'CoP 50 mm inside' in svg and 'CoP 10 mm OUTSIDE' in svg
    soles_drawn = [tuple(float(v) for v in m) for m in re.findall(
        r'<rect x="([\d.]+)" y="([\d.]+)" width="([\d.]+)" height="([\d.]+)" fill="#f2f2f2"',
        svg)]
    dots = [tuple(float(v) for v in m)
            for m in re.findall(r'<circle cx="([\d.]+)" cy="([\d.]+)"', svg)]
    (lx, ly, lw, lh), (rx, ry, rw, rh) = soles_drawn
    # Forward is up: 5 cm of a 20 cm sole above its middle, sideways in the middle.
    assert dots[0][0] == pytest.approx(lx + lw / 2, abs=0.5)
    assert dots[0][1] == pytest.approx(ly + lh / 2 - lh / 4, abs=0.5)
    # y = m_x / f_z = -6 cm: right of the sole (y to the left), past its edge.
    assert dots[1][0] > rx + rw and dots[1][1] == pytest.approx(ry + rh / 2, abs=0.5)
    assert '#2e9a4f' in svg and '#d03b2f' in svg  # comfortable, outside
    assert 'ignores the contacts' in feet_svg([], soles)


def project(position, look_at, points, fov, width, height):
    """Normalized device coordinates of ``points`` seen from ``position`` (z up)."""
    forward = (look_at - position) / np.linalg.norm(look_at - position)
    right = np.cross(forward, (0.0, 0.0, 1.0))
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    rel = points - position
    depth = rel @ forward
    tan_v = math.tan(fov / 2)
    return (rel @ right) / depth / (tan_v * width / height), (rel @ up) / depth / tan_v


@pytest.mark.parametrize('box', [((-0.3, -0.4, 0.0), (0.3, 0.4, 1.8)),
                                 ((-1.5, -0.2, 0.0), (1.5, 0.2, 0.5))])
def test_the_camera_frames_a_box_in_the_part_of_the_view_the_panel_leaves(box):
    points = box_corners(np.array(box[0]), np.array(box[1]))
    fov, width, height, panel = math.radians(45), 1280, 860, 420
    position, look_at = framing(points, fov, width, height, panel_px=panel, fill=0.85)
    x, y = project(position, look_at, points, fov, width, height)
    visible = 1 - panel / width
    middle = visible - 1.0
    # Inside the uncovered part, one of the two limits reached (the box fills it) ...
    assert max(np.abs(y).max() / 0.85, np.abs(x - middle).max() / (0.85 * visible)) == \
        pytest.approx(1.0, abs=0.01)
    assert x.min() >= -1.0 and x.max() <= -1.0 + 2 * visible
    # ... and its centre in the middle of that part.
    (cx,), (cy,) = project(position, look_at, points.mean(axis=0, keepdims=True), fov, width,
                           height)
    assert cx == pytest.approx(middle, abs=1e-6) and cy == pytest.approx(0.0, abs=1e-6)
