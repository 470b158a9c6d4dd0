"""Robot models: a URDF in pinocchio with a floating base, coal geometry, and a small config.

The config holds what is specific to a robot: feet, sole rectangles, nominal posture, and the
collision pairs to skip.

A new robot needs a URDF and a TOML config beside it, no code. The config schema::

    [robot]
    name = 'WAREC-1'
    urdf = 'warec1.urdf'                 # relative to the config file

    [[feet]]                             # exactly two
    frame = 'rl_sole'                    # a frame of the URDF, z up when flat, origin on the sole
    sole_x = [-0.11, 0.11]               # sole rectangle in that frame, metres
    sole_y = [-0.05, 0.05]
    # or, without a sole frame in the URDF: a link and the sole frame's pose in it (metres,
    # radians, roll-pitch-yaw); the frame is added to the model as '<link>_sole' (or `frame`)
    # link = 'l_ankle_roll_link'
    # offset = { xyz = [0.03, 0.0, -0.035], rpy = [0.0, 0.0, 0.0] }

    [nominal]
    base_position = [0.0, 0.0, 1.0]      # floating base in the world, metres
    base_orientation_xyzw = [0.0, 0.0, 0.0, 1.0]
    # srdf_state = 'half_sitting'        # joints from this group_state of [collision] srdf;
                                         # without a base pose the base is then placed so the
                                         # soles lie flat on z = 0
    [nominal.joints]                     # radians; joints not listed default to 0 (clamped)
    rl_knee_pitch = 0.3

    [limits]                             # optional: [lower, upper] per joint (rad, or m for a
    neck_yaw = [-1.0, 1.0]               # prismatic joint), over the URDF's; required for a
                                         # joint whose URDF gives no limits; a continuous joint
                                         # not listed is bounded to [-pi, pi]

    [collision]
    skip_pairs = [['torso', 'fl_hip_roll_link']]   # link-name pairs never checked
    # srdf = 'robot.srdf'                # also skip its <disable_collisions> pairs

    [contact]                            # optional; these are the defaults
    friction = 0.5                       # Coulomb coefficient of the soles
    min_normal_force = 0.02              # each foot pushes with >= this share of the weight

Continuous joints are built as revolute joints bounded to ``[limits]`` (default
[-pi, pi], :data:`CONTINUOUS_RANGE`): the engine gives every joint one bounded coordinate
(sampling, perturbations and distances between postures are in radians within the bounds), and
one turn reaches every angle; only the seam at +-pi cannot be crossed by a local solve.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
import math
from pathlib import Path
import sys
import tomllib
from typing import Any
import xml.etree.ElementTree as ElementTree

import coal
import numpy as np
import pinocchio as pin

from mpm_ros.core.errors import RobotModelError, UnreadableFileError, choices_message
from mpm_ros.core.files import (
    MAX_CONFIG_BYTES,
    MAX_MESH_BYTES,
    MAX_ROBOT_MESH_BYTES,
    MAX_SRDF_BYTES,
    MAX_URDF_BYTES,
    checked_file,
    read_user_text,
    resource_path,
    resource_search_dirs,
    size_text,
)
from mpm_ros.core.types import BASE_NQ, BASE_NV, BASE_ORIENTATION, BASE_POSITION, FloatArray

DEFAULT_CONFIG_NAME = 'warec1.toml'
CONTINUOUS_RANGE = (-math.pi, math.pi)  # rad: a continuous joint's bounds unless [limits] says
SOLE_SUFFIX = '_sole'  # the sole frame added on a foot link: '<link>_sole' unless named
PACKAGE_DIR_LEVELS = 4  # package:// URIs resolve in the URDF's folder and this many above it
MOVABLE_JOINT_TYPES = ('revolute', 'continuous', 'prismatic')
# The meshes pinocchio loads: those of a link's collision and visual geometry.
MESH_ELEMENTS = ('link/collision/geometry/mesh', 'link/visual/geometry/mesh')


@dataclass(frozen=True)
class FootSpec:
    """A foot: its frame and the sole rectangle [x0, x1] × [y0, y1] in that frame (metres).

    With ``link``, the frame is not the URDF's: it is added to the model on that link, at
    ``offset_xyz`` (metres) and ``offset_rpy`` (radians, roll-pitch-yaw) in the link's frame.
    """

    frame: str
    sole_x: tuple[float, float]
    sole_y: tuple[float, float]
    link: str | None = None
    offset_xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    offset_rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def offset(self) -> pin.SE3:
        """The sole frame in the link's frame (identity for a URDF frame)."""
        return pin.SE3(pin.rpy.rpyToMatrix(*self.offset_rpy), np.array(self.offset_xyz))

    def corners(self) -> FloatArray:
        """Sole corners in the foot frame, 4 × 3, counter-clockwise."""
        (x0, x1), (y0, y1) = self.sole_x, self.sole_y
        return np.array([[x0, y0, 0.0], [x1, y0, 0.0], [x1, y1, 0.0], [x0, y1, 0.0]])


