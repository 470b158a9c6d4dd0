"""The operator's web page: the suggestions in 3D, one at a time, a list of them and the buttons.

Served with viser (a web server with a three.js client in its wheel) on ``host:port``; the robot
is drawn from its URDF with yourdfpy. Every browser tab shares one state (the GUI and the scene
are the server's, not per client), so a page opened twice shows the same thing.

No rclpy here: :class:`OperatorPage` is driven by the ``posture_operator`` node
(:mod:`mpm_ros.ros.operator`) through :meth:`OperatorPage.show`, :meth:`~OperatorPage.status`
and :meth:`~OperatorPage.say`, and calls back on the buttons and keys. :func:`assemble_result`
builds what is shown from the suggester's messages (duck-typed, so it is tested without DDS).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import partial
import html
import math
from pathlib import Path
import threading
from typing import Any

import numpy as np
import viser
from viser.extras import ViserUrdf
import yourdfpy

# Colours (RGB 0-255) and opacities of the scene.
GHOST_RGBA = (0.45, 0.6, 0.95, 0.28)
OBSTACLE_RGB = (200, 60, 40)
OBSTACLE_OPACITY = 0.45
SUPPORT_RGB = (20, 150, 60)
CAMERA_POSITION = (3.1, -2.7, 2.0)
CAMERA_LOOK_AT = (0.2, 0.3, 1.0)
# Fields of a suggestion's JSON shown on their own lines, or not listed under "more about this
# posture" (the pose and the arrays are drawn or too long); every other field is listed
# there, whatever the core reports.
SHOWN_FIELDS = ('rank', 'cost', 'nominal_share', 'largest_changes', 'min_distance_m',
                'posture')
UNLISTED_FIELDS = ('cost', 'min_distance', 'com_margin', 'joint_names', 'positions', 'torques',
                   'base_position', 'base_orientation_xyzw', 'foot_errors')
MAX_LISTED = 6


@dataclass(frozen=True)
class ShownPosture:
    """One posture as the page shows it.

    Attributes:
        rank: its entry in the suggester's ``~/postures`` (1 = the cheapest).
        joint_names: the joints, as on ``~/suggestions``.
        positions: joint angles, rad.
        torques: static joint torques, N·m.
        base_position: floating-base position, m, in the result's frame.
        base_orientation_xyzw: floating-base orientation.
        cost: Σ τ², (N·m)².
        details: the summary's fields for it (``nominal_share``, ``min_distance_m``,
            ``largest_changes``, ... whatever the suggester reports).

    """

    rank: int
    joint_names: tuple[str, ...]
    positions: tuple[float, ...]
    torques: tuple[float, ...]
    base_position: tuple[float, float, float]
    base_orientation_xyzw: tuple[float, float, float, float]
    cost: float
    details: Mapping[str, Any] = field(default_factory=dict)

    def joints(self) -> dict[str, float]:
        """Joint angles by name."""
        return dict(zip(self.joint_names, self.positions))


@dataclass(frozen=True)
class ShownResult:
    """One request's outcome: what the page draws and lists.

    ``stamp`` (sec, nanosec) of its messages tells results apart (``run`` counts the requests
    of one suggester process and starts again when it restarts).
    """

    stamp: tuple[int, int]
    run: int
    frame_id: str
    postures: int
    suggestions: tuple[ShownPosture, ...]
    nominal: ShownPosture | None
    obstacles: tuple[Mapping[str, Any], ...]
    support_polygon: tuple[tuple[float, float], ...]
    explore_from: Mapping[str, float] | None
    error: str | None
    outcome: str


def _floats(values: Any, count: int | None = None) -> tuple[float, ...]:
    out = tuple(float(v) for v in values)
    if count is not None and len(out) != count:
        raise ValueError(f'expected {count} numbers, got {len(out)}')
    return out


def _stamp(header: Any) -> tuple[int, int]:
    return int(header.stamp.sec), int(header.stamp.nanosec)


def _nominal(summary: Mapping[str, Any]) -> ShownPosture | None:
    nominal = summary.get('nominal')
    if not isinstance(nominal, Mapping):
        return None
    try:
        return ShownPosture(
            rank=0, joint_names=tuple(str(n) for n in nominal['joint_names']),
            positions=_floats(nominal['positions']), torques=_floats(nominal.get('torques', ())),
            base_position=_floats(nominal['base_position'], 3),  # type: ignore[arg-type]
            base_orientation_xyzw=_floats(  # type: ignore[arg-type]
                nominal['base_orientation_xyzw'], 4),
            cost=float(nominal['cost']))
    except (KeyError, TypeError, ValueError):
        return None


def assemble_result(summary: Mapping[str, Any], trajectory: Any,
                    poses: Any) -> ShownResult | None:
    """Combine a ``~/summary`` document with the suggestions and base poses sent with it.

    The three travel on different topics; they belong together when the summary's ``stamp``
    equals both headers' stamps. Returns None when they do not (yet) match or do not agree on
    the number of suggestions.
    """
    stamp = summary.get('stamp')
    if not isinstance(stamp, Mapping):
        return None
    key = (int(stamp.get('sec', -1)), int(stamp.get('nanosec', -1)))
    if _stamp(trajectory.header) != key or _stamp(poses.header) != key:
        return None
    points = list(trajectory.points)
    details = summary.get('suggestions') or []
    if len(poses.poses) != len(points) or (details and len(details) != len(points)):
        return None
    names = tuple(trajectory.joint_names)
    shown = []
    for i, (point, pose) in enumerate(zip(points, poses.poses)):
        detail = details[i] if i < len(details) and isinstance(details[i], Mapping) else {}
        torques = _floats(point.effort)
        p, o = pose.position, pose.orientation
        shown.append(ShownPosture(
            rank=int(point.time_from_start.sec), joint_names=names,
            positions=_floats(point.positions), torques=torques,
            base_position=(float(p.x), float(p.y), float(p.z)),
            base_orientation_xyzw=(float(o.x), float(o.y), float(o.z), float(o.w)),
            cost=float(detail.get('cost', sum(t * t for t in torques))), details=detail))
    polygon = tuple((float(x), float(y)) for x, y in summary.get('support_polygon') or ())
    obstacles = tuple(o for o in summary.get('obstacle_shapes') or () if isinstance(o, Mapping))
    explore = summary.get('explore_from')
    error = summary.get('error')
    count = int(summary.get('postures') or 0)
    run = int(summary.get('run') or 0)
    elapsed = summary.get('elapsed_s')
    took = f' in {float(elapsed):.1f} s' if isinstance(elapsed, (int, float)) else ''
    outcome = str(error) if error else \
        f'run {run}: {len(shown)} suggestions from {count} postures{took}'
    return ShownResult(stamp=key, run=run, frame_id=str(summary.get('frame_id', '')),
                       postures=count, suggestions=tuple(shown), nominal=_nominal(summary),
                       obstacles=obstacles, support_polygon=polygon,
                       explore_from=dict(explore) if isinstance(explore, Mapping) else None,
                       error=str(error) if error else None, outcome=outcome)


# -- text of the page --------------------------------------------------------------------------


def _cost(value: float | None) -> str:
    return '–' if value is None or not math.isfinite(value) else f'{value:,.0f}'


def _share(details: Mapping[str, Any]) -> str:
    share = details.get('nominal_share')
    if not isinstance(share, (int, float)):
        return '–'
    percent = 100.0 * float(share)
    return f'{percent:.0f} %' if percent >= 10.0 else f'{percent:.2g} %'


def _closest(details: Mapping[str, Any]) -> str:
    distance = details.get('min_distance_m')
    return f'{1000.0 * float(distance):.0f} mm' if isinstance(distance, (int, float)) else '–'


def changes_text(posture: ShownPosture, nominal: ShownPosture | None, count: int = 3) -> str:
    """The largest joint changes from the nominal, in degrees: ``fl_hip_pitch +35°, ...``.

    Taken from the summary's ``largest_changes`` when it has them, else computed from the
    nominal posture; '–' when neither is known.
    """
    changes = posture.details.get('largest_changes')
    pairs: list[tuple[str, float]] = []
    if isinstance(changes, Sequence) and not isinstance(changes, str):
        for item in changes:
            try:
                pairs.append((str(item[0]), float(item[1])))
            except (IndexError, TypeError, ValueError):
                continue
    elif nominal is not None:
        reference = nominal.joints()
        pairs = sorted(((n, v - reference[n]) for n, v in posture.joints().items()
                        if n in reference), key=lambda c: -abs(c[1]))
    if not pairs:
        return '–'
    return ', '.join(f'{name} {math.degrees(change):+.0f}°' for name, change in pairs[:count])


def _field_text(value: Any) -> str:
    if isinstance(value, float):
        return f'{value:.4g}'
    if isinstance(value, (list, tuple)):
        shown = ', '.join(_field_text(v) for v in value[:MAX_LISTED])
        return f'[{shown}{", ..." if len(value) > MAX_LISTED else ""}]'
    if isinstance(value, Mapping):
        return '{' + ', '.join(f'{k}: {_field_text(v)}' for k, v in
                               list(value.items())[:MAX_LISTED]) + '}'
    return str(value)


def figures_markdown(posture: ShownPosture, nominal: ShownPosture | None) -> str:
    """The figures the operator compares: cost and its share, joint changes, closest distance."""
    return '  \n'.join([
        f'**cost** {_cost(posture.cost)} (N·m)² · **{_share(posture.details)}** of the '
        'nominal cost',
        f'**largest changes** {changes_text(posture, nominal)}',
        f'**closest distance** {_closest(posture.details)}'])


def more_markdown(posture: ShownPosture) -> str:
    """Every other field the suggester reports about the posture, one a line."""
    fields = [(k, v) for k, v in posture.details.items() if k not in SHOWN_FIELDS]
    inner = posture.details.get('posture')
    if isinstance(inner, Mapping):
        fields += [(k, v) for k, v in inner.items() if k not in UNLISTED_FIELDS]
    if not fields:
        return 'nothing more reported'
    return '  \n'.join(f'{html.escape(str(k))}: {html.escape(_field_text(v))}'
                       for k, v in fields)


def suggestions_table(result: ShownResult, index: int,
                      selected: tuple[tuple[int, int], int] | None) -> str:
    """HTML table of the suggestions; the current row highlighted, the selected one ticked."""
    rows = ['<table style="width:100%;border-collapse:collapse;font-size:0.8em">',
            '<tr style="text-align:left"><th></th><th>#</th><th>cost (N·m)²</th>'
            '<th>nominal</th><th>largest changes</th><th>closest</th></tr>']
    for i, posture in enumerate(result.suggestions):
        style = 'background:#dbe8ff;font-weight:bold' if i == index else ''
        tick = '✓' if selected == (result.stamp, posture.rank) else ''
        rows.append(
            f'<tr style="{style}" data-suggestion="{i + 1}"><td>{tick}</td>'
            f'<td>{i + 1} <small>(#{posture.rank})</small></td>'
            f'<td>{_cost(posture.cost)}</td><td>{_share(posture.details)}</td>'
            f'<td>{html.escape(changes_text(posture, result.nominal))}</td>'
            f'<td>{_closest(posture.details)}</td></tr>')
    rows.append('</table>')
    return ''.join(rows)


# -- the page ----------------------------------------------------------------------------------


def load_urdf(path: Path) -> yourdfpy.URDF:
    """Load a URDF for drawing (visual geometry; meshes resolved beside the file)."""
    return yourdfpy.URDF.load(str(path), build_scene_graph=True, load_meshes=True,
                              build_collision_scene_graph=False, load_collision_meshes=False,
                              filename_handler=partial(yourdfpy.filename_handler_magic,
                                                       dir=str(path.parent)))


def _wxyz(xyzw: Sequence[float]) -> tuple[float, float, float, float]:
    x, y, z, w = xyzw
    return (float(w), float(x), float(y), float(z))


Callback = Callable[[], None]
PostureCallback = Callable[[ShownPosture], None]


@dataclass
class PageCallbacks:
    """What the buttons ask the node to do."""

    select: PostureCallback
    more_like_this: PostureCallback
    suggest_again: Callback
    around_nominal: Callback


class OperatorPage:
    """The viser server, its scene and its controls (module docstring)."""

    def __init__(self, urdf_path: Path, callbacks: PageCallbacks, host: str = '127.0.0.1',
                 port: int = 8080) -> None:
        """Start the web server on ``host:port`` (the next free port if it is taken; 0: any).

        Raises:
            OSError: the server cannot listen.
            ValueError: the URDF cannot be loaded.

        """
        self._callbacks = callbacks
        self._lock = threading.RLock()
        self._result: ShownResult | None = None
        self._index = 0
        self._selected: tuple[tuple[int, int], int] | None = None  # (result stamp, rank)
        self._said = 0
        self._shown_scene: tuple[int, int] | None = None
        self._obstacle_handles: list[Any] = []
        suggestion_urdf, ghost_urdf = load_urdf(urdf_path), load_urdf(urdf_path)
        self.joint_names = tuple(suggestion_urdf.actuated_joint_names)

        self.server = viser.ViserServer(host=host, port=port, label='mpm_ros operator',
                                        verbose=False)
        scene = self.server.scene
        scene.set_up_direction('+z')
        self.server.initial_camera.position = CAMERA_POSITION
        self.server.initial_camera.look_at = CAMERA_LOOK_AT
        scene.add_grid('/ground', width=6.0, height=6.0, cell_size=0.25, section_size=1.0)
        self._ghost_frame = scene.add_frame('/nominal', show_axes=False, visible=False)
        self._ghost = ViserUrdf(self.server, ghost_urdf, root_node_name='/nominal',
                                mesh_color_override=GHOST_RGBA)
        self._robot_frame = scene.add_frame('/suggestion', show_axes=False, visible=False)
        self._robot = ViserUrdf(self.server, suggestion_urdf, root_node_name='/suggestion')
        self._support: Any = None

        gui = self.server.gui
        gui.configure_theme(control_width='large', show_share_button=False)
        gui.add_markdown('**Posture suggestions**')
        self._status = gui.add_markdown('waiting for the posture suggester …')
        self._current = gui.add_markdown('no suggestions yet')
        self._figures = gui.add_markdown('')
        self._stepper = gui.add_button_group('Suggestion', ('Previous', 'Next'),
                                             hint='or the arrow keys')
        self._select_button = gui.add_button(
            'Select', color='green', icon=viser.Icon.CHECK,
            hint='publish this posture on ~/selected_posture (Enter)')
        self._more_button = gui.add_button(
            'More like this', icon=viser.Icon.ZOOM_IN,
            hint='sample the next runs around this posture and ask for suggestions')
        self._again_button = gui.add_button('Suggest again', icon=viser.Icon.REFRESH,
                                            hint='ask for new suggestions (same centre)')
        self._nominal_button = gui.add_button(
            'Around the nominal', icon=viser.Icon.HOME, color='gray',
            hint='sample around the nominal again and ask for suggestions')
        self._message = gui.add_markdown('')
        self._table = gui.add_html('')
        with gui.add_folder('More about this posture', expand_by_default=False):
            self._more = gui.add_markdown('')
        self._stepper.on_click(
            lambda event: self.step(-1 if event.target.value == 'Previous' else 1))
        self._select_button.on_click(lambda _: self._select())
        self._more_button.on_click(lambda _: self._more_like_this())
        self._again_button.on_click(lambda _: self._callbacks.suggest_again())
        self._nominal_button.on_click(lambda _: self._callbacks.around_nominal())
        for key, step in (('arrowleft', -1), ('arrowup', -1), ('arrowright', 1),
                          ('arrowdown', 1)):
            command = gui.add_command('Previous suggestion' if step < 0 else 'Next suggestion',
                                      hotkey=key)  # type: ignore[arg-type]
            command.on_trigger(partial(self._step_on_key, step))
        gui.add_command('Select this suggestion', hotkey='enter').on_trigger(
            lambda _: self._select())

    @property
    def url(self) -> str:
        """Where the page is served."""
        host = self.server.get_host()
        shown = '127.0.0.1' if host in ('0.0.0.0', '') else host
        return f'http://{shown}:{self.server.get_port()}'

    def stop(self) -> None:
        """Stop the web server."""
        self.server.stop()

    # -- what the node tells the page --------------------------------------------------------

    def show(self, result: ShownResult) -> None:
        """Show a new result from its cheapest suggestion."""
        with self._lock:
            self._result = result
            self._index = 0
            self._render_scene()
            self._render_current()

    def status(self, text: str) -> None:
        """Set the status line (connection, progress)."""
        self._status.content = text

    def say(self, text: str) -> int:
        """Set the message line (the answer to the last action); returns its number."""
        with self._lock:
            self._said += 1
            self._message.content = text
            return self._said

    def say_again(self, number: int, text: str) -> bool:
        """Replace message ``number`` with ``text``, unless something was said since."""
        with self._lock:
            if number != self._said:
                return False
            self._message.content = text
            return True

    def current(self) -> tuple[ShownResult | None, int]:
        """The result shown and the index of the suggestion on screen."""
        with self._lock:
            return self._result, self._index

    def mark_selected(self, result: ShownResult, rank: int) -> None:
        """Tick posture ``rank`` of ``result`` as the one selected."""
        with self._lock:
            self._selected = (result.stamp, rank)
            self._render_current()

    # -- controls ----------------------------------------------------------------------------

    def step(self, delta: int) -> None:
        """Show the next (+1) or previous (-1) suggestion, wrapping around."""
        with self._lock:
            result = self._result
            if result is None or not result.suggestions:
                self.say('no suggestions to step through yet')
                return
            self._index = (self._index + delta) % len(result.suggestions)
            self._render_current()

    def press(self, control: str) -> None:
        """Do what a control of the page does, as if clicked (for scripts and tests).

        Args:
            control: 'previous', 'next', 'select', 'more', 'again' or 'nominal'.

        """
        actions: dict[str, Callable[[], None]] = {
            'previous': lambda: self.step(-1), 'next': lambda: self.step(1),
            'select': self._select, 'more': self._more_like_this,
            'again': self._callbacks.suggest_again, 'nominal': self._callbacks.around_nominal}
        actions[control]()

    def texts(self) -> dict[str, str]:
        """The page's text lines as every browser shows them: status, current, message."""
        return {'status': self._status.content, 'current': self._current.content,
                'message': self._message.content}

    def _step_on_key(self, delta: int, _: Any) -> None:
        self.step(delta)

    def _on_screen(self, action: str) -> ShownPosture | None:
        with self._lock:
            result, index = self._result, self._index
        if result is None or not result.suggestions:
            reason = result.outcome if result is not None else 'no result received yet'
            self.say(f'nothing to {action}: no suggestions ({reason})')
            return None
        return result.suggestions[index]

    def _select(self) -> None:
        posture = self._on_screen('select')
        if posture is not None:
            self._callbacks.select(posture)

    def _more_like_this(self) -> None:
        posture = self._on_screen('explore from')
        if posture is not None:
            self._callbacks.more_like_this(posture)

    # -- drawing -----------------------------------------------------------------------------

    def _configure(self, urdf: ViserUrdf, frame: Any, posture: ShownPosture,
                   reference: Mapping[str, float]) -> None:
        values = posture.joints()
        urdf.update_cfg(np.array([values.get(n, reference.get(n, 0.0))
                                  for n in self.joint_names]))
        frame.position = posture.base_position
        frame.wxyz = _wxyz(posture.base_orientation_xyzw)
        frame.visible = True

    def _render_scene(self) -> None:
        """Nominal ghost, obstacles and support polygon of the result (once per result)."""
        result = self._result
        if result is None or result.stamp == self._shown_scene:
            return
        self._shown_scene = result.stamp
        scene = self.server.scene
        if result.nominal is not None:
            self._configure(self._ghost, self._ghost_frame, result.nominal, {})
        for handle in self._obstacle_handles:
            handle.remove()
        self._obstacle_handles = []
        for i, obstacle in enumerate(result.obstacles):
            handle = self._add_obstacle(f'/obstacles/{i}', obstacle)
            if handle is not None:
                self._obstacle_handles.append(handle)
        if self._support is not None:
            self._support.remove()
            self._support = None
        polygon = np.array(result.support_polygon, dtype=float).reshape(-1, 2)
        if len(polygon) >= 2:
            corners = np.column_stack([polygon, np.full(len(polygon), 0.003)])
            segments = np.stack([corners, np.roll(corners, -1, axis=0)], axis=1)
            self._support = scene.add_line_segments('/support_polygon', segments,
                                                    colors=SUPPORT_RGB, thickness=0.012)

    def _add_obstacle(self, name: str, obstacle: Mapping[str, Any]) -> Any:
        scene = self.server.scene
        try:
            dims = [float(v) for v in obstacle['dimensions']]
            position = tuple(float(v) for v in obstacle['position'])
            wxyz = _wxyz([float(v) for v in obstacle.get('orientation_xyzw', (0, 0, 0, 1))])
            shape = obstacle['shape']
        except (KeyError, TypeError, ValueError):
            return None
        common = dict(color=OBSTACLE_RGB, opacity=OBSTACLE_OPACITY, position=position,
                      wxyz=wxyz)
        if shape == 'box' and len(dims) == 3:
            return scene.add_box(name, dimensions=tuple(dims), **common)  # type: ignore[arg-type]
        if shape == 'sphere' and len(dims) == 1:
            return scene.add_icosphere(name, radius=dims[0], **common)  # type: ignore[arg-type]
        if shape == 'cylinder' and len(dims) == 2:
            return scene.add_cylinder(name, radius=dims[0], height=dims[1],
                                      **common)  # type: ignore[arg-type]
        return None

    def _render_current(self) -> None:
        """The robot in the current suggestion, its details and the table."""
        result = self._result
        if result is None:
            return
        if not result.suggestions:
            self._robot_frame.visible = False
            self._current.content = f'**no suggestions** ({result.outcome})'
            self._figures.content = ''
            self._more.content = ''
            self._table.content = ''
            return
        posture = result.suggestions[self._index]
        reference = result.nominal.joints() if result.nominal is not None else {}
        self._configure(self._robot, self._robot_frame, posture, reference)
        missing = [n for n in posture.joint_names if n not in self.joint_names]
        centre = ' · sampled around a chosen posture' if result.explore_from else ''
        warning = ("  \n⚠ joints the page's URDF does not have: " + ', '.join(missing[:4])
                   if missing else '')
        self._current.content = (
            f'**Suggestion {self._index + 1} of {len(result.suggestions)}** · posture '
            f'#{posture.rank} of {result.postures} · run {result.run}{centre}{warning}')
        self._figures.content = figures_markdown(posture, result.nominal)
        self._more.content = more_markdown(posture)
        self._table.content = suggestions_table(result, self._index, self._selected)


__all__ = ['OperatorPage', 'PageCallbacks', 'ShownPosture', 'ShownResult', 'assemble_result',
           'changes_text', 'figures_markdown', 'load_urdf', 'more_markdown',
           'suggestions_table']
