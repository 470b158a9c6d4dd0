"""Faces and outlines of coal shapes in their own frames, for the painter's algorithm.

Boxes, cylinders and spheres are cut in cells of at most :data:`MAX_CELL_M` so that sorting
faces by their centres draws them in the right order; meshes come from their triangles (as
their convex hull beyond :data:`MAX_MESH_TRIANGLES`), convex hulls from their faces, anything
else as its bounding box. Boxes and cylinders also have outlines (edges and creases).
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import coal
import numpy as np
import numpy.typing as npt

from mpm_ros.core.shapes import local_box
from mpm_ros.core.types import FloatArray

MAX_CELL_M = 0.07
CYLINDER_SEGMENTS = 20
SPHERE_RINGS = 10
MAX_MESH_TRIANGLES = 3000


@dataclass(frozen=True)
class FaceBatch:
    """Faces with the same vertex count in a shape's own frame, and their outward normals."""

    vertices: FloatArray  # (faces, corners, 3)
    normals: FloatArray  # (faces, 3)
    two_sided: bool = False  # a mesh whose triangles may face either way: never culled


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


def _box(half: FloatArray, cell: float) -> list[FaceBatch]:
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
    return [FaceBatch(np.concatenate(quads), np.concatenate(normals))]


def _cylinder(radius: float, half_length: float, cell: float) -> list[FaceBatch]:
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
    batches = [FaceBatch(np.concatenate(sides), np.tile(side_normals, (rows, 1)))]
    for sign in (1.0, -1.0):
        cap = ring[:-1] + [0.0, 0.0, sign * half_length]
        if sign < 0:
            cap = cap[::-1]
        normal = np.array([[0.0, 0.0, sign]])
        if radius > cell:  # a fan of sectors sorts better than one large disc
            centre = np.array([0.0, 0.0, sign * half_length])
            fan = np.stack([np.repeat(centre[None], n, axis=0), cap, np.roll(cap, -1, axis=0)],
                           axis=1)
            batches.append(FaceBatch(fan, np.repeat(normal, n, axis=0)))
        else:
            batches.append(FaceBatch(cap[None], normal))
    return batches


def _sphere(radius: float, cell: float) -> list[FaceBatch]:
    rings = max(SPHERE_RINGS, _cells(math.pi * radius, cell))
    polar = np.linspace(0.0, math.pi, rings + 1)
    azimuth = np.linspace(0.0, 2.0 * math.pi, 2 * rings + 1)
    p, a = np.meshgrid(polar, azimuth, indexing='ij')
    points = np.stack([np.sin(p) * np.cos(a), np.sin(p) * np.sin(a), np.cos(p)], axis=-1)
    quads = np.stack([points[:-1, :-1], points[:-1, 1:], points[1:, 1:], points[1:, :-1]],
                     axis=2).reshape(-1, 4, 3)
    normals = quads.mean(axis=1)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return [FaceBatch(quads * radius, normals)]


def _triangles(vertices: FloatArray, triangles: npt.NDArray[np.int64]) -> list[FaceBatch]:
    corners = vertices[triangles]
    normals = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    length = np.linalg.norm(normals, axis=1)
    keep = length > 1e-12
    return [FaceBatch(corners[keep], normals[keep] / length[keep, None], two_sided=True)]


def _convex_faces(points: FloatArray, normals: FloatArray) -> list[FaceBatch]:
    """Faces of a convex polytope from its hull planes: the points on each plane, in order."""
    scale = max(float(np.ptp(points, axis=0).max()), 1e-9)
    middle = points.mean(axis=0)
    # Each plane's offset is where it supports the points, not coal's stored offsets: those
    # have the opposite sign (n·p = −offset), which matched only hulls centred on their frame.
    offsets = (points @ normals.T).max(axis=0)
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
    return [FaceBatch(np.array(faces[k]), np.array(face_normals[k])) for k in faces]


def shape_faces(geometry: coal.CollisionGeometry, cell: float = MAX_CELL_M) -> list[FaceBatch]:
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
                             np.asarray(geometry.normals(), dtype=float))
    box = local_box(geometry)
    if box is None:
        return []
    low, high = box
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high)) and np.all(high >= low)):
        return []
    return [FaceBatch(b.vertices + 0.5 * (low + high), b.normals)
            for b in _box(0.5 * (high - low), cell)]


@dataclass(frozen=True)
class Outline:
    """Edges of a shape in its own frame and the normals of the two faces meeting there.

    A crease (box edge, cylinder rim) shows when either face is seen; a smooth line (along a
    cylinder's side) only on the silhouette, when exactly one is.
    """

    segments: FloatArray  # (edges, 2, 3)
    normals: FloatArray  # (edges, 2, 3)
    crease: npt.NDArray[np.bool_]  # (edges,)


def shape_outline(geometry: coal.CollisionGeometry) -> Outline:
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
    return Outline(np.array(segments, dtype=float).reshape(-1, 2, 3),
                    np.array(normals, dtype=float).reshape(-1, 2, 3),
                    np.array(crease, dtype=bool))