@dataclass(frozen=True)
class ContactSpec:
    """How the soles may push: friction coefficient and minimum normal force.

    Attributes:
        friction: Coulomb coefficient μ between the soles and the ground.
        min_normal_force: each foot's normal force is at least this share of the robot's
            weight.

    """

    friction: float = 0.5
    min_normal_force: float = 0.02


@dataclass(frozen=True)
class RobotConfig:
    """What is specific to one robot besides its URDF.

    ``joint_limits`` are the ``[limits]`` overrides (name, lower, upper); ``srdf_path`` and
    ``srdf_state`` the SRDF whose disabled pairs are skipped and the group state that gives the
    nominal joints; ``level_base``: the base is placed so the soles lie flat on z = 0 (an SRDF
    state without a base pose); ``package_dirs``: where ``package://`` URIs are looked up
    besides the URDF's folder and its parents.
    """

    name: str
    urdf_path: Path
    feet: tuple[FootSpec, FootSpec]
    base_position: tuple[float, float, float]
    base_orientation_xyzw: tuple[float, float, float, float]
    nominal_joints: tuple[tuple[str, float], ...]
    skip_pairs: tuple[tuple[str, str], ...]
    config_path: Path | None = None
    contact: ContactSpec = ContactSpec()
    joint_limits: tuple[tuple[str, float, float], ...] = ()
    srdf_path: Path | None = None
    srdf_state: str | None = None
    level_base: bool = False
    package_dirs: tuple[Path, ...] = ()


def urdf_dir() -> Path:
    """Directory holding the shipped robot models.

    The source tree's ``urdf/``; installed, ``share/mpm_ros/urdf`` of the prefix the package is
    installed in (a colcon install space, ``install/mpm_ros``, or a virtual environment), then
    of ``sys.prefix``.
    """
    packages = Path(__file__).resolve().parents[2]  # the source tree, or site-packages
    candidates = [packages / 'urdf']
    if packages.name in ('site-packages', 'dist-packages'):  # <prefix>/lib/pythonX.Y/...
        candidates.append(packages.parents[2] / 'share' / 'mpm_ros' / 'urdf')
    candidates.append(Path(sys.prefix) / 'share' / 'mpm_ros' / 'urdf')
    return next((c for c in candidates if (c / DEFAULT_CONFIG_NAME).is_file()), candidates[-1])


def default_config_path() -> Path:
    """Path of the default robot's (our WAREC-1's) config."""
    return urdf_dir() / DEFAULT_CONFIG_NAME


def _float_tuple(value: Any, size: int, where: str) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)) or len(value) != size:
        raise RobotModelError(f'{where} must be a list of {size} numbers, got {value!r}')
    try:
        numbers = tuple(float(v) for v in value)
    except (TypeError, ValueError) as exc:
        raise RobotModelError(f'{where} must be numbers, got {value!r}') from exc
    if not all(math.isfinite(v) for v in numbers):
        raise RobotModelError(f'{where} must be finite, got {value!r}')
    return numbers


