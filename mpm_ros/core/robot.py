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

    [nominal]
    base_position = [0.0, 0.0, 1.0]      # floating base in the world, metres
    base_orientation_xyzw = [0.0, 0.0, 0.0, 1.0]
    [nominal.joints]                     # radians; joints not listed default to 0 (clamped)
    rl_knee_pitch = 0.3

    [collision]
    skip_pairs = [['torso', 'fl_hip_roll_link']]   # link-name pairs never checked

    [contact]                            # optional; these are the defaults
    friction = 0.5                       # Coulomb coefficient of the soles
    min_normal_force = 0.02              # each foot pushes with >= this share of the weight
"""

from __future__ import annotations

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
    MAX_URDF_BYTES,
    checked_file,
    read_user_text,
    resource_path,
    resource_search_dirs,
    size_text,
)
from mpm_ros.core.types import BASE_NQ, BASE_NV, BASE_ORIENTATION, BASE_POSITION, FloatArray

DEFAULT_CONFIG_NAME = 'warec1.toml'
# The meshes pinocchio loads: those of a link's collision and visual geometry.
MESH_ELEMENTS = ('link/collision/geometry/mesh', 'link/visual/geometry/mesh')


@dataclass(frozen=True)
class FootSpec:
    """A foot: its frame and the sole rectangle [x0, x1] × [y0, y1] in that frame (metres)."""

    frame: str
    sole_x: tuple[float, float]
    sole_y: tuple[float, float]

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
    """What is specific to one robot besides its URDF."""

    name: str
    urdf_path: Path
    feet: tuple[FootSpec, FootSpec]
    base_position: tuple[float, float, float]
    base_orientation_xyzw: tuple[float, float, float, float]
    nominal_joints: tuple[tuple[str, float], ...]
    skip_pairs: tuple[tuple[str, str], ...]
    config_path: Path | None = None
    contact: ContactSpec = ContactSpec()


def urdf_dir() -> Path:
    """Directory holding the shipped robot models (source tree or installed share)."""
    source = Path(__file__).resolve().parents[2] / 'urdf'
    if (source / DEFAULT_CONFIG_NAME).is_file():
        return source
    return Path(sys.prefix) / 'share' / 'mpm_ros' / 'urdf'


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
    feet = []
    for i, foot in enumerate(feet_data):
        if not isinstance(foot, dict) or not isinstance(foot.get('frame'), str):
            raise RobotModelError(f'robot config {path}: feet[{i}] needs a frame name')
        sole_x = _float_tuple(foot.get('sole_x'), 2, f'feet[{i}].sole_x')
        sole_y = _float_tuple(foot.get('sole_y'), 2, f'feet[{i}].sole_y')
        if sole_x[0] >= sole_x[1] or sole_y[0] >= sole_y[1]:
            raise RobotModelError(f'feet[{i}]: the sole rectangle must have min < max')
        feet.append(FootSpec(foot['frame'], (sole_x[0], sole_x[1]), (sole_y[0], sole_y[1])))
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
        skip_pairs=tuple((p[0], p[1]) for p in skip), config_path=path.resolve())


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


def _check_urdf_xml(text: str, where: str) -> ElementTree.Element:
    """Refuse XML that is not a URDF before pinocchio sees it (clearer errors, no crash)."""
    if len(text.encode()) > MAX_URDF_BYTES:
        raise RobotModelError(f'URDF {where} is larger than {MAX_URDF_BYTES // 2**20} MiB')
    try:
        root = ElementTree.fromstring(text)
    except ElementTree.ParseError as exc:
        raise RobotModelError(f'URDF {where} is not well-formed XML: {exc}') from exc
    if root.tag != 'robot':
        raise RobotModelError(f'URDF {where}: the root element is <{root.tag}>, not <robot>')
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
    return _with_checked_meshes(root, urdf_xml, [str(config.urdf_path.parent)], where)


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
        package_dirs = [str(config.urdf_path.parent)]
        try:
            self.model = pin.buildModelFromXML(urdf_xml, pin.JointModelFreeFlyer())
            self.collision_model = pin.buildGeomFromUrdfString(
                self.model, urdf_xml, pin.GeometryType.COLLISION, package_dirs=package_dirs)
            self.visual_model = pin.buildGeomFromUrdfString(
                self.model, urdf_xml, pin.GeometryType.VISUAL, package_dirs=package_dirs)
        except (RuntimeError, ValueError) as exc:
            raise RobotModelError(f'pinocchio cannot load URDF {where}: {exc}') from exc
        self.meshes_converted = _convexify_meshes(self.collision_model)
        model = self.model
        if model.nq - BASE_NQ != model.nv - BASE_NV:
            bad = [model.names[j] for j in range(2, model.njoints) if model.nqs[j] != 1]
            raise RobotModelError(
                f'URDF {where}: only 1-DoF actuated joints are supported; not: {", ".join(bad)}')
        self.joint_names: tuple[str, ...] = tuple(model.names[j] for j in range(2, model.njoints))
        self.lower: FloatArray = np.array(model.lowerPositionLimit[BASE_NQ:], dtype=float)
        self.upper: FloatArray = np.array(model.upperPositionLimit[BASE_NQ:], dtype=float)
        unlimited = ~(np.isfinite(self.lower) & np.isfinite(self.upper)) | \
            (self.lower >= self.upper)
        # URDF continuous/limitless joints: bound them to one turn so sampling is defined.
        self.lower[unlimited] = -math.pi
        self.upper[unlimited] = math.pi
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
        self.self_collision_pairs: tuple[tuple[int, int], ...] = self._self_pairs()
        self.joint_index = {name: i for i, name in enumerate(self.joint_names)}

    def _geom_link(self, geom: pin.GeometryObject) -> str:
        return str(self.model.frames[geom.parentFrame].name)

    def _self_pairs(self) -> tuple[tuple[int, int], ...]:
        """Robot-robot geometry pairs to check: not on one joint, not parent-child, not skipped."""
        model = self.model
        skip = {frozenset(p) for p in self.config.skip_pairs}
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
        for name, value in self.config.nominal_joints:
            if name not in self.joint_index:
                raise RobotModelError(choices_message('joint in [nominal.joints]', name,
                                                      self.joint_names))
            joints[self.joint_index[name]] = value
        q[BASE_NQ:] = np.clip(joints, self.lower, self.upper)
        return q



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
