"""Gallery pictures: postures drawn from the robot's geometry, in a grid of labelled panels.

Headless by construction: a bare matplotlib ``Figure`` on the Agg canvas (no pyplot, no display,
no GPU); a 14-panel gallery takes about 1.5 s. Every panel shows one configuration from the same
three-quarter view (orthographic, from the robot's front right, :data:`VIEW_AZIMUTH_DEG` and
:data:`VIEW_ELEVATION_DEG`) with the same scale and limits, so panels compare at a glance:

* the robot's visual geometry (boxes, cylinders, spheres; meshes from their triangles, convex
  hulls from their faces, anything else as its bounding box), flat-shaded with a Lambert light
  and drawn back to front (painter's algorithm, large faces cut in cells so the order is right);
* the ground tile with a 0.2 m grid, the robot's shadow, the support polygon of the feet (green)
  and the ground projection of the centre of mass (black dot);
* the obstacles, semi-transparent blue (:data:`OBSTACLE_RGBA`) with darker outlines: what is
  behind them shows through tinted, what is in front is drawn over them.

Each panel is :data:`PANEL_WIDTH_PX` x :data:`PANEL_HEIGHT_PX` pixels (the label in its top
:data:`TITLE_PX`), so a gallery of ``rows x columns`` panels is exactly
``columns * PANEL_WIDTH_PX`` wide and ``rows * PANEL_HEIGHT_PX`` high; unused cells of the last
row stay white. :func:`render_result` puts the nominal posture and the local maximum (tinted
reference panels) before the minima, labelled ``#rank  cost (N·m)²``. :func:`configuration`
rebuilds a full q from joint values (e.g. ROS messages) for :func:`render_postures`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
import math
from pathlib import Path

import coal
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.figure import Figure
from matplotlib.patches import Polygon, Rectangle
import numpy as np
import numpy.typing as npt
import pinocchio as pin

from mpm_ros.core.obstacles import Obstacle
from mpm_ros.core.problem import PostureProblem
from mpm_ros.core.search import RunResult
from mpm_ros.core.shapes import PlacedShapes, local_box
from mpm_ros.core.types import BASE_NQ, BASE_ORIENTATION, BASE_POSITION, FloatArray

# Drawing items in order: polygons (screen), face colours, edge colours, edge widths.
_Layer = tuple[list[FloatArray], FloatArray, FloatArray, FloatArray]

PANEL_WIDTH_PX = 320
PANEL_HEIGHT_PX = 400
DPI = 100
TITLE_PX = 44
VIEW_AZIMUTH_DEG = -38.0
VIEW_ELEVATION_DEG = 18.0
OBSTACLE_RGBA = (0.16, 0.45, 0.95, 0.32)
OBSTACLE_EDGE_RGBA = (0.10, 0.30, 0.75, 0.75)
SUPPORT_RGBA = (0.20, 0.65, 0.25, 0.45)
GROUND_RGB = (0.90, 0.90, 0.88)
REFERENCE_BACKGROUNDS = ((0.91, 0.95, 1.0), (1.0, 0.93, 0.91))
GROUND_EDGE_RGB = (0.72, 0.72, 0.70)
GRID_RGB = (0.80, 0.80, 0.78)
SHADOW_DARKNESS = 0.8
RULE_RGB = (0.75, 0.75, 0.75)
GROUND_HALF_SIDE_M = 0.55
MAX_CELL_M = 0.07
CYLINDER_SEGMENTS = 20
SPHERE_RINGS = 10
MAX_MESH_TRIANGLES = 3000
AMBIENT = 0.38
SUN_ELEVATION_DEG = 68.0
OPAQUE_SEAM_PT = 0.8

_UP = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class _Batch:
    """Faces with the same vertex count in a shape's own frame, and their outward normals."""

    vertices: FloatArray  # (faces, corners, 3)
    normals: FloatArray  # (faces, 3)
    two_sided: bool = False  # a mesh whose triangles may face either way: never culled


@dataclass(frozen=True)
class _Camera:
    """Orthographic three-quarter view: screen axes and the direction towards the viewer."""

    right: FloatArray
    up: FloatArray
    toward: FloatArray
    light: FloatArray
    sun: FloatArray

    @staticmethod
    def three_quarter() -> _Camera:
        azimuth = math.radians(VIEW_AZIMUTH_DEG)
        elevation = math.radians(VIEW_ELEVATION_DEG)
        toward = np.array([math.cos(elevation) * math.cos(azimuth),
                           math.cos(elevation) * math.sin(azimuth), math.sin(elevation)])
        right = np.cross(-toward, _UP)
        right /= np.linalg.norm(right)
        up = np.cross(right, -toward)
        light = toward + 1.4 * _UP - 0.6 * right
        light /= np.linalg.norm(light)
        # Shadows fall from a higher sun on the same side, so they stay short, on the tile.
        sun = np.array([light[0], light[1], 0.0]) / math.hypot(light[0], light[1])
        sun = sun * math.cos(math.radians(SUN_ELEVATION_DEG)) + \
            _UP * math.sin(math.radians(SUN_ELEVATION_DEG))
        return _Camera(right, up, toward, light, sun)

    def project(self, points: FloatArray) -> FloatArray:
        """Screen coordinates (metres) of world points (..., 3) → (..., 2)."""
        return np.stack([points @ self.right, points @ self.up], axis=-1)