def load_robot_config(path: str | Path, urdf_override: str | Path | None = None) -> RobotConfig:
    """Read a robot config (TOML, schema in the module docstring).

    Raises:
        RobotModelError: missing file, TOML syntax error, missing or malformed field.
        UnreadableFileError: a file the rules of :mod:`mpm_ros.core.files` refuse.

    """
    path = Path(path)
    text = read_user_text(path, 'robot config', MAX_CONFIG_BYTES)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise RobotModelError(f'robot config {path} is not valid TOML: {exc}') from exc
    try:
        robot = data['robot']
        feet_data = data['feet']
        nominal = data.get('nominal', {})
    except KeyError as exc:
        raise RobotModelError(f'robot config {path} misses the [{exc.args[0]}] section') from exc
    if not isinstance(feet_data, list) or len(feet_data) != 2:
        raise RobotModelError(f'robot config {path} must list exactly two [[feet]]')
    feet = [_foot(foot, i, path) for i, foot in enumerate(feet_data)]
    if feet[0].frame == feet[1].frame:
        raise RobotModelError(f'robot config {path}: both feet use the frame {feet[0].frame!r}')
    if urdf_override is not None:
        urdf_path = Path(urdf_override)
    else:
        if not isinstance(robot.get('urdf'), str):
            raise RobotModelError(f'robot config {path}: [robot] needs urdf = "<file>"')
        urdf_path = (path.parent / robot['urdf']).resolve()
    joints = nominal.get('joints', {})
    if not isinstance(joints, dict):
        raise RobotModelError(f'robot config {path}: [nominal.joints] must be a table')
    nominal_joints = []
    for name, value in joints.items():
        (number,) = _float_tuple([value], 1, f'nominal.joints.{name}')
        nominal_joints.append((str(name), number))
    skip = data.get('collision', {}).get('skip_pairs', [])
    if not all(isinstance(p, list) and len(p) == 2 and all(isinstance(n, str) for n in p)
               for p in skip):
        raise RobotModelError(f'robot config {path}: skip_pairs must be [[link, link], ...]')
    srdf_path, srdf_state = _srdf_settings(data, nominal, path)
    position = _float_tuple(nominal.get('base_position', [0.0, 0.0, 0.0]), 3,
                            'nominal.base_position')
    orientation = _float_tuple(nominal.get('base_orientation_xyzw', [0.0, 0.0, 0.0, 1.0]), 4,
                               'nominal.base_orientation_xyzw')
    if abs(np.linalg.norm(orientation) - 1.0) > 1e-3:
        raise RobotModelError('nominal.base_orientation_xyzw must be a unit quaternion')
    return RobotConfig(
        name=str(robot.get('name', path.stem)), urdf_path=urdf_path,
        contact=_contact(data.get('contact', {}), path),
        feet=(feet[0], feet[1]),
        base_position=(position[0], position[1], position[2]),
        base_orientation_xyzw=(orientation[0], orientation[1], orientation[2], orientation[3]),
        nominal_joints=tuple(nominal_joints),
        skip_pairs=tuple((p[0], p[1]) for p in skip), config_path=path.resolve(),
        joint_limits=_joint_limits(data.get('limits', {}), path),
        srdf_path=srdf_path, srdf_state=srdf_state,
        level_base=srdf_state is not None and 'base_position' not in nominal
        and 'base_orientation_xyzw' not in nominal,
        package_dirs=_package_dirs(robot.get('package_dirs', []), path))


def _foot(foot: Any, i: int, path: Path) -> FootSpec:
    """One [[feet]] entry: a URDF frame, or a link and the sole frame's offset in it."""
    if not isinstance(foot, dict):
        raise RobotModelError(f'robot config {path}: feet[{i}] must be a table')
    unknown = sorted(set(foot) - {'frame', 'link', 'offset', 'sole_x', 'sole_y'})
    if unknown:
        raise RobotModelError(choices_message(f'key in feet[{i}]', unknown[0],
                                              ('frame', 'link', 'offset', 'sole_x', 'sole_y')))
    link = foot.get('link')
    if link is not None and not isinstance(link, str):
        raise RobotModelError(f'robot config {path}: feet[{i}].link must be a link name')
    frame = foot.get('frame', None if link is None else link + SOLE_SUFFIX)
    if not isinstance(frame, str):
        raise RobotModelError(f"robot config {path}: feet[{i}] needs a frame = '<URDF frame>' "
                              "or a link = '<URDF link>' (with an offset)")
    offset = foot.get('offset', {})
    if link is None and 'offset' in foot:
        raise RobotModelError(f'robot config {path}: feet[{i}].offset needs a link (the '
                              'offset places the sole frame in that link)')
    if not isinstance(offset, dict) or set(offset) - {'xyz', 'rpy'}:
        raise RobotModelError(f'robot config {path}: feet[{i}].offset must be '
                              '{ xyz = [x, y, z], rpy = [roll, pitch, yaw] }')
    xyz = _float_tuple(offset.get('xyz', [0.0, 0.0, 0.0]), 3, f'feet[{i}].offset.xyz')
    rpy = _float_tuple(offset.get('rpy', [0.0, 0.0, 0.0]), 3, f'feet[{i}].offset.rpy')
    sole_x = _float_tuple(foot.get('sole_x'), 2, f'feet[{i}].sole_x')
    sole_y = _float_tuple(foot.get('sole_y'), 2, f'feet[{i}].sole_y')
    if sole_x[0] >= sole_x[1] or sole_y[0] >= sole_y[1]:
        raise RobotModelError(f'feet[{i}]: the sole rectangle must have min < max')
    return FootSpec(frame, (sole_x[0], sole_x[1]), (sole_y[0], sole_y[1]), link,
                    (xyz[0], xyz[1], xyz[2]), (rpy[0], rpy[1], rpy[2]))


