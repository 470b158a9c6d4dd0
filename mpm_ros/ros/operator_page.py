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
import io
import math
from pathlib import Path
import threading
from typing import Any
import warnings

import numpy as np
import viser
from viser.extras import ViserUrdf
import yourdfpy

from mpm_ros.core.types import FloatArray
from mpm_ros.ros.page_figures import (
    VIEW_DIRECTION,
    box_corners,
    feet_svg,
    framing,
    joint_changes_svg,
)
from mpm_ros.ros.page_gate import TokenGate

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
    of one suggester process and starts again when it restarts). A ``provisional`` result is
    what a running request has found so far (from ``~/status`` and ``~/postures``);
    ``settings`` what the request ran with (``strategy``, ``budget_s``, ``nominal_weight``,
    ``k``, ``explore_mode``), ``soles`` the feet's sole rectangles.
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
    provisional: bool = False
    settings: Mapping[str, Any] = field(default_factory=dict)
    soles: tuple[Mapping[str, Any], ...] = ()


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


def _settings(summary: Mapping[str, Any]) -> dict[str, Any]:
    rule = summary.get('suggestion_rule')
    settings = {key: summary[key] for key in ('strategy', 'budget_s', 'nominal_weight',
                                               'explore_mode') if summary.get(key) is not None}
    if isinstance(rule, Mapping) and isinstance(rule.get('k'), int):
        settings['k'] = rule['k']
    return settings


def assemble_result(summary: Mapping[str, Any], trajectory: Any, poses: Any,
                    provisional: bool = False) -> ShownResult | None:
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
        f'run {run}: {len(shown)} suggestions so far from {count} postures' if provisional \
        else f'run {run}: {len(shown)} suggestions from {count} postures{took}'
    soles = tuple(o for o in summary.get('soles') or () if isinstance(o, Mapping))
    return ShownResult(stamp=key, run=run, frame_id=str(summary.get('frame_id', '')),
                       postures=count, suggestions=tuple(shown), nominal=_nominal(summary),
                       obstacles=obstacles, support_polygon=polygon,
                       explore_from=dict(explore) if isinstance(explore, Mapping) else None,
                       error=str(error) if error else None, outcome=outcome,
                       provisional=provisional, settings=_settings(summary), soles=soles)


def assemble_anytime(status: Mapping[str, Any], postures: Any, poses: Any) -> ShownResult | None:
    """What a running request has found so far, from its ``~/status`` and ``~/postures``.

    The status's ``anytime`` part names the suggestions so far as entries (ranks) of the
    ``~/postures`` and ``~/posture_base_poses`` of its ``stamp`` and carries the scene; None
    when the messages do not match (yet) or the status has no such part.
    """
    anytime = status.get('anytime')
    if status.get('state') != 'running' or not isinstance(anytime, Mapping):
        return None
    stamp = anytime.get('stamp')
    if not isinstance(stamp, Mapping) or \
            _stamp(postures.header) != (int(stamp.get('sec', -1)), int(stamp.get('nanosec', -1))):
        return None
    try:
        ranks = [int(item['rank']) for item in anytime.get('suggestions') or ()]
        points = [postures.points[r - 1] for r in ranks]
        chosen_poses = [poses.poses[r - 1] for r in ranks]
    except (IndexError, KeyError, TypeError, ValueError):
        return None
    if min(ranks, default=1) < 1:
        return None
    trajectory = type(postures)(header=postures.header, joint_names=postures.joint_names,
                                points=points)
    pose_array = type(poses)(header=poses.header, poses=chosen_poses)
    summary = dict(anytime, run=status.get('run'), postures=status.get('postures'),
                   strategy=status.get('strategy'), budget_s=status.get('budget_s'))
    return assemble_result(summary, trajectory, pose_array, provisional=True)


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