# -- local meshes of coal shapes ---------------------------------------------------------


def _grid(origin: FloatArray, u: FloatArray, v: FloatArray, nu: int, nv: int) -> FloatArray:
    """Quads tiling the parallelogram origin + [0, 1] u + [0, 1] v in nu x nv cells."""
    s = np.linspace(0.0, 1.0, nu + 1)
    t = np.linspace(0.0, 1.0, nv + 1)
    points = origin + s[:, None, None] * u + t[None, :, None] * v  # (nu+1, nv+1, 3)
    quads = np.stack([points[:-1, :-1], points[1:, :-1], points[1:, 1:], points[:-1, 1:]],
                     axis=2)
    return quads.reshape(-1, 4, 3)


def _cells(length: float, cell: float) -> int:
    return max(1, math.ceil(length / cell - 1e-9)) if math.isfinite(cell) else 1


def _box(half: FloatArray, cell: float) -> list[_Batch]:
    quads, normals = [], []
    for axis in range(3):
        a, b = (axis + 1) % 3, (axis + 2) % 3
        for sign in (1.0, -1.0):
            normal = np.zeros(3)
            normal[axis] = sign
            u = np.zeros(3)
            v = np.zeros(3)
            u[a] = 2.0 * half[a]
            v[b] = 2.0 * half[b]
            if sign < 0:  # keep the corners counter-clockwise seen from outside
                u, v = v, u
            origin = normal * half - 0.5 * (u + v)
            face = _grid(origin, u, v, _cells(float(np.linalg.norm(u)), cell),
                         _cells(float(np.linalg.norm(v)), cell))
            quads.append(face)
            normals.append(np.repeat(normal[None], len(face), axis=0))
    return [_Batch(np.concatenate(quads), np.concatenate(normals))]


def _cylinder(radius: float, half_length: float, cell: float) -> list[_Batch]:
    n = CYLINDER_SEGMENTS
    angles = np.linspace(0.0, 2.0 * math.pi, n + 1)
    ring = np.stack([np.cos(angles), np.sin(angles), np.zeros(n + 1)], axis=1) * radius
    rows = _cells(2.0 * half_length, cell)
    heights = np.linspace(-half_length, half_length, rows + 1)
    sides = []
    for z0, z1 in zip(heights[:-1], heights[1:]):
        low = ring + [0.0, 0.0, z0]
        high = ring + [0.0, 0.0, z1]
        sides.append(np.stack([low[:-1], low[1:], high[1:], high[:-1]], axis=1))
    middle = 0.5 * (angles[:-1] + angles[1:])
    side_normals = np.stack([np.cos(middle), np.sin(middle), np.zeros(n)], axis=1)
    batches = [_Batch(np.concatenate(sides), np.tile(side_normals, (rows, 1)))]
    for sign in (1.0, -1.0):
        cap = ring[:-1] + [0.0, 0.0, sign * half_length]
        if sign < 0:
            cap = cap[::-1]
        normal = np.array([[0.0, 0.0, sign]])
        if radius > cell:  # a fan of sectors sorts better than one large disc
            centre = np.array([0.0, 0.0, sign * half_length])
            fan = np.stack([np.repeat(centre[None], n, axis=0), cap, np.roll(cap, -1, axis=0)],
                           axis=1)
            batches.append(_Batch(fan, np.repeat(normal, n, axis=0)))
        else:
            batches.append(_Batch(cap[None], normal))
    return batches


def _sphere(radius: float, cell: float) -> list[_Batch]:
    rings = max(SPHERE_RINGS, _cells(math.pi * radius, cell))
    polar = np.linspace(0.0, math.pi, rings + 1)
    azimuth = np.linspace(0.0, 2.0 * math.pi, 2 * rings + 1)
    p, a = np.meshgrid(polar, azimuth, indexing='ij')
    points = np.stack([np.sin(p) * np.cos(a), np.sin(p) * np.sin(a), np.cos(p)], axis=-1)
    quads = np.stack([points[:-1, :-1], points[:-1, 1:], points[1:, 1:], points[1:, :-1]],
                     axis=2).reshape(-1, 4, 3)
    normals = quads.mean(axis=1)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return [_Batch(quads * radius, normals)]