def _joint_limits(section: Any, path: Path) -> tuple[tuple[str, float, float], ...]:
    """The [limits] table: joint = [lower, upper] (rad, or m for a prismatic joint)."""
    if not isinstance(section, dict):
        raise RobotModelError(f'robot config {path}: [limits] must be a table of '
                              'joint = [lower, upper]')
    limits = []
    for name, value in section.items():
        lower, upper = _float_tuple(value, 2, f'limits.{name}')
        if lower >= upper:
            raise RobotModelError(f'limits.{name} must have lower < upper, got {value!r}')
        limits.append((str(name), lower, upper))
    return tuple(limits)


def _srdf_settings(data: dict[str, Any], nominal: Any,
                   path: Path) -> tuple[Path | None, str | None]:
    """[collision] srdf (relative to the config) and [nominal] srdf_state."""
    collision = data.get('collision', {})
    srdf = collision.get('srdf') if isinstance(collision, dict) else None
    if srdf is not None and not isinstance(srdf, str):
        raise RobotModelError(f'robot config {path}: [collision] srdf must be a file name')
    state = nominal.get('srdf_state') if isinstance(nominal, dict) else None
    if state is not None and not isinstance(state, str):
        raise RobotModelError(f'robot config {path}: [nominal] srdf_state must be the name of '
                              'a group_state of the SRDF')
    if state is not None and srdf is None:
        raise RobotModelError(f"robot config {path}: [nominal] srdf_state needs [collision] "
                              "srdf = '<file.srdf>'")
    return ((path.parent / srdf).resolve() if srdf is not None else None), state


def _package_dirs(value: Any, path: Path) -> tuple[Path, ...]:
    """[robot] package_dirs: folders holding the packages of ``package://`` URIs."""
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise RobotModelError(f'robot config {path}: [robot] package_dirs must be a list of '
                              'folders')
    return tuple((path.parent / v).resolve() for v in value)


def _contact(section: Any, path: Path) -> ContactSpec:
    """The [contact] section (friction in [0, 5], min_normal_force share in [0, 0.5))."""
    if not isinstance(section, dict):
        raise RobotModelError(f'robot config {path}: [contact] must be a table')
    unknown = sorted(set(section) - {'friction', 'min_normal_force'})
    if unknown:
        raise RobotModelError(choices_message('key in [contact]', unknown[0],
                                              ('friction', 'min_normal_force')))
    defaults = ContactSpec()
    (friction,) = _float_tuple([section.get('friction', defaults.friction)], 1,
                               'contact.friction')
    (share,) = _float_tuple([section.get('min_normal_force', defaults.min_normal_force)], 1,
                            'contact.min_normal_force')
    if not 0.0 <= friction <= 5.0:
        raise RobotModelError(f'contact.friction must be in [0, 5], got {friction}')
    if not 0.0 <= share < 0.5:
        raise RobotModelError(f'contact.min_normal_force must be a share of the weight in '
                              f'[0, 0.5), got {share}')
    return ContactSpec(friction, share)


def _robot_root(text: str, kind: str, where: str) -> ElementTree.Element:
    """The <robot> element of URDF or SRDF text; RobotModelError naming what is wrong."""
    try:
        root = ElementTree.fromstring(text)
    except ElementTree.ParseError as exc:
        raise RobotModelError(f'{kind} {where} is not well-formed XML: {exc}') from exc
    if root.tag != 'robot':
        raise RobotModelError(f'{kind} {where}: the root element is <{root.tag}>, not <robot>')
    return root


def _check_urdf_xml(text: str, where: str) -> ElementTree.Element:
    """Refuse XML that is not a URDF before pinocchio sees it (clearer errors, no crash)."""
    if len(text.encode()) > MAX_URDF_BYTES:
        raise RobotModelError(f'URDF {where} is larger than {MAX_URDF_BYTES // 2**20} MiB')
    root = _robot_root(text, 'URDF', where)
    if root.find('link') is None:
        raise RobotModelError(f'URDF {where} has no <link>')
    return root


