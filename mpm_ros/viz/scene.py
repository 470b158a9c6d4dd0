"""The scene of one panel: the robot's shapes placed at a configuration, with the obstacles.

Painter's algorithm: faces flat-shaded with a Lambert light and drawn far to near; the
obstacles, semi-transparent blue (:data:`OBSTACLE_RGBA`) with darker outlines, drawn over the
robot; then again every robot face no obstacle hides from the eye, so that what is behind an
obstacle shows through tinted and what is in front is drawn over it. A :class:`Drawing` is
what :mod:`mpm_ros.viz.grid` puts in a panel.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
import math

import coal
import numpy as np
import numpy.typing as npt
import pinocchio as pin

from mpm_ros.core.obstacles import Obstacle
from mpm_ros.core.problem import PostureProblem
from mpm_ros.core.shapes import PlacedShapes
from mpm_ros.core.types import FloatArray
from mpm_ros.viz.camera import Camera
from mpm_ros.viz.meshing import CYLINDER_SEGMENTS, FaceBatch, shape_faces, shape_outline

# Drawing items in order: polygons (screen), face colours, edge colours, edge widths.
Layer = tuple[list[FloatArray], FloatArray, FloatArray, FloatArray]

OBSTACLE_RGBA = (0.16, 0.45, 0.95, 0.32)
OBSTACLE_EDGE_RGBA = (0.10, 0.30, 0.75, 0.75)
AMBIENT = 0.38
OPAQUE_SEAM_PT = 0.8


@dataclass
class Drawing:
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
class DrawingItems:
    """Drawing items (see :class:`Drawing`) with their depths and world centres."""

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

    def sorted(self, mask: npt.NDArray[np.bool_] | None = None) -> Layer:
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


def hidden_by(points: FloatArray, toward: FloatArray, normals: FloatArray,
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


class Scene:
    """The robot's visual shapes, cached, placed by configuration and projected.

    Painter's algorithm: the robot's faces are drawn far to near; the obstacles (whole
    semi-transparent faces, not sorted with the robot's: cut in cells, their seams would show)
    over them; then again every robot face no obstacle hides from the eye, so that what is in
    front of an obstacle is not tinted by it.
    """

    def __init__(self, problem: PostureProblem, obstacles: Sequence[Obstacle],
                 camera: Camera) -> None:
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
        self.obstacles = DrawingItems()
        self.obstacle_bounds = np.array([np.inf, np.inf, -np.inf, -np.inf])
        self.bodies: list[tuple[FloatArray, FloatArray]] = []  # (normals, offsets) per body
        self.farthest = math.inf  # the depth of the obstacles' farthest point
        outlines = DrawingItems()
        toward = camera.toward
        for obstacle in obstacles:
            placement = obstacle.placement()
            geometry = obstacle.geometry()
            batches = shape_faces(geometry, math.inf)
            self._add_faces(placement, batches, np.asarray(OBSTACLE_RGBA), self.obstacles,
                            self.obstacle_bounds)
            rotation = np.asarray(placement.rotation)
            normals = np.concatenate([b.normals for b in batches]) @ rotation.T
            corners = np.concatenate([place_points(placement, b.vertices[:, 0]) for b in batches])
            self.bodies.append((normals, np.einsum('ij,ij->i', normals, corners)))
            for batch in batches:
                depth = float((place_points(placement, batch.vertices) @ toward).min())
                self.farthest = min(self.farthest, depth)
            outline = shape_outline(geometry)
            seen = (outline.normals @ rotation.T) @ toward > 1e-9
            show = np.where(outline.crease, seen.any(axis=1), seen[:, 0] != seen[:, 1])
            segments = place_points(placement, outline.segments[show])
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
        self.obstacle_layer = join_layers([self.obstacles.sorted(), outlines.sorted()])

    def _add_faces(self, placement: pin.SE3, batches: list[FaceBatch], rgba: FloatArray,
                   items: DrawingItems, bounds: FloatArray,
                   shadow: list[FloatArray] | None = None) -> None:
        """Add the visible faces, shaded; widen ``bounds``; cast the shadow if asked."""
        camera = self.camera
        rotation = np.asarray(placement.rotation)
        opaque = rgba[3] >= 0.99
        for batch in batches:
            vertices = place_points(placement, batch.vertices)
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

    def draw(self, q: FloatArray) -> Drawing:
        """Place the robot at ``q`` and project it with the obstacles."""
        items = DrawingItems()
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
                hidden |= hidden_by(centres, self.camera.toward, normals, offsets)
            # Faces behind every obstacle's farthest point are not over one: not redrawn.
            layers.append(items.sorted(~hidden & (items.all_depths() > self.farthest)))
        polygons, faces, edges, widths = join_layers(layers)
        return Drawing(polygons, faces, edges, widths, shadow, self.camera.project(com),
                        bounds)


def join_layers(layers: Sequence[Layer]) -> Layer:
    """Layers (polygons, face colours, edge colours, widths) one after the other."""
    return ([p for layer in layers for p in layer[0]],
            np.concatenate([layer[1] for layer in layers]),
            np.concatenate([layer[2] for layer in layers]),
            np.concatenate([layer[3] for layer in layers]))


def place_points(placement: pin.SE3, points: FloatArray) -> FloatArray:
    """World coordinates of points (..., 3) given in the frame at ``placement``."""
    return np.asarray(points @ np.asarray(placement.rotation).T + placement.translation)