def _triangles(vertices: FloatArray, triangles: npt.NDArray[np.int64]) -> list[_Batch]:
    corners = vertices[triangles]
    normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    length = np.linalg.norm(normals, axis=1)
    keep = length > 1e-12
    return [_Batch(corners[keep], normals[keep] / length[keep, None], two_sided=True)]


def _convex_faces(points: FloatArray, normals: FloatArray, offsets: FloatArray) -> list[_Batch]:
    """Faces of a convex polytope from its hull planes: the points on each plane, in order."""
    scale = max(float(np.ptp(points, axis=0).max()), 1e-9)
    middle = points.mean(axis=0)
    faces: dict[int, list[FloatArray]] = {}
    face_normals: dict[int, list[FloatArray]] = {}
    seen: list[FloatArray] = []
    for normal, offset in zip(normals, offsets):
        if any(float(normal @ s) > 1.0 - 1e-6 for s in seen):
            continue  # coplanar triangles of one face
        seen.append(normal)
        on_plane = points[np.abs(points @ normal - offset) < 1e-6 * scale + 1e-9]
        if len(on_plane) < 3:
            continue
        centre = on_plane.mean(axis=0)
        if (centre - middle) @ normal < 0.0:  # whatever the library's sign convention
            normal = -normal
        u = on_plane[0] - centre
        u /= max(float(np.linalg.norm(u)), 1e-12)
        v = np.cross(normal, u)
        order = np.argsort(np.arctan2((on_plane - centre) @ v, (on_plane - centre) @ u))
        faces.setdefault(len(on_plane), []).append(on_plane[order])
        face_normals.setdefault(len(on_plane), []).append(normal)
    return [_Batch(np.array(faces[k]), np.array(face_normals[k])) for k in faces]


def shape_faces(geometry: coal.CollisionGeometry, cell: float = MAX_CELL_M) -> list[_Batch]:
    """Faces of a coal shape in its own frame; unknown shapes become their bounding box.

    Boxes, cylinders and spheres are cut in cells of at most ``cell`` metres (inf: whole faces)
    so that sorting faces by their centres draws them in the right order. Meshes of more than
    :data:`MAX_MESH_TRIANGLES` triangles are drawn as their convex hull.
    """
    if isinstance(geometry, coal.Box):
        return _box(np.asarray(geometry.halfSide, dtype=float), cell)
    if isinstance(geometry, coal.Cylinder):
        return _cylinder(float(geometry.radius), float(geometry.halfLength), cell)
    if isinstance(geometry, coal.Sphere):
        return _sphere(float(geometry.radius), cell)
    if isinstance(geometry, coal.BVHModelBase) and geometry.num_tris > MAX_MESH_TRIANGLES:
        hull = geometry.clone()  # too many to sort and draw quickly: its convex hull instead
        hull.buildConvexHull(False, 'Qt')
        return shape_faces(hull.convex, cell)
    if isinstance(geometry, coal.BVHModelBase) and geometry.num_tris > 0:
        vertices = np.asarray(geometry.vertices(), dtype=float)
        triangles = np.array([[t[0], t[1], t[2]] for t in
                              (geometry.tri_indices(i) for i in range(geometry.num_tris))],
                             dtype=np.int64)
        return _triangles(vertices, triangles)
    if isinstance(geometry, coal.ConvexBase) and geometry.num_normals_and_offsets > 0:
        return _convex_faces(np.asarray(geometry.points(), dtype=float),
                             np.asarray(geometry.normals(), dtype=float),
                             np.asarray(geometry.offsets(), dtype=float).reshape(-1))
    box = local_box(geometry)
    if box is None:
        return []
    low, high = box
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high)) and np.all(high >= low)):
        return []
    return [_Batch(b.vertices + 0.5 * (low + high), b.normals)
            for b in _box(0.5 * (high - low), cell)]


# -- the scene of one panel --------------------------------------------------------------


@dataclass(frozen=True)
class _Outline:
    """Edges of a shape in its own frame and the normals of the two faces meeting there.

    A crease (box edge, cylinder rim) shows when either face is seen; a smooth line (along a
    cylinder's side) only on the silhouette, when exactly one is.
    """

    segments: FloatArray  # (edges, 2, 3)
    normals: FloatArray  # (edges, 2, 3)
    crease: npt.NDArray[np.bool_]  # (edges,)