def _with_checked_meshes(root: ElementTree.Element, text: str, package_dirs: list[str],
                         where: str) -> str:
    """The URDF with each mesh named by the file checked for it (before pinocchio reads any).

    Each mesh is found as pinocchio would find it and checked by the rules of
    :mod:`mpm_ros.core.files` (a regular file within :data:`MAX_MESH_BYTES`, every reference
    together within :data:`MAX_ROBOT_MESH_BYTES`); it is then named by its resolved path, so
    pinocchio reads the file that was checked.

    Raises:
        RobotModelError: a mesh not found, or refused (the message names it and the rule).

    """
    meshes = [m for pattern in MESH_ELEMENTS for m in root.findall(pattern)]
    if not meshes:
        return text
    search_dirs = resource_search_dirs(package_dirs)
    total = 0
    for mesh in meshes:
        filename = mesh.get('filename', '')
        try:
            found = resource_path(filename, search_dirs)
            if found is None:
                raise RobotModelError(f'mesh {filename[:200]!r} not found (looked in '
                                      f'{", ".join(search_dirs)})')
            resolved, size = checked_file(found, 'mesh', MAX_MESH_BYTES)
        except UnreadableFileError as exc:
            raise UnreadableFileError(f'URDF {where}: {exc}') from exc
        except RobotModelError as exc:
            raise RobotModelError(f'URDF {where}: {exc}') from exc
        total += size
        if total > MAX_ROBOT_MESH_BYTES:
            raise UnreadableFileError(
                f'URDF {where} refused: its meshes add up to more than the '
                f'{size_text(MAX_ROBOT_MESH_BYTES)} limit of a robot (at {filename[:200]!r})')
        mesh.set('filename', str(resolved))
    return ElementTree.tostring(root, encoding='unicode')


def bounded_joints_urdf(text: str, limits: Sequence[tuple[str, float, float]], where: str,
                        config: Path | None = None) -> tuple[str, tuple[str, ...]]:
    """The URDF with every continuous joint a bounded revolute one and ``limits`` applied.

    Continuous joints get their ``limits`` entry or :data:`CONTINUOUS_RANGE`; any other joint
    named in ``limits`` gets those bounds instead of the URDF's. The text is returned unchanged
    when there is nothing to rewrite. Also returns the continuous joints bounded by default.

    Raises:
        RobotModelError: a revolute or prismatic joint without position limits (or with an
            empty range) that ``limits`` does not bound (the message names the config line
            that fixes it), or a ``limits`` entry naming no movable joint.

    """
    root = ElementTree.fromstring(text)
    joints = {j.get('name', ''): j for j in root.iter('joint')
              if j.get('type') in MOVABLE_JOINT_TYPES}
    bounds = {name: (lower, upper) for name, lower, upper in limits}
    for name in bounds:
        if name not in joints:
            raise RobotModelError(choices_message('joint in [limits]', name, joints))
    defaulted = []
    changed = False
    for name, joint in joints.items():
        kind = joint.get('type')
        limit = joint.find('limit')
        if name in bounds:
            lower, upper = bounds[name]
        elif kind == 'continuous':
            lower, upper = CONTINUOUS_RANGE
            defaulted.append(name)
        elif _has_range(joint):
            continue
        else:
            unit = 'm' if kind == 'prismatic' else 'rad'
            raise RobotModelError(
                f'URDF {where}: joint {name!r} ({kind}) has no position limits; bound it with '
                f'the line  {name} = [lower, upper]  ({unit}) under [limits] in '
                f'{config if config is not None else "the robot config"}')
        if limit is None:
            # No effort or velocity given: 0, which the project reads as "no effort limit".
            limit = ElementTree.SubElement(joint, 'limit', effort='0', velocity='0')
        joint.set('type', 'revolute' if kind == 'continuous' else str(kind))
        limit.set('lower', repr(lower))
        limit.set('upper', repr(upper))
        changed = True
    if not changed:
        return text, ()
    return ElementTree.tostring(root, encoding='unicode'), tuple(defaulted)


def _has_range(joint: ElementTree.Element) -> bool:
    """The URDF joint's <limit> gives lower < upper (continuous joints have none)."""
    limit = joint.find('limit')
    if joint.get('type') == 'continuous' or limit is None:
        return False
    try:
        return float(limit.get('lower', 'nan')) < float(limit.get('upper', 'nan'))
    except ValueError:
        return False


def joints_without_limits(text: str) -> tuple[tuple[str, str], ...]:
    """(name, type) of the revolute and prismatic joints of URDF text with no position range."""
    root = ElementTree.fromstring(text)
    return tuple((str(j.get('name')), str(j.get('type'))) for j in root.iter('joint')
                 if j.get('type') in ('revolute', 'prismatic') and not _has_range(j))


def read_srdf(path: Path) -> str:
    """The text of an SRDF file (the one place an SRDF is read), under the files' rules.

    Raises:
        RobotModelError: missing, not a regular file, not UTF-8 or larger than MAX_SRDF_BYTES.

    """
    return read_user_text(path, 'SRDF', MAX_SRDF_BYTES)