def joint_changes(posture: ShownPosture, nominal: ShownPosture | None) -> list[tuple[str, float]]:
    """Every joint's change from the nominal (name, rad), largest first; empty without one."""
    if nominal is None:
        return []
    reference = nominal.joints()
    return sorted(((n, v - reference[n]) for n, v in posture.joints().items()
                   if n in reference), key=lambda c: -abs(c[1]))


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
    else:
        pairs = joint_changes(posture, nominal)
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


def settings_text(result: ShownResult) -> str:
    """What a request ran with, in a few words: ``mpm · 2 s · w 0 · k 8``."""
    settings = result.settings
    parts = []
    if settings.get('strategy') == 'local':
        parts.append('neighbours of the chosen posture')
    elif settings.get('strategy'):
        parts.append(str(settings['strategy']))
    if isinstance(settings.get('budget_s'), (int, float)):
        parts.append(f'{float(settings["budget_s"]):g} s')
    if isinstance(settings.get('nominal_weight'), (int, float)):
        parts.append(f'w {float(settings["nominal_weight"]):g}')
    if isinstance(settings.get('k'), int):
        parts.append(f'k {settings["k"]}')
    return ' · '.join(parts)


def figures_markdown(posture: ShownPosture, nominal: ShownPosture | None) -> str:
    """The figures the operator compares: cost and its share, joint changes, closest distance."""
    near = posture.details.get('from_centre_rad')
    nearness = f' · **{float(near):.2f} rad** from the chosen posture' \
        if isinstance(near, (int, float)) else ''
    return '  \n'.join([
        f'**cost** {_cost(posture.cost)} (N·m)² · **{_share(posture.details)}** of the '
        f'nominal cost{nearness}',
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

VIEW_MODES = ('over the nominal', 'side by side', 'alone')
NEXT_ONE = 'the next suggestion'
THE_NOMINAL = 'the nominal'
SIDE_BY_SIDE_GAP_M = 0.25  # between the two robots of the side-by-side view
PANEL_PX = 420  # the control panel covers this much of the view's right side
DEFAULT_VIEW_PX = (1280, 860)  # a tab that has not reported its size yet
CAMERA_FOV_RAD = math.radians(45.0)
SETTINGS = ('time_budget', 'strategy', 'nominal_weight', 'suggestions')
STRATEGY_CHOICES = ('mpm', 'nominal', 'uniform', 'auto')


def load_urdf(path: Path) -> yourdfpy.URDF:
    """Load a URDF for drawing (visual geometry; meshes resolved beside the file)."""
    return yourdfpy.URDF.load(str(path), build_scene_graph=True, load_meshes=True,
                              build_collision_scene_graph=False, load_collision_meshes=False,
                              filename_handler=partial(yourdfpy.filename_handler_magic,
                                                       dir=str(path.parent)))


def load_urdf_text(text: str, base: Path) -> yourdfpy.URDF:
    """Load URDF text (a ``robot_description``) for drawing; relative meshes from ``base``."""
    return yourdfpy.URDF.load(io.BytesIO(text.encode()), build_scene_graph=True,
                              load_meshes=True, build_collision_scene_graph=False,
                              load_collision_meshes=False,
                              filename_handler=partial(yourdfpy.filename_handler_magic,
                                                       dir=str(base)))


def _wxyz(xyzw: Sequence[float]) -> tuple[float, float, float, float]:
    x, y, z, w = xyzw
    return (float(w), float(x), float(y), float(z))


def _rotation(xyzw: Sequence[float]) -> FloatArray:
    """The rotation matrix of a unit quaternion (x, y, z, w)."""
    x, y, z, w = (float(v) for v in xyzw)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


Callback = Callable[[], None]
PostureCallback = Callable[[ShownPosture], None]
SettingsCallback = Callable[[dict[str, Any]], None]


def _ignore_settings(values: dict[str, Any]) -> None:
    return None


@dataclass
class PageCallbacks:
    """What the buttons ask the node to do (``apply_settings``: the suggester's parameters)."""

    select: PostureCallback
    more_like_this: PostureCallback
    suggest_again: Callback
    around_nominal: Callback
    apply_settings: SettingsCallback = _ignore_settings


@dataclass
class _Drawn:
    """One robot of the scene: its frame (the base pose) and its URDF drawing."""

    frame: Any
    urdf: ViserUrdf
    model: yourdfpy.URDF


class OperatorPage:
    """The viser server, its scene and its controls (module docstring)."""

    def __init__(self, urdf_path: Path, callbacks: PageCallbacks, host: str = '127.0.0.1',
                 port: int = 8080, token: str | None = None, shadows: bool = True) -> None:
        """Start the web server on ``host:port`` (the next free port if it is taken; 0: any).

        ``shadows``: the default lights cast shadows (off, a software renderer draws a frame in
        a fraction of the time: measured in headless Chromium, five screenshots of the page
        took 2.5 s instead of 19.5 s).

        With a ``token`` the page listens behind a :class:`~mpm_ros.ros.page_gate.TokenGate`
        on ``host:port`` (viser itself on 127.0.0.1, a free port): every request needs it.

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
        # The obstacles and support polygon drawn: a run's results (each anytime one too)
        # share them, and redrawing them makes every tab build their geometry again.
        self._shown_scene: tuple[Any, Any] | None = None
        self._obstacle_handles: list[Any] = []
        self._framed = False
        self._stepped = False  # the operator stepped through the result on screen
        self.token = token
        self._urdf_base = urdf_path.parent
        self._model_source = urdf_path.read_text()  # the URDF text drawn
        first = load_urdf(urdf_path)

        self.gate: TokenGate | None = None
        self.server = viser.ViserServer(host='127.0.0.1' if token else host,
                                        port=0 if token else port, label='mpm_ros operator',
                                        verbose=False)
        if token:
            try:
                self.gate = TokenGate(host, port, self.server.get_port(), token)
            except OSError:
                self.server.stop()
                raise
        scene = self.server.scene
        scene.set_up_direction('+z')
        scene.configure_default_lights(cast_shadow=shadows)
        self.server.initial_camera.fov = CAMERA_FOV_RAD
        self.server.initial_camera.position = CAMERA_POSITION
        self.server.initial_camera.look_at = CAMERA_LOOK_AT
        scene.add_grid('/ground', width=8.0, height=8.0, cell_size=0.25, section_size=1.0)
        self._support: Any = None
        self._drawn: dict[str, _Drawn] = {}
        self._labels = {name: scene.add_label(f'/labels/{name}', '', visible=False,
                                              anchor='bottom-center')
                        for name in ('suggestion', 'compare')}
        self.joint_names: tuple[str, ...] = ()
        self.model_text = ''
        self._build_robots([first, load_urdf(urdf_path), load_urdf(urdf_path)],
                           f'robot_config (`{urdf_path.name}`)')

        gui = self.server.gui
        gui.configure_theme(control_width='large', show_share_button=False)
        gui.add_markdown('**Posture suggestions**')
        self._status = gui.add_markdown('waiting for the posture suggester …')
        self._model = gui.add_markdown(self.model_text)
        self._current = gui.add_markdown('no suggestions yet')
        self._figures = gui.add_markdown('')
        self._stepper = gui.add_button_group('Suggestion', ('Previous', 'Next'),
                                             hint='or the arrow keys')
        self._select_button = gui.add_button(
            'Select', color='green', icon=viser.Icon.CHECK,
            hint='publish this posture on ~/selected_posture (Enter)')
        self._more_button = gui.add_button(
            'More like this', icon=viser.Icon.ZOOM_IN,
            hint="ask for this posture's neighbours (centre the next runs on it)")
        self._again_button = gui.add_button('Suggest again', icon=viser.Icon.REFRESH,
                                            hint='ask for new suggestions (same centre)')
        self._nominal_button = gui.add_button(
            'Around the nominal', icon=viser.Icon.HOME, color='gray',
            hint='sample around the nominal again and ask for suggestions')
        self._message = gui.add_markdown('')
        with gui.add_folder('Look before choosing', expand_by_default=True):
            self._view = gui.add_dropdown('View', VIEW_MODES, initial_value=VIEW_MODES[0],
                                          hint='the suggestion over the nominal (a blue '
                                          'ghost), beside another one, or alone')
            self._compare = gui.add_dropdown('Beside it', (NEXT_ONE, THE_NOMINAL),
                                             initial_value=NEXT_ONE, visible=False)
            self._frame_button = gui.add_button('Frame the robot', icon=viser.Icon.FOCUS_2,
                                                color='gray')
        tabs = gui.add_tab_group()
        with tabs.add_tab('Joint changes', viser.Icon.CHART_BAR):
            self._changes = gui.add_html('')
        with tabs.add_tab('Feet loads', viser.Icon.SHOE):
            self._feet = gui.add_html('')
        with tabs.add_tab('All suggestions', viser.Icon.LIST):
            self._table = gui.add_html('')
        with gui.add_folder('Settings of the suggester', expand_by_default=False):
            self._budget = gui.add_number('Time budget (s)', 2.0, step=0.1,
                                          hint="the suggester's time_budget")
            self._strategy = gui.add_dropdown('Strategy', STRATEGY_CHOICES,
                                              initial_value='mpm',
                                              hint="the suggester's strategy")
            self._weight = gui.add_number('Closeness weight', 0.0, step=10.0,
                                          hint='nominal_weight, (N·m)² per rad²: postures '
                                          'nearer the nominal')
            self._k = gui.add_number('Suggestions (k)', 8, step=1, hint='suggestions')
            self._apply = gui.add_button('Apply settings', icon=viser.Icon.DEVICE_FLOPPY)
            self._settings_message = gui.add_markdown('')
        with gui.add_folder('More about this posture', expand_by_default=False):
            self._more = gui.add_markdown('')
        self._stepper.on_click(
            lambda event: self.step(-1 if event.target.value == 'Previous' else 1))
        self._select_button.on_click(lambda _: self._select())
        self._more_button.on_click(lambda _: self._more_like_this())
        self._again_button.on_click(lambda _: self._callbacks.suggest_again())
        self._nominal_button.on_click(lambda _: self._callbacks.around_nominal())
        self._view.on_update(lambda _: self._view_changed())
        self._compare.on_update(lambda _: self._view_changed())
        self._frame_button.on_click(lambda _: self.frame())
        self._apply.on_click(lambda _: self._callbacks.apply_settings(self.settings()))
        for key, step in (('arrowleft', -1), ('arrowup', -1), ('arrowright', 1),
                          ('arrowdown', 1)):
            command = gui.add_command('Previous suggestion' if step < 0 else 'Next suggestion',
                                      hotkey=key)  # type: ignore[arg-type]
            command.on_trigger(partial(self._step_on_key, step))
        gui.add_command('Select this suggestion', hotkey='enter').on_trigger(
            lambda _: self._select())
        self.server.on_client_connect(self._frame_on_first_report)

    @property
    def url(self) -> str:
        """Where the page is served (with its token, when it has one)."""
        host = self.gate.host if self.gate is not None else self.server.get_host()
        port = self.gate.port if self.gate is not None else self.server.get_port()
        shown = '127.0.0.1' if host in ('0.0.0.0', '', '::') else host
        shown = f'[{shown}]' if ':' in shown else shown
        return f'http://{shown}:{port}/' + (f'?token={self.token}' if self.token else '')

    def stop(self) -> None:
        """Stop the web server (and its gate)."""
        if self.gate is not None:
            self.gate.stop()
        self.server.stop()

    # -- the robot model -----------------------------------------------------------------------

    def _build_robots(self, models: Sequence[yourdfpy.URDF], where: str) -> None:
        """Draw the suggestion, the nominal ghost and the robot beside it with these models."""
        with warnings.catch_warnings():
            # ViserUrdf removes each node, children after their parents: already gone.
            warnings.simplefilter('ignore', UserWarning)
            for drawn in self._drawn.values():
                drawn.urdf.remove()
        scene = self.server.scene
        self._drawn = {}
        for name, model in zip(('suggestion', 'nominal', 'compare'), models):
            frame = self._drawn[name].frame if name in self._drawn else \
                scene.add_frame(f'/{name}', show_axes=False, visible=False)
            self._drawn[name] = _Drawn(frame, ViserUrdf(
                self.server, model, root_node_name=f'/{name}',
                mesh_color_override=GHOST_RGBA if name == 'nominal' else None), model)
        self.joint_names = tuple(models[0].actuated_joint_names)
        name = models[0].robot.name if models[0].robot is not None else '?'
        self.model_text = (f'model: **{html.escape(str(name))}** ({len(self.joint_names)} '
                           f'joints) from {where}')

    def set_model(self, text: str, where: str) -> None:
        """Draw the robot from URDF ``text`` (the suggester's ``robot_description``).

        Relative mesh paths are resolved from the page's own URDF's folder.

        Raises:
            ValueError: the URDF cannot be loaded (the model drawn stays).

        """
        if text == self._model_source:
            with self._lock:
                self.model_text = self.model_text.split(' from ', 1)[0] + f' from {where}'
                self._model.content = self.model_text
            return
        try:
            models = [load_urdf_text(text, self._urdf_base) for _ in range(3)]
        except Exception as exc:  # noqa: BLE001 - yourdfpy and lxml raise many kinds
            raise ValueError(f'the robot_description cannot be drawn: {exc}') from exc
        with self._lock:
            self._model_source = text
            self._build_robots(models, where)
            self._model.content = self.model_text
            self._shown_scene = None
            self._framed = False
            self._render_scene()
            self._render_current()

    # -- what the node tells the page --------------------------------------------------------

    def show(self, result: ShownResult) -> None:
        """Show a new result from its cheapest suggestion (nearest, for neighbours).

        While a request runs its provisional results follow one another: once the operator has
        stepped to another suggestion, the posture on screen stays on screen when the next
        result still suggests it. The cameras frame the robot again at a request's first result
        and at its final one, each from the angle its tab looks from.
        """
        with self._lock:
            index = 0
            previous = self._result
            if previous is not None and previous.provisional and result.run == previous.run \
                    and previous.suggestions and self._stepped:
                kept = previous.suggestions[self._index].positions
                index = next((i for i, p in enumerate(result.suggestions)
                              if p.positions == kept), 0)
            else:
                self._stepped = False
            self._result = result
            self._index = index
            self._refresh_compare_options()
            self._render_scene()
            self._render_current()
            # A new request's first result, and its final one: the postures may stand taller
            # or wider than those framed (the operator's viewing angle is kept).
            if not self._framed or previous is None or result.run != previous.run or \
                    not result.provisional:
                self._frame_all(keep_angle=self._framed)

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

    def show_settings(self, values: Mapping[str, Any]) -> None:
        """Put the suggester's parameter values (by name) in the settings controls."""
        with self._lock:
            for name, handle, kind in (('time_budget', self._budget, float),
                                       ('nominal_weight', self._weight, float),
                                       ('suggestions', self._k, int)):
                if isinstance(values.get(name), (int, float)):
                    _set(handle, kind(values[name]))
            if values.get('strategy') in STRATEGY_CHOICES:
                _set(self._strategy, values['strategy'])

    def settings(self) -> dict[str, Any]:
        """The settings controls' values, as the suggester's parameters (name: value)."""
        return {'time_budget': float(self._budget.value), 'strategy': str(self._strategy.value),
                'nominal_weight': float(self._weight.value),
                'suggestions': int(round(float(self._k.value)))}

    def settings_answer(self, text: str) -> None:
        """Say how the suggester took the settings (accepted, or each refusal's reason)."""
        self._settings_message.content = text

    # -- controls ----------------------------------------------------------------------------

    def step(self, delta: int) -> None:
        """Show the next (+1) or previous (-1) suggestion, wrapping around."""
        with self._lock:
            result = self._result
            if result is None or not result.suggestions:
                self.say('no suggestions to step through yet')
                return
            self._index = (self._index + delta) % len(result.suggestions)
            self._stepped = True
            self._render_current()

    def press(self, control: str) -> None:
        """Do what a control of the page does, as if clicked (for scripts and tests).

        Args:
            control: 'previous', 'next', 'select', 'more', 'again', 'nominal', 'frame' or
                'apply'.

        """
        actions: dict[str, Callable[[], None]] = {
            'previous': lambda: self.step(-1), 'next': lambda: self.step(1),
            'select': self._select, 'more': self._more_like_this,
            'again': self._callbacks.suggest_again, 'nominal': self._callbacks.around_nominal,
            'frame': self.frame,
            'apply': lambda: self._callbacks.apply_settings(self.settings())}
        actions[control]()

    def texts(self) -> dict[str, str]:
        """The page's text lines as every browser shows them."""
        return {'status': self._status.content, 'current': self._current.content,
                'message': self._message.content, 'model': self._model.content,
                'settings': self._settings_message.content, 'changes': self._changes.content,
                'feet': self._feet.content}

    def set_view(self, mode: str, beside: str = NEXT_ONE) -> None:
        """Choose the view (one of :data:`VIEW_MODES`) and what stands beside the suggestion."""
        with self._lock:
            _set(self._view, mode)
            _set(self._compare, beside)
            self._view_changed()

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

    def _view_changed(self) -> None:
        with self._lock:
            self._compare.visible = self._view.value == 'side by side'
            self._render_current()
            self._frame_all()

    def _refresh_compare_options(self) -> None:
        result = self._result
        count = len(result.suggestions) if result is not None else 0
        options = (NEXT_ONE, THE_NOMINAL, *(f'suggestion {i + 1}' for i in range(count)))
        if self._compare.value not in options:
            _set(self._compare, NEXT_ONE)
        self._compare.options = options

    # -- the camera --------------------------------------------------------------------------

    def frame(self) -> None:
        """Point every tab's camera so that the robot fills most of the view's height.

        From the default angle (front right, above), whatever angle the tab had.
        """
        with self._lock:
            self._frame_all(keep_angle=False)

    def _shown_points(self) -> FloatArray | None:
        """Corners of the boxes around the robots drawn (world, m); None before a result."""
        points = []
        for drawn in self._drawn.values():
            if not drawn.frame.visible:
                continue
            bounds = drawn.model.scene.bounds if drawn.model.scene is not None else None
            if bounds is None:
                continue
            corners = box_corners(np.asarray(bounds[0]), np.asarray(bounds[1]))
            rotation = _rotation(_xyzw(drawn.frame.wxyz))
            points.append(corners @ rotation.T + np.asarray(drawn.frame.position))
        return np.vstack(points) if points else None

    def _frame_all(self, keep_angle: bool = False) -> None:
        points = self._shown_points()
        if points is None:
            return
        self._framed = True
        position, look_at = framing(points, CAMERA_FOV_RAD, *DEFAULT_VIEW_PX, panel_px=PANEL_PX)
        self.server.initial_camera.position = tuple(position)
        self.server.initial_camera.look_at = tuple(look_at)
        for client in self.server.get_clients().values():
            self._frame_client(client, points, keep_angle)

    def _frame_on_first_report(self, client: Any) -> None:
        """Frame a new tab once it has said how large its view is (its first camera report)."""
        framed = threading.Event()

        def first_report(_: Any) -> None:
            if not framed.is_set():
                framed.set()
                self._frame_client(client)
        client.camera.on_update(first_report)

    def _frame_client(self, client: Any, points: FloatArray | None = None,
                      keep_angle: bool = False) -> None:
        """One tab's camera, for its own size (a tab that has not reported one: the default).

        ``keep_angle``: seen from the direction the tab looks from now, not the default one.
        """
        with self._lock:
            points = points if points is not None else self._shown_points()
        if points is None:
            return
        direction: Sequence[float] | FloatArray = VIEW_DIRECTION
        try:
            size = (client.camera.image_width, client.camera.image_height)
            if keep_angle:
                direction = np.asarray(client.camera.position) - np.asarray(
                    client.camera.look_at)
        except AssertionError:  # the tab has not reported its camera yet
            size = DEFAULT_VIEW_PX
        if not all(size):
            size = DEFAULT_VIEW_PX
        if np.linalg.norm(np.cross(np.asarray(direction, dtype=float), (0.0, 0.0, 1.0))) < 1e-6:
            direction = VIEW_DIRECTION  # straight down (or up): no horizontal right
        position, look_at = framing(points, CAMERA_FOV_RAD, *size, panel_px=PANEL_PX,
                                    direction=direction)
        try:
            client.camera.fov = CAMERA_FOV_RAD
            client.camera.position = tuple(position)
            client.camera.look_at = tuple(look_at)
        except AssertionError:
            pass  # not reported yet: it starts from the initial camera, framed the same way

    # -- drawing -----------------------------------------------------------------------------

    def _configure(self, drawn: _Drawn, posture: ShownPosture, reference: Mapping[str, float],
                   offset: Sequence[float] | FloatArray = (0.0, 0.0, 0.0)) -> None:
        values = posture.joints()
        drawn.urdf.update_cfg(np.array([values.get(n, reference.get(n, 0.0))
                                        for n in self.joint_names]))
        drawn.frame.position = tuple(np.asarray(posture.base_position) + np.asarray(offset))
        drawn.frame.wxyz = _wxyz(posture.base_orientation_xyzw)
        drawn.frame.visible = True

    def _render_scene(self) -> None:
        """Obstacles and support polygon of the result (again only when they change)."""
        result = self._result
        if result is None:
            return
        shown = (result.obstacles, result.support_polygon)
        if shown == self._shown_scene:
            return
        self._shown_scene = shown
        scene = self.server.scene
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

    def _beside(self, result: ShownResult) -> tuple[ShownPosture | None, str]:
        """What stands beside the suggestion in the side-by-side view, and its label."""
        choice = self._compare.value
        if choice == THE_NOMINAL:
            return result.nominal, 'the nominal'
        if choice == NEXT_ONE:
            if len(result.suggestions) == 1:
                return result.nominal, 'the nominal'
            other = (self._index + 1) % len(result.suggestions)
        else:
            other = int(str(choice).rsplit(' ', 1)[1]) - 1
        if not 0 <= other < len(result.suggestions):
            return None, ''
        return result.suggestions[other], f'suggestion {other + 1}'

    def _render_robots(self, result: ShownResult, posture: ShownPosture) -> None:
        reference = result.nominal.joints() if result.nominal is not None else {}
        mode = self._view.value
        suggestion, ghost, compare = (self._drawn[n] for n in ('suggestion', 'nominal',
                                                               'compare'))
        self._configure(suggestion, posture, reference)
        ghost.frame.visible = compare.frame.visible = False
        for label in self._labels.values():
            label.visible = False
        if mode == 'over the nominal' and result.nominal is not None:
            self._configure(ghost, result.nominal, {})
        elif mode == 'side by side':
            other, text = self._beside(result)
            if other is None:
                return
            # Beside it as the camera sees it: along the view's horizontal right.
            right = np.cross(-np.asarray(VIEW_DIRECTION, dtype=float), (0.0, 0.0, 1.0))
            right /= np.linalg.norm(right)
            width = self._width(suggestion, right)
            self._configure(compare, other, reference)
            offset = right * ((width + self._width(compare, right)) / 2 + SIDE_BY_SIDE_GAP_M)
            self._configure(compare, other, reference, offset)
            top = float(self._shown_points_of(suggestion)[:, 2].max()) + 0.1
            for name, base, content in (
                    ('suggestion', posture.base_position,
                     f'suggestion {self._index + 1}'),
                    ('compare', np.asarray(other.base_position) + np.asarray(offset), text)):
                label = self._labels[name]
                label.text = content
                label.position = (float(base[0]), float(base[1]), top)
                label.visible = True

    def _shown_points_of(self, drawn: _Drawn) -> FloatArray:
        bounds = drawn.model.scene.bounds
        corners = box_corners(np.asarray(bounds[0]), np.asarray(bounds[1]))
        return corners @ _rotation(_xyzw(drawn.frame.wxyz)).T + np.asarray(drawn.frame.position)

    def _width(self, drawn: _Drawn, along: FloatArray) -> float:
        """The robot's extent along the unit vector ``along`` at its current posture, m."""
        extent = self._shown_points_of(drawn) @ along
        return float(extent.max() - extent.min())

    def _render_current(self) -> None:
        """The robot in the current suggestion, its details, the pictures and the table."""
        result = self._result
        if result is None:
            return
        if not result.suggestions:
            for drawn in self._drawn.values():
                drawn.frame.visible = False
            for label in self._labels.values():
                label.visible = False
            waiting = ' (searching …)' if result.provisional else ''
            settings = settings_text(result)
            self._current.content = f'**no suggestions**{waiting} ({result.outcome})' + (
                f'  \n<small>{html.escape(settings)}</small>' if settings else '')
            self._figures.content = self._changes.content = self._feet.content = ''
            self._more.content = ''
            self._table.content = ''
            return
        posture = result.suggestions[self._index]
        self._render_robots(result, posture)
        missing = [n for n in posture.joint_names if n not in self.joint_names]
        neighbours = result.settings.get('strategy') == 'local'
        centre = ' · neighbours of the chosen posture' if neighbours else \
            ' · sampled around a chosen posture' if result.explore_from else ''
        so_far = ' · **so far** (the run goes on)' if result.provisional else ''
        warning = ("  \n⚠ joints the page's model does not have: " + ', '.join(missing[:4])
                   if missing else '')
        settings = settings_text(result)
        self._current.content = (
            f'**Suggestion {self._index + 1} of {len(result.suggestions)}** · posture '
            f'#{posture.rank} of {result.postures} · run {result.run}{centre}{so_far}'
            + (f'  \n<small>{html.escape(settings)}</small>' if settings else '') + warning)
        self._figures.content = figures_markdown(posture, result.nominal)
        self._changes.content = joint_changes_svg(joint_changes(posture, result.nominal))
        details = posture.details.get('posture')
        feet = details.get('feet') if isinstance(details, Mapping) else None
        self._feet.content = feet_svg(feet, result.soles) if isinstance(feet, Sequence) else ''
        self._more.content = more_markdown(posture)
        self._table.content = suggestions_table(result, self._index, self._selected)


def _set(handle: Any, value: Any) -> None:
    """Set a control's value (what every tab shows; its update callbacks see no client)."""
    handle.value = value


def _xyzw(wxyz: Sequence[float]) -> tuple[float, float, float, float]:
    w, x, y, z = wxyz
    return (float(x), float(y), float(z), float(w))


__all__ = ['NEXT_ONE', 'THE_NOMINAL', 'VIEW_MODES', 'OperatorPage', 'PageCallbacks',
           'ShownPosture', 'ShownResult', 'assemble_anytime', 'assemble_result', 'changes_text',
           'figures_markdown', 'joint_changes', 'load_urdf', 'load_urdf_text', 'more_markdown',
           'settings_text', 'suggestions_table']