def shape_outline(geometry: coal.CollisionGeometry) -> _Outline:
    """The outline of a box or a cylinder; other shapes have none."""
    segments: list[list[FloatArray]] = []
    normals: list[list[FloatArray]] = []
    crease: list[bool] = []
    if isinstance(geometry, coal.Box):
        half = np.asarray(geometry.halfSide, dtype=float)
        for axis in range(3):
            a, b = [i for i in range(3) if i != axis]
            for sa, sb in ((1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)):
                corner = np.zeros(3)
                corner[a], corner[b] = sa * half[a], sb * half[b]
                start, end = corner.copy(), corner.copy()
                start[axis], end[axis] = -half[axis], half[axis]
                na, nb = np.zeros(3), np.zeros(3)
                na[a], nb[b] = sa, sb
                segments.append([start, end])
                normals.append([na, nb])
                crease.append(True)
    elif isinstance(geometry, coal.Cylinder):
        n = CYLINDER_SEGMENTS
        radius, half_length = float(geometry.radius), float(geometry.halfLength)
        angles = np.linspace(0.0, 2.0 * math.pi, n + 1)
        middle = 0.5 * (angles[:-1] + angles[1:])
        sides = np.stack([np.cos(middle), np.sin(middle), np.zeros(n)], axis=1)
        for sign in (1.0, -1.0):
            ring = np.stack([radius * np.cos(angles), radius * np.sin(angles),
                             np.full(n + 1, sign * half_length)], axis=1)
            for i in range(n):
                segments.append([ring[i], ring[i + 1]])
                normals.append([sides[i], np.array([0.0, 0.0, sign])])
                crease.append(True)
        for i in range(n):  # the line between side faces i - 1 and i
            foot = radius * np.array([math.cos(angles[i]), math.sin(angles[i]), 0.0])
            segments.append([foot - [0.0, 0.0, half_length], foot + [0.0, 0.0, half_length]])
            normals.append([sides[i - 1], sides[i]])
            crease.append(False)
    return _Outline(np.array(segments, dtype=float).reshape(-1, 2, 3),
                    np.array(normals, dtype=float).reshape(-1, 2, 3),
                    np.array(crease, dtype=bool))


@dataclass
class _Drawing:
    """Projected faces and outlines of one panel, in drawing order, and the ground layer's parts.

    Each item is a polygon (screen coordinates) with its own face and edge colour and edge width:
    an outline segment is a two-point polygon with a transparent face.
    """

    polygons: list[FloatArray]
    faces: FloatArray  # (items, 4) RGBA
    edges: FloatArray  # (items, 4) RGBA
    widths: FloatArray  # (items,) points
    shadow: list[FloatArray]
    com: FloatArray
    bounds: FloatArray  # screen (min x, min y, max x, max y)


@dataclass
class _Items:
    """Drawing items (see :class:`_Drawing`) with their depths and world centres."""

    polygons: list[FloatArray] = field(default_factory=list)
    depths: list[FloatArray] = field(default_factory=list)
    centres: list[FloatArray] = field(default_factory=list)
    faces: list[FloatArray] = field(default_factory=list)
    edges: list[FloatArray] = field(default_factory=list)
    widths: list[FloatArray] = field(default_factory=list)

    def add(self, screen: FloatArray, centres: FloatArray, toward: FloatArray,
            faces: FloatArray, edges: FloatArray, width: float) -> None:
        self.polygons.extend(screen)
        self.depths.append(centres @ toward)
        self.centres.append(centres)
        self.faces.append(faces)
        self.edges.append(edges)
        self.widths.append(np.full(len(centres), width))

    def sorted(self, mask: npt.NDArray[np.bool_] | None = None) -> _Layer:
        """Polygons, face and edge colours and widths, far to near, of the items in ``mask``."""
        if not self.depths:
            return [], np.zeros((0, 4)), np.zeros((0, 4)), np.zeros(0)
        depths = np.concatenate(self.depths)
        order = np.argsort(depths, kind='stable')
        if mask is not None:
            order = order[mask[order]]
        return ([self.polygons[i] for i in order], np.concatenate(self.faces)[order],
                np.concatenate(self.edges)[order], np.concatenate(self.widths)[order])

    def all_depths(self) -> FloatArray:
        return np.concatenate(self.depths) if self.depths else np.zeros(0)

    def all_centres(self) -> FloatArray:
        return np.concatenate(self.centres) if self.centres else np.zeros((0, 3))


def _hidden_by(points: FloatArray, toward: FloatArray, normals: FloatArray,
               offsets: FloatArray) -> npt.NDArray[np.bool_]:
    """Whether the convex body {x: normals x <= offsets} lies between each point and the eye."""
    along = normals @ toward  # (planes,)
    room = offsets[None, :] - points @ normals.T  # (points, planes)
    with np.errstate(divide='ignore', invalid='ignore'):
        t = room / along
    enter = np.max(np.where(along < 0.0, t, 0.0), axis=1, initial=0.0)
    leave = np.min(np.where(along > 0.0, t, np.inf), axis=1, initial=np.inf)
    parallel_outside = np.any((np.abs(along) <= 1e-12) & (room < 0.0), axis=1)
    return (enter < leave - 1e-9) & ~parallel_outside