@dataclass(frozen=True)
class Srdf:
    """What the project takes from an SRDF: disabled collision pairs and group states.

    Attributes:
        disabled_pairs: (link, link) of every ``<disable_collisions>``.
        states: each ``<group_state>``'s name -> ((joint, value), ...) of its one-value joints
            (multi-value ones, a floating root, are left out: the base is placed instead).

    """

    disabled_pairs: tuple[tuple[str, str], ...]
    states: Mapping[str, tuple[tuple[str, float], ...]]


def parse_srdf(text: str, where: str) -> Srdf:
    """Read the disabled pairs and group states of SRDF text.

    Raises:
        RobotModelError: not well-formed XML, not a <robot>, a malformed entry.

    """
    root = _robot_root(text, 'SRDF', where)
    pairs = []
    for entry in root.iter('disable_collisions'):
        first, second = entry.get('link1'), entry.get('link2')
        if not first or not second:
            raise RobotModelError(f'SRDF {where}: a <disable_collisions> lacks link1 or link2')
        pairs.append((first, second))
    states: dict[str, tuple[tuple[str, float], ...]] = {}
    for state in root.iter('group_state'):
        values = []
        for joint in state.iter('joint'):
            numbers = (joint.get('value') or '').split()
            if len(numbers) != 1:
                continue
            try:
                value = float(numbers[0])
            except ValueError as exc:
                raise RobotModelError(f'SRDF {where}: group_state {state.get("name")!r} gives '
                                      f'joint {joint.get("name")!r} the value '
                                      f'{numbers[0]!r}') from exc
            values.append((str(joint.get('name')), value))
        states[str(state.get('name'))] = tuple(values)
    return Srdf(tuple(pairs), states)


def add_sole_frames(model: pin.Model, feet: Sequence[FootSpec]) -> None:
    """Add the sole frame of every foot given by a link (and offset) to ``model``.

    Raises:
        RobotModelError: an unknown link (the message lists them), or a frame of that name
            already in the model.

    """
    links = [f.name for f in model.frames if f.type == pin.FrameType.BODY]
    for foot in feet:
        if foot.link is None:
            continue
        if not model.existFrame(foot.link, pin.FrameType.BODY):
            raise RobotModelError(choices_message('foot link', foot.link, links))
        if model.existFrame(foot.frame):
            raise RobotModelError(
                f'the URDF already has a frame {foot.frame!r}: use it (feet frame = '
                f"'{foot.frame}', no link) or name the new sole frame otherwise (frame = ...)")
        parent = model.getFrameId(foot.link, pin.FrameType.BODY)
        body = model.frames[parent]
        model.addFrame(pin.Frame(foot.frame, body.parentJoint, parent,
                                 body.placement * foot.offset(), pin.FrameType.OP_FRAME))


def package_dirs(config: RobotConfig) -> list[str]:
    """Where ``package://`` URIs are resolved: the config's, the URDF's folder and its parents."""
    folder = config.urdf_path.parent
    return [str(d) for d in config.package_dirs] + \
        [str(folder)] + [str(p) for p in folder.parents][:PACKAGE_DIR_LEVELS]


def level_on_soles(model: pin.Model, q: FloatArray, feet: Sequence[int],
                   xy: Sequence[float] = (0.0, 0.0)) -> FloatArray:
    """The configuration q with its base placed so the soles lie flat on z = 0, over ``xy``.

    The base turns by the smallest rotation that makes the mean of the soles' z axes vertical,
    then moves so that the soles' mean height is 0 and the base is over ``xy`` (m).
    """
    data = model.createData()
    out = np.array(q, dtype=float)
    pin.framesForwardKinematics(model, data, out)
    up = np.mean([data.oMf[f].rotation[:, 2] for f in feet], axis=0)
    up /= np.linalg.norm(up)
    axis = np.cross(up, [0.0, 0.0, 1.0])
    angle = math.atan2(float(np.linalg.norm(axis)), float(up[2]))
    turn = pin.exp3(axis / np.linalg.norm(axis) * angle) if np.linalg.norm(axis) > 1e-12 \
        else np.eye(3)
    base = pin.XYZQUATToSE3(out[:BASE_NQ])
    base.rotation = turn @ base.rotation
    out[:BASE_NQ] = pin.SE3ToXYZQUAT(base)
    pin.framesForwardKinematics(model, data, out)
    height = float(np.mean([data.oMf[f].translation[2] for f in feet]))
    out[0], out[1] = xy[0], xy[1]
    out[2] -= height
    return out


