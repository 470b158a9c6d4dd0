"""The operator page's pictures and its camera: plain functions of numbers, no viser, no rclpy.

* :func:`joint_changes_svg`: which joints a posture moves from the nominal, and by how much
  (a bar per joint, degrees);
* :func:`feet_svg`: each foot's load seen from above (its sole, the centre of pressure, how
  far inside the sole it is, the normal force and its share of the total);
* :func:`framing`: where the camera goes so that a box (the robot) fills most of the view's
  height, in the part of the view the control panel does not cover.

The SVGs are inline HTML for viser's ``add_html``; every text is escaped.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
import html
import math
from typing import Any

import numpy as np

from mpm_ros.core.types import FloatArray

CHART_WIDTH_PX = 360
BAR_HEIGHT_PX = 15
LABEL_WIDTH_PX = 128
VALUE_WIDTH_PX = 48
SHOWN_CHANGES = 10
MIN_CHANGE_DEG = 0.5  # joints that move less are not drawn
MIN_SCALE_DEG = 10.0  # the chart's half-width shows at least this much
RAISED_RGB = '#3b6fd8'
LOWERED_RGB = '#e08a1e'
# CoP margins (m): at least this far inside the sole is comfortable, inside is tight.
COMFORTABLE_MARGIN_M = 0.02
GOOD_RGB, TIGHT_RGB, BAD_RGB = '#2e9a4f', '#e0a21e', '#d03b2f'
SOLE_BOX_PX = 120  # the drawn size of the longer sole side
FONT = 'font-family:sans-serif;font-size:11px'
# Camera: seen from the front right and above (x forward, z up), the box filling this share of
# the view's height (or of the width the panel leaves, whichever binds).
VIEW_DIRECTION = (2.9, -3.0, 1.0)
FILL = 0.85


def _text(x: float, y: float, content: str, anchor: str = 'start', weight: str = 'normal',
          colour: str = '#222') -> str:
    return (f'<text x="{x:.1f}" y="{y:.1f}" text-anchor="{anchor}" font-weight="{weight}" '
            f'fill="{colour}">{html.escape(content)}</text>')


def _svg(width: float, height: float, body: Sequence[str]) -> str:
    return (f'<svg xmlns="http://www.w3.org/2000/svg" width="{width:.0f}" height="{height:.0f}" '
            f'viewBox="0 0 {width:.0f} {height:.0f}" style="{FONT}">{"".join(body)}</svg>')


def joint_changes_svg(changes: Sequence[tuple[str, float]], count: int = SHOWN_CHANGES,
                      width: int = CHART_WIDTH_PX) -> str:
    """Bars of the largest joint changes from the nominal (``(joint, rad)``, any order).

    Joints moving less than :data:`MIN_CHANGE_DEG` are left out; the title says how many of
    the others are drawn. Bars go right for a positive change, left for a negative one, on a
    scale set by the largest change shown (at least :data:`MIN_SCALE_DEG` each way).
    """
    moved = sorted(((name, math.degrees(rad)) for name, rad in changes
                    if abs(math.degrees(rad)) >= MIN_CHANGE_DEG), key=lambda c: -abs(c[1]))
    if not moved:
        return _svg(width, 20, [_text(0, 14, f'no joint moves {MIN_CHANGE_DEG:g}° or more '
                                      'from the nominal')])
    shown = moved[:count]
    scale = max(MIN_SCALE_DEG, max(abs(d) for _, d in shown))
    top = 18
    axis = LABEL_WIDTH_PX + (width - LABEL_WIDTH_PX - VALUE_WIDTH_PX) / 2
    half = (width - LABEL_WIDTH_PX - VALUE_WIDTH_PX) / 2
    title = f'joint changes from the nominal: {len(shown)} of {len(moved)} joints ' \
        f'moving ≥ {MIN_CHANGE_DEG:g}°' if len(moved) > len(shown) else \
        f'joint changes from the nominal ({len(moved)} joints moving ≥ {MIN_CHANGE_DEG:g}°)'
    body = [_text(0, 12, title, weight='bold')]
    for i, (name, degrees) in enumerate(shown):
        y = top + i * BAR_HEIGHT_PX
        length = half * abs(degrees) / scale
        x = axis if degrees >= 0 else axis - length
        body.append(_text(LABEL_WIDTH_PX - 4, y + 11, name, anchor='end'))
        body.append(f'<rect x="{x:.1f}" y="{y + 2:.1f}" width="{max(length, 1.0):.1f}" '
                    f'height="{BAR_HEIGHT_PX - 4}" fill="'
                    f'{RAISED_RGB if degrees >= 0 else LOWERED_RGB}"><title>'
                    f'{html.escape(name)} {degrees:+.1f}°</title></rect>')
        body.append(_text(width, y + 11, f'{degrees:+.0f}°', anchor='end'))
    bottom = top + len(shown) * BAR_HEIGHT_PX
    body.append(f'<line x1="{axis:.1f}" y1="{top}" x2="{axis:.1f}" y2="{bottom}" '
                'stroke="#888" stroke-width="1"/>')
    body.append(_text(axis - half, bottom + 11, f'-{scale:.0f}°', colour='#666'))
    body.append(_text(axis + half, bottom + 11, f'+{scale:.0f}°', anchor='end', colour='#666'))
    return _svg(width, bottom + 14, body)


def _number(value: Any) -> float | None:
    return float(value) if isinstance(value, (int, float)) and math.isfinite(value) else None


def _margin_colour(margin: float | None) -> str:
    if margin is None or margin < 0.0:
        return BAD_RGB
    return GOOD_RGB if margin >= COMFORTABLE_MARGIN_M else TIGHT_RGB


def feet_svg(feet: Sequence[Mapping[str, Any]], soles: Sequence[Mapping[str, Any]],
             width: int = CHART_WIDTH_PX) -> str:
    """Each foot's load seen from above: sole, centre of pressure, margin, normal force.

    ``feet``: a posture's ``feet`` JSON (``wrench`` in the sole frame, ``normal_force_n``,
    ``cop_margin_m``, ``friction_use``); ``soles``: the summary's ``soles`` (``frame``,
    ``sole_x``, ``sole_y``, metres), in the same order. The sole's x (forward) points up. The
    dot is the centre of pressure, green when it lies at least 2 cm inside the sole, amber
    inside, red outside or when the foot would pull; the bar is the foot's share of the
    normal force.
    """
    if not feet:
        return _svg(width, 20, [_text(0, 14, 'no feet loads (the cost ignores the contacts)')])
    forces = [max(_number(f.get('normal_force_n')) or 0.0, 0.0) for f in feet]
    total = sum(forces)
    cell = width / len(feet)
    rectangles = []
    for i in range(len(feet)):
        sole = soles[i] if i < len(soles) else {}
        try:
            x0, x1 = (float(v) for v in sole['sole_x'])
            y0, y1 = (float(v) for v in sole['sole_y'])
        except (KeyError, TypeError, ValueError):
            x0, x1, y0, y1 = -0.1, 0.1, -0.05, 0.05
        rectangles.append((sole.get('frame', f'foot {i + 1}'), x0, x1, y0, y1))
    longest = max(max(x1 - x0, y1 - y0) for _, x0, x1, y0, y1 in rectangles)
    scale = SOLE_BOX_PX / longest  # px per metre, the same for every foot
    top = 18
    body = [_text(0, 12, 'feet loads, seen from above (forward is up)', weight='bold')]
    for i, (foot, (frame, x0, x1, y0, y1)) in enumerate(zip(feet, rectangles)):
        centre_x = i * cell + cell / 2 - 10
        # Screen: sole x up, sole y to the left.
        left = centre_x - (y1 + y0) / 2 * scale - (y1 - y0) / 2 * scale

        def at(px: float, py: float, left: float = left, y1: float = y1,
               x1: float = x1) -> tuple[float, float]:
            return left + (y1 - py) * scale, top + (x1 - px) * scale
        sx, sy = at(x1, y1)
        body.append(f'<rect x="{sx:.1f}" y="{sy:.1f}" width="{(y1 - y0) * scale:.1f}" '
                    f'height="{(x1 - x0) * scale:.1f}" fill="#f2f2f2" stroke="#555"/>')
        wrench = [_number(v) for v in foot.get('wrench') or ()]
        normal = forces[i]
        margin = _number(foot.get('cop_margin_m'))
        colour = _margin_colour(margin)
        if len(wrench) == 6 and normal > 0.0 and wrench[3] is not None and wrench[4] is not None:
            cx, cy = at(-wrench[4] / normal, wrench[3] / normal)
            body.append(f'<circle cx="{cx:.1f}" cy="{cy:.1f}" r="5" fill="{colour}" '
                        'stroke="#222"><title>centre of pressure</title></circle>')
        share = normal / total if total > 0 else 0.0
        bar_x = centre_x + max(y1 - y0, x1 - x0) * scale / 2 + 6
        bar_h = (x1 - x0) * scale
        body.append(f'<rect x="{bar_x:.1f}" y="{top:.1f}" width="8" height="{bar_h:.1f}" '
                    'fill="none" stroke="#888"/>')
        body.append(f'<rect x="{bar_x:.1f}" y="{top + bar_h * (1 - share):.1f}" width="8" '
                    f'height="{bar_h * share:.1f}" fill="{RAISED_RGB}"/>')
        text_y = top + (x1 - x0) * scale + 14
        margin_text = 'pulls' if margin is None else f'CoP {1000 * margin:.0f} mm inside' \
            if margin >= 0 else f'CoP {-1000 * margin:.0f} mm OUTSIDE'
        friction = _number(foot.get('friction_use'))
        lines = [str(frame), f'{normal:,.0f} N ({100 * share:.0f} %)', margin_text]
        if friction is not None:
            lines.append(f'friction {100 * friction:.0f} % of μ')
        for k, line in enumerate(lines):
            body.append(_text(centre_x, text_y + 13 * k, line, anchor='middle',
                              weight='bold' if k == 0 else 'normal',
                              colour=colour if k == 2 else '#222'))
    height = top + max((x1 - x0) for _, x0, x1, _, _ in rectangles) * scale + 14 + 13 * 4
    return _svg(width, height, body)


def box_corners(lower: FloatArray, upper: FloatArray) -> FloatArray:
    """The 8 corners of an axis-aligned box (8 × 3)."""
    return np.array([[x, y, z] for x in (lower[0], upper[0]) for y in (lower[1], upper[1])
                     for z in (lower[2], upper[2])], dtype=float)


def framing(points: FloatArray, fov: float, width_px: float, height_px: float,
            panel_px: float = 0.0, fill: float = FILL,
            direction: Sequence[float] | FloatArray = VIEW_DIRECTION,
            ) -> tuple[FloatArray, FloatArray]:
    """Camera position and look-at point (m) framing ``points`` (n × 3, world, z up).

    Seen along ``direction`` (from the target towards the camera), the points fill ``fill`` of
    the view's height, or of the width left of a ``panel_px`` panel on the right when that is
    narrower, and are centred in that part of the view. ``fov`` is the vertical field of view
    (rad); ``width_px`` × ``height_px`` the view's size.
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    centre = (pts.min(axis=0) + pts.max(axis=0)) / 2
    back = np.asarray(direction, dtype=float)
    back /= np.linalg.norm(back)
    right = np.cross(-back, (0.0, 0.0, 1.0))
    right /= np.linalg.norm(right)
    up = np.cross(right, -back)
    tan_v = math.tan(fov / 2)
    tan_h = tan_v * width_px / height_px
    visible = max(0.2, 1.0 - panel_px / width_px)  # share of the width left of the panel
    middle = visible - 1.0  # the uncovered part's centre, normalized device x (-1: left edge)
    rel = pts - centre

    def camera(distance: float) -> tuple[FloatArray, FloatArray]:
        # Look right of the box by as much as puts its centre in the middle of that part.
        look_at = centre - right * middle * distance * tan_h
        return look_at + back * distance, look_at

    def fits(distance: float) -> bool:
        position, _ = camera(distance)
        seen = pts - position
        depth = seen @ -back
        if np.any(depth <= 1e-6):
            return False
        x, y = (seen @ right) / depth / tan_h, (seen @ up) / depth / tan_v
        return bool(np.all(np.abs(y) <= fill) and
                    np.all(np.abs(x - middle) <= fill * visible))

    # The nearest camera that fits, to 1 mm: the box then fills one of the two limits.
    far = max(1.0, 4.0 * float(np.linalg.norm(rel, axis=1).max()) / min(tan_v, tan_h))
    near = 0.0
    while far - near > 1e-3:
        middle_distance = (near + far) / 2
        near, far = (near, middle_distance) if fits(middle_distance) else \
            (middle_distance, far)
    return camera(far)


__all__ = ['box_corners', 'feet_svg', 'framing', 'joint_changes_svg']