class _Scene:
    """The robot's visual shapes, cached, placed by configuration and projected.

    Painter's algorithm: the robot's faces are drawn far to near; the obstacles (whole
    semi-transparent faces, not sorted with the robot's: cut in cells, their seams would show)
    over them; then again every robot face no obstacle hides from the eye, so that what is in
    front of an obstacle is not tinted by it.
    """

    def __init__(self, problem: PostureProblem, obstacles: Sequence[Obstacle],
                 camera: _Camera) -> None:
        robot = problem.robot
        self.model = robot.model
        self.data = self.model.createData()  # for the centre of mass
        geom_model = robot.visual_model
        if not len(geom_model.geometryObjects):
            geom_model = robot.collision_model
        self.shapes = PlacedShapes(self.model, geom_model)
        self.camera = camera
        self.meshes = [shape_faces(g.geometry) for g in geom_model.geometryObjects]
        self.rgba = [np.clip(np.asarray(g.meshColor, dtype=float), 0.0, 1.0)
                     for g in geom_model.geometryObjects]
        # Obstacles are fixed: placed and projected once.
        self.obstacles = _Items()
        self.obstacle_bounds = np.array([np.inf, np.inf, -np.inf, -np.inf])
        self.bodies: list[tuple[FloatArray, FloatArray]] = []  # (normals, offsets) per body
        self.farthest = math.inf  # the depth of the obstacles' farthest point
        outlines = _Items()
        toward = camera.toward
        for obstacle in obstacles:
            placement = obstacle.placement()
            geometry = obstacle.geometry()
            batches = shape_faces(geometry, math.inf)
            self._add_faces(placement, batches, np.asarray(OBSTACLE_RGBA), self.obstacles,
                            self.obstacle_bounds)
            rotation = np.asarray(placement.rotation)
            normals = np.concatenate([b.normals for b in batches]) @ rotation.T
            corners = np.concatenate([_place(placement, b.vertices[:, 0]) for b in batches])
            self.bodies.append((normals, np.einsum('ij,ij->i', normals, corners)))
            for batch in batches:
                depth = float((_place(placement, batch.vertices) @ toward).min())
                self.farthest = min(self.farthest, depth)
            outline = shape_outline(geometry)
            seen = (outline.normals @ rotation.T) @ toward > 1e-9
            show = np.where(outline.crease, seen.any(axis=1), seen[:, 0] != seen[:, 1])
            segments = _place(placement, outline.segments[show])
            if isinstance(geometry, coal.Sphere):  # its silhouette, a circle facing the eye
                angles = np.linspace(0.0, 2.0 * math.pi, 2 * CYLINDER_SEGMENTS + 1)[:, None]
                ring = np.asarray(placement.translation) + float(geometry.radius) * (
                    np.cos(angles) * camera.right + np.sin(angles) * camera.up)
                segments = np.stack([ring[:-1], ring[1:]], axis=1)
            if len(segments):
                edge = np.repeat(np.asarray(OBSTACLE_EDGE_RGBA)[None], len(segments), axis=0)
                outlines.add(camera.project(segments), segments.mean(axis=1), toward,
                             np.zeros_like(edge), edge, 1.0)
        # Outlines after every obstacle face: the faces are transparent.
        self.obstacle_layer = _join([self.obstacles.sorted(), outlines.sorted()])

    def _add_faces(self, placement: pin.SE3, batches: list[_Batch], rgba: FloatArray,
                   items: _Items, bounds: FloatArray,
                   shadow: list[FloatArray] | None = None) -> None:
        """Add the visible faces, shaded; widen ``bounds``; cast the shadow if asked."""
        camera = self.camera
        rotation = np.asarray(placement.rotation)
        opaque = rgba[3] >= 0.99
        for batch in batches:
            vertices = _place(placement, batch.vertices)
            normals = batch.normals @ rotation.T
            screen = camera.project(vertices)
            flat = screen.reshape(-1, 2)
            bounds[:2] = np.minimum(bounds[:2], flat.min(axis=0))
            bounds[2:] = np.maximum(bounds[2:], flat.max(axis=0))
            if shadow is not None:
                lit = normals @ camera.sun > 1e-9
                cast = vertices[lit] - (vertices[lit][..., 2:3] / camera.sun[2]) * camera.sun
                shadow.extend(camera.project(cast))
            facing = normals @ camera.toward
            if batch.two_sided:
                normals = normals * np.where(facing < 0.0, -1.0, 1.0)[:, None]
                visible = np.ones(len(normals), dtype=bool)
            else:
                visible = facing > 1e-9
            if not visible.any():
                continue
            lambert = np.clip(normals[visible] @ camera.light, 0.0, 1.0)
            color = np.repeat(rgba[None], int(visible.sum()), axis=0)
            color[:, :3] *= (AMBIENT + (1.0 - AMBIENT) * lambert)[:, None]
            # Opaque faces get an edge of their own colour, closing the antialiasing seams
            # between neighbours; on a transparent face it would double the opacity.
            items.add(screen[visible], vertices[visible].mean(axis=1), camera.toward, color,
                      color if opaque else np.zeros_like(color),
                      OPAQUE_SEAM_PT if opaque else 0.0)

    def draw(self, q: FloatArray) -> _Drawing:
        """Place the robot at ``q`` and project it with the obstacles."""
        items = _Items()
        bounds = self.obstacle_bounds.copy()
        shadow: list[FloatArray] = []
        for i, _, placement in self.shapes.at(q):
            self._add_faces(placement, self.meshes[i], self.rgba[i], items, bounds, shadow)
        com = np.array(pin.centerOfMass(self.model, self.data, q), dtype=float)
        com[2] = 0.0
        layers = [items.sorted()]
        if self.bodies:
            layers.append(self.obstacle_layer)
            centres = items.all_centres()
            hidden = np.zeros(len(centres), dtype=bool)
            for normals, offsets in self.bodies:
                hidden |= _hidden_by(centres, self.camera.toward, normals, offsets)
            # Faces behind every obstacle's farthest point are not over one: not redrawn.
            layers.append(items.sorted(~hidden & (items.all_depths() > self.farthest)))
        polygons, faces, edges, widths = _join(layers)
        return _Drawing(polygons, faces, edges, widths, shadow, self.camera.project(com),
                        bounds)