def _convexify_meshes(geom_model: pin.GeometryModel) -> int:
    """Replace every mesh geometry by its convex hull; returns how many were converted.

    ``buildConvexRepresentation`` alone only wraps the raw mesh as if it were convex (wrong
    distances), so a true hull is built with qhull.
    """
    converted = 0
    for geom in geom_model.geometryObjects:
        mesh = geom.geometry
        if isinstance(mesh, coal.BVHModelBase):
            mesh.buildConvexHull(False, 'Qt')
            geom.geometry = mesh.convex
            converted += 1
    return converted


def checked_urdf(config: RobotConfig, urdf_xml: str | None = None) -> str:
    """The URDF to hand pinocchio: read under the files' rules, checked, meshes checked.

    ``urdf_xml`` (e.g. a robot_description) replaces the file ``config.urdf_path``; its meshes
    are looked for beside that file all the same.

    Raises:
        RobotModelError: the URDF or a mesh is refused (the message names it and the rule).

    """
    where = '<robot_description>' if urdf_xml is not None else str(config.urdf_path)
    if urdf_xml is None:
        urdf_xml = read_user_text(config.urdf_path, 'URDF', MAX_URDF_BYTES)
    root = _check_urdf_xml(urdf_xml, where)
    return _with_checked_meshes(root, urdf_xml, package_dirs(config), where)


class RobotModel:
    """A floating-base robot: pinocchio model, collision geometry, actuated joints, feet.

    Every actuated joint must have one configuration coordinate (revolute or prismatic); the
    floating base occupies q[:BASE_NQ] (position, quaternion xyzw) and v[:BASE_NV].
    """

    def __init__(self, config: RobotConfig, urdf_xml: str | None = None) -> None:
        """Load the URDF (from ``config.urdf_path`` unless ``urdf_xml`` is given).

        Raises:
            RobotModelError: unreadable or malformed URDF, unsupported joints, unknown frames.

        """
        self.config = config
        where = '<robot_description>' if urdf_xml is not None else str(config.urdf_path)
        urdf_xml = checked_urdf(config, urdf_xml)
        urdf_xml, self.continuous_defaulted = bounded_joints_urdf(
            urdf_xml, config.joint_limits, where, config.config_path)
        self.model, self.collision_model, self.visual_model = build_models(
            urdf_xml, package_dirs(config), where)
        self.meshes_converted = _convexify_meshes(self.collision_model)
        model = self.model
        add_sole_frames(model, config.feet)
        self.srdf = parse_srdf(read_srdf(config.srdf_path), str(config.srdf_path)) \
            if config.srdf_path is not None else None
        if model.nq - BASE_NQ != model.nv - BASE_NV:
            bad = [model.names[j] for j in range(2, model.njoints) if model.nqs[j] != 1]
            raise RobotModelError(
                f'URDF {where}: only 1-DoF actuated joints are supported; not: {", ".join(bad)}')
        self.joint_names: tuple[str, ...] = tuple(model.names[j] for j in range(2, model.njoints))
        # Every joint is bounded: bounded_joints_urdf refused or bounded the others.
        self.lower: FloatArray = np.array(model.lowerPositionLimit[BASE_NQ:], dtype=float)
        self.upper: FloatArray = np.array(model.upperPositionLimit[BASE_NQ:], dtype=float)
        self.total_mass = float(pin.computeTotalMass(model))
        # The URDF's <limit effort>, N·m per actuated joint (0 where the URDF gives none).
        self.effort_limits: FloatArray = np.array(model.effortLimit[BASE_NV:], dtype=float)
        frame_names = [f.name for f in model.frames]
        self.foot_frame_ids: tuple[int, int] = (0, 0)
        ids = []
        for foot in config.feet:
            if not model.existFrame(foot.frame):
                raise RobotModelError(choices_message('foot frame', foot.frame, frame_names))
            ids.append(model.getFrameId(foot.frame))
        self.foot_frame_ids = (ids[0], ids[1])
        link_names = {f.name for f in model.frames if f.type == pin.FrameType.BODY}
        for pair in config.skip_pairs:
            for link in pair:
                if link not in link_names:
                    raise RobotModelError(choices_message('link in skip_pairs', link, link_names))
        self.skip_pairs = config.skip_pairs + self._srdf_pairs(link_names)
        self.self_collision_pairs: tuple[tuple[int, int], ...] = self._self_pairs()
        self.joint_index = {name: i for i, name in enumerate(self.joint_names)}
        self.srdf_joints = self._srdf_state()

    def _srdf_pairs(self, link_names: set[str]) -> tuple[tuple[str, str], ...]:
        """The SRDF's disabled pairs (none without an SRDF)."""
        if self.srdf is None:
            return ()
        for pair in self.srdf.disabled_pairs:
            for link in pair:
                if link not in link_names:
                    raise RobotModelError(choices_message(
                        f'link in the disable_collisions of {self.config.srdf_path}', link,
                        link_names))
        return self.srdf.disabled_pairs

    def _srdf_state(self) -> tuple[tuple[str, float], ...]:
        """The joints of the config's srdf_state (none without one)."""
        state = self.config.srdf_state
        if state is None or self.srdf is None:
            return ()
        if state not in self.srdf.states:
            raise RobotModelError(choices_message(
                f'group_state of {self.config.srdf_path}', state, self.srdf.states))
        values = self.srdf.states[state]
        for name, _ in values:
            if name not in self.joint_names:
                raise RobotModelError(choices_message(
                    f'joint in group_state {state!r} of {self.config.srdf_path}', name,
                    self.joint_names))
        return values

    def _geom_link(self, geom: pin.GeometryObject) -> str:
        return str(self.model.frames[geom.parentFrame].name)

    def _self_pairs(self) -> tuple[tuple[int, int], ...]:
        """Robot-robot geometry pairs to check: not on one joint, not parent-child, not skipped."""
        model = self.model
        skip = {frozenset(p) for p in self.skip_pairs}
        geoms = self.collision_model.geometryObjects
        pairs = []
        for a in range(len(geoms)):
            for b in range(a + 1, len(geoms)):
                ja, jb = geoms[a].parentJoint, geoms[b].parentJoint
                if ja == jb or model.parents[ja] == jb or model.parents[jb] == ja:
                    continue
                if frozenset((self._geom_link(geoms[a]), self._geom_link(geoms[b]))) in skip:
                    continue
                pairs.append((a, b))
        return tuple(pairs)

    def nominal_configuration(self) -> FloatArray:
        """The config's nominal q (nq): base pose and joints, unlisted joints at 0, clamped."""
        q = np.zeros(self.model.nq)
        q[BASE_POSITION] = self.config.base_position
        q[BASE_ORIENTATION] = self.config.base_orientation_xyzw
        joints = np.clip(np.zeros(len(self.joint_names)), self.lower, self.upper)
        for name, value in self.srdf_joints:
            joints[self.joint_index[name]] = value
        for name, value in self.config.nominal_joints:
            if name not in self.joint_index:
                raise RobotModelError(choices_message('joint in [nominal.joints]', name,
                                                      self.joint_names))
            joints[self.joint_index[name]] = value
        q[BASE_NQ:] = np.clip(joints, self.lower, self.upper)
        if self.config.level_base:
            q = level_on_soles(self.model, q, self.foot_frame_ids, self.config.base_position[:2])
        return q


# Meshes read once per process: a robot's visual and collision shapes are often the same
# files, and mpm-config loads a robot more than once (a dense STL takes seconds to parse).
_MESH_LOADER = coal.CachedMeshLoader()


def build_models(urdf_xml: str, package_dirs: Sequence[str],
                 where: str) -> tuple[pin.Model, pin.GeometryModel, pin.GeometryModel]:
    """The floating-base model, collision and visual geometry of URDF text (pinocchio).

    Raises:
        RobotModelError: pinocchio refuses the URDF or a mesh does not load (one line).

    """
    try:
        model = pin.buildModelFromXML(urdf_xml, pin.JointModelFreeFlyer())
        collision = pin.buildGeomFromUrdfString(model, urdf_xml, pin.GeometryType.COLLISION,
                                                package_dirs=list(package_dirs),
                                                mesh_loader=_MESH_LOADER)
        visual = pin.buildGeomFromUrdfString(model, urdf_xml, pin.GeometryType.VISUAL,
                                             package_dirs=list(package_dirs),
                                             mesh_loader=_MESH_LOADER)
    except (RuntimeError, ValueError) as exc:
        message = ' '.join(str(exc).split())
        raise RobotModelError(f'pinocchio cannot load URDF {where}: {message}') from exc
    return model, collision, visual


def check_robot(config_path: str, urdf_path: str | None = None,
                urdf_xml: str | None = None) -> str:
    """Load a robot and its nominal posture to check them; says which robot it is.

    What :func:`~mpm_ros.core.isolation.call_in_child` runs before a node loads a robot itself
    (a model cannot be sent between processes; the verdict can).

    Raises:
        RobotModelError: the robot cannot be used (the reason).

    """
    robot = RobotModel(load_robot_config(config_path, urdf_override=urdf_path), urdf_xml=urdf_xml)
    robot.nominal_configuration()
    return f'{robot.config.name}, {len(robot.joint_names)} joints'