def _join(layers: Sequence[_Layer]) -> _Layer:
    """Layers (polygons, face colours, edge colours, widths) one after the other."""
    return ([p for layer in layers for p in layer[0]],
            np.concatenate([layer[1] for layer in layers]),
            np.concatenate([layer[2] for layer in layers]),
            np.concatenate([layer[3] for layer in layers]))


def _place(placement: pin.SE3, points: FloatArray) -> FloatArray:
    return np.asarray(points @ np.asarray(placement.rotation).T + placement.translation)


# -- the figure --------------------------------------------------------------------------


def _ground_tile(problem: PostureProblem, obstacles: Sequence[Obstacle]) -> FloatArray:
    """The ground square's corners (world, z = 0) around the feet and the obstacles."""
    hull = np.asarray(problem.support_hull, dtype=float)
    centre = 0.5 * (hull.min(axis=0) + hull.max(axis=0))
    reach = GROUND_HALF_SIDE_M
    for obstacle in obstacles:
        offset = np.abs(np.asarray(obstacle.position[:2]) - centre).max()
        reach = max(reach, float(offset) + 0.15)
    reach = min(reach, 3.0)
    low, high = centre - reach, centre + reach
    return np.array([[low[0], low[1], 0.0], [high[0], low[1], 0.0], [high[0], high[1], 0.0],
                     [low[0], high[1], 0.0]])


def _limits(bounds: FloatArray, width_px: float,
            height_px: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """The x and y limits holding ``bounds`` with a margin, one metre the same on both axes."""
    span = bounds[2:] - bounds[:2]
    centre = 0.5 * (bounds[:2] + bounds[2:])
    metres_per_px = max(span[0] / width_px, span[1] / height_px) * 1.06
    half = 0.5 * metres_per_px * np.array([width_px, height_px])
    return ((float(centre[0] - half[0]), float(centre[0] + half[0])),
            (float(centre[1] - half[1]), float(centre[1] + half[1])))


@dataclass(frozen=True)
class _Stage:
    """What every panel shares: the limits, the ground tile and grid, the support polygon."""

    xlim: tuple[float, float]
    ylim: tuple[float, float]
    ground: FloatArray
    grid: list[FloatArray]
    support: FloatArray


def _draw_panel(figure: Figure, rect: tuple[float, float, float, float], stage: _Stage,
                drawing: _Drawing) -> None:
    axes = figure.add_axes(rect)
    axes.set_axis_off()
    axes.set_xlim(*stage.xlim)
    axes.set_ylim(*stage.ylim)
    tile = PolyCollection([stage.ground], facecolors=[GROUND_RGB],
                          edgecolors=[GROUND_EDGE_RGB], linewidths=0.8, zorder=1)
    axes.add_collection(tile)
    axes.add_collection(LineCollection(stage.grid, colors=[GRID_RGB], linewidths=0.5,
                                       zorder=1.1))
    shadow_rgb = tuple(SHADOW_DARKNESS * c for c in GROUND_RGB)
    shadow = PolyCollection(drawing.shadow, facecolors=[shadow_rgb], edgecolors=[shadow_rgb],
                            linewidths=0.5, zorder=1.2)
    axes.add_collection(shadow)
    shadow.set_clip_path(Polygon(stage.ground, closed=True, transform=axes.transData))
    axes.add_collection(PolyCollection([stage.support], facecolors=[SUPPORT_RGBA],
                                       edgecolors=[SUPPORT_RGBA[:3]], linewidths=1.0,
                                       zorder=1.3))
    axes.plot([drawing.com[0]], [drawing.com[1]], marker='o', markersize=4, color='black',
              zorder=1.4)
    axes.add_collection(PolyCollection(
        drawing.polygons, facecolors=drawing.faces, edgecolors=drawing.edges,
        linewidths=drawing.widths, zorder=2))


def render_postures(problem: PostureProblem, postures: Sequence[tuple[str, FloatArray]],
                    path: str | Path, obstacles: Sequence[Obstacle] | None = None,
                    columns: int | None = None, reference_panels: int = 0) -> Path:
    """Draw configurations to one PNG: a grid of panels, same view and limits in each.

    Args:
        problem: gives the robot (visual geometry), the support polygon and the obstacles.
        postures: (label, q) per panel, in order; q is the full configuration (nq). A label's
            first line is the panel title, further lines a smaller subtitle.
        path: the PNG written (parent directory must exist).
        obstacles: drawn semi-transparent; None: the problem's, () for none.
        columns: panels per row; None picks a grid about 1.5 times wider than high.
        reference_panels: how many leading panels are references (tinted backgrounds).

    Returns:
        ``path`` as a Path. The image is ``columns * PANEL_WIDTH_PX`` wide and
        ``rows * PANEL_HEIGHT_PX`` high, rows = ceil(len(postures) / columns).

    Raises:
        ValueError: no postures, a configuration of the wrong size, or columns < 1.

    """
    if not postures:
        raise ValueError('render_postures: no postures to draw')
    nq = problem.robot.model.nq
    for label, q in postures:
        if np.shape(q) != (nq,) or not np.all(np.isfinite(q)):
            raise ValueError(f'render_postures: {label.splitlines()[0]!r} is not a finite '
                             f'configuration of size {nq}')
    count = len(postures)
    if columns is None:
        columns = default_columns(count)
    if columns < 1:
        raise ValueError(f'render_postures: columns must be >= 1, got {columns}')
    rows = math.ceil(count / columns)
    obstacles = tuple(problem.obstacles if obstacles is None else obstacles)
    camera = _Camera.three_quarter()
    scene = _Scene(problem, obstacles, camera)
    drawings = [scene.draw(np.asarray(q, dtype=float)) for _, q in postures]

    corners = _ground_tile(problem, obstacles)
    ground = camera.project(corners)
    bounds = np.concatenate([np.min([d.bounds[:2] for d in drawings] + [ground.min(axis=0)],
                                    axis=0),
                             np.max([d.bounds[2:] for d in drawings] + [ground.max(axis=0)],
                                    axis=0)])
    xlim, ylim = _limits(bounds, PANEL_WIDTH_PX, PANEL_HEIGHT_PX - TITLE_PX)
    hull = np.asarray(problem.support_hull, dtype=float)
    stage = _Stage(xlim, ylim, ground, _ground_grid(corners[0, :2], corners[2, :2], camera),
                   camera.project(np.column_stack([hull, np.zeros(len(hull))])))

    figure = Figure(figsize=(columns * PANEL_WIDTH_PX / DPI, rows * PANEL_HEIGHT_PX / DPI),
                    dpi=DPI, facecolor='white')
    FigureCanvasAgg(figure)
    width, height = 1.0 / columns, 1.0 / rows
    px = 1.0 / (rows * PANEL_HEIGHT_PX)  # one pixel in figure height
    for index, ((label, _), drawing) in enumerate(zip(postures, drawings)):
        row, column = divmod(index, columns)
        left, bottom = column * width, 1.0 - (row + 1) * height
        if index < reference_panels:
            tint = REFERENCE_BACKGROUNDS[min(index, len(REFERENCE_BACKGROUNDS) - 1)]
            figure.patches.append(Rectangle((left, bottom), width, height, facecolor=tint,
                                            edgecolor='none', transform=figure.transFigure,
                                            figure=figure, zorder=-10))
        _draw_panel(figure, (left, bottom, width, height - TITLE_PX * px), stage, drawing)
        title, _, subtitle = label.partition('\n')
        top = bottom + height - 7.0 * px
        figure.text(left + 0.5 * width, top, title, ha='center', va='top', fontsize=11.5,
                    fontweight='bold', color='#202020')
        if subtitle:
            figure.text(left + 0.5 * width, top - 19.0 * px, subtitle, ha='center', va='top',
                        fontsize=8.5, color='#555555')
    rules = [np.array([[c * width, 0.0], [c * width, 1.0]]) for c in range(1, columns)]
    rules += [np.array([[0.0, r * height], [1.0, r * height]]) for r in range(1, rows)]
    figure.add_artist(LineCollection(rules, colors=[RULE_RGB], linewidths=1.0,
                                     transform=figure.transFigure))
    out = Path(path)
    figure.savefig(out, dpi=DPI, format='png', facecolor='white')
    return out


def default_columns(count: int) -> int:
    """Panels per row for ``count`` panels when not given: a grid about 1.5 times wider."""
    return min(max(count, 1), max(1, math.ceil(math.sqrt(1.5 * count))))


def _ground_grid(low: FloatArray, high: FloatArray, camera: _Camera,
                 spacing: float = 0.2) -> list[FloatArray]:
    lines = []
    for x in np.arange(math.ceil(low[0] / spacing) * spacing, high[0], spacing):
        lines.append(camera.project(np.array([[x, low[1], 0.0], [x, high[1], 0.0]])))
    for y in np.arange(math.ceil(low[1] / spacing) * spacing, high[1], spacing):
        lines.append(camera.project(np.array([[low[0], y, 0.0], [high[0], y, 0.0]])))
    return lines


def _format_cost(cost: float) -> str:
    if not math.isfinite(cost):
        return str(cost)
    if abs(cost) >= 100.0:
        return f'{cost:.0f}'
    if abs(cost) >= 1.0:
        return f'{cost:.1f}'
    return f'{cost:.3g}'


def cost_label(title: str, cost: float, nominal_cost: float | None = None,
               note: str = '') -> str:
    """A panel label: ``title  cost (N·m)²``, then ``note`` and the cost against the nominal's."""
    label = f'{title}  {_format_cost(cost)} (N·m)²'
    parts = [note] if note else []
    if nominal_cost is not None and nominal_cost > 0.0 and math.isfinite(cost):
        ratio = cost / nominal_cost
        parts.append(f'{ratio:.0%} of the nominal cost' if ratio < 2.0 else
                     f'{ratio:.1f}× the nominal cost')
    return '\n'.join([label, ', '.join(parts)]) if parts else label


def render_result(problem: PostureProblem, result: RunResult, path: str | Path,
                  max_postures: int = 12) -> Path:
    """Draw a run: the nominal, the local maximum (if any), then the cheapest minima.

    Args:
        problem: the run's problem (robot, obstacles, support polygon, cost).
        result: the run; its minima are sorted by cost.
        path: the PNG written.
        max_postures: minima drawn at most (the cheapest).

    Returns:
        ``path`` (see :func:`render_postures` for the size).

    """
    nominal_cost = problem.cost(result.nominal_x)
    panels: list[tuple[str, FloatArray]] = [
        (cost_label('nominal', nominal_cost, note='reference: the posture asked for'),
         result.nominal_x)]
    if result.local_maximum is not None:
        maximum = result.local_maximum.x
        panels.append((cost_label('local maximum', problem.cost(maximum), nominal_cost,
                                  note='reference'), maximum))
    references = len(panels)
    for rank, minimum in enumerate(result.minima[:max(0, max_postures)], start=1):
        panels.append((cost_label(f'#{rank}', minimum.cost, nominal_cost), minimum.x))
    return render_postures(problem, panels, path, reference_panels=references)


def configuration(problem: PostureProblem, joints: Mapping[str, float],
                  base_position: Sequence[float] | None = None,
                  base_orientation_xyzw: Sequence[float] | None = None) -> FloatArray:
    """A full configuration from joint values by name (others nominal) and a base pose.

    Without a base pose the base is placed so that the first foot sits where it does in the
    nominal posture (the feet do not move between suggestions), e.g. for a ``JointState``.

    Raises:
        ValueError: a joint name the robot does not have.

    """
    q = np.array(problem.nominal_q, dtype=float)
    index = problem.robot.joint_index
    for name, value in joints.items():
        if name not in index:
            raise ValueError(f'configuration: the robot has no joint {name!r}')
        q[BASE_NQ + index[name]] = float(value)
    if base_position is not None and base_orientation_xyzw is not None:
        q[BASE_POSITION] = base_position
        quaternion = np.asarray(base_orientation_xyzw, dtype=float)
        q[BASE_ORIENTATION] = quaternion / np.linalg.norm(quaternion)
        return q
    model = problem.robot.model
    data = model.createData()
    foot = problem.robot.foot_frame_ids[0]
    pin.framesForwardKinematics(model, data, problem.nominal_q)
    target = data.oMf[foot].copy()
    q[BASE_POSITION] = 0.0
    q[BASE_ORIENTATION] = [0.0, 0.0, 0.0, 1.0]
    pin.framesForwardKinematics(model, data, q)
    base = target * data.oMf[foot].inverse()
    q[BASE_POSITION] = base.translation
    q[BASE_ORIENTATION] = pin.Quaternion(base.rotation).coeffs()  # x, y, z, w
    return q
