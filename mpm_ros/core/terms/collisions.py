"""Signed distances keep their margin: margin − d_k(q) <= 0 for every checked pair k.

The checked pairs are the robot's self pairs (unless switched off) and every robot geometry
against every obstacle. Each pair is one inequality *group* of the SQP: its value is
margin − d_k(q), the signed distance from coal (GJK/EPA) at q.

A distance between convex bodies is the minimum over smooth *pieces* — the separation of two
surface points fixed on their bodies, measured along a normal fixed in the first body,

    φ(q) = n_aᵀ (p_b(q) − p_a(q)),

and it is not differentiable where the nearest points jump (an arm lying flat along a leg: the
nearest points can sit at either end). Rows are therefore pieces:

* the *witness piece* of each pair near contact (slot 0): coal's nearest points and normal at q,
  whose value is the distance itself and whose gradient is the distance's gradient where it
  has one, n_aᵀ (J_b(p_b) − J_a(p_a));
* with ``refine``, the *probed pieces* of the pairs within ``probe_band`` of their margin
  (slots 1–4): the nearest points after tilting the second body by ±``PROBE_ANGLE`` about the
  two axes orthogonal to the normal, through the witness point — the other pieces a small
  motion would make the nearest (the far end of a flat contact, the other edge of a face);
* the pieces a rejected step met (slots 5–7, :meth:`Collisions.novel`): the witnesses at a
  trial point that no piece of the model had predicted.

Pieces are stored in their geometries' frames, so a piece can be evaluated at any q (the
certificate differentiates the Lagrangian along fixed pieces). A bounding-sphere test discards
far pairs before any exact query; pairs within margin + ``activation_distance`` are linearized.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
import warnings

import coal
import numpy as np
import numpy.typing as npt
import pinocchio as pin

from mpm_ros.core.kinematics import Kinematics
from mpm_ros.core.obstacles import Obstacle
from mpm_ros.core.robot import RobotModel
from mpm_ros.core.types import FloatArray

OBSTACLE_PREFIX = 'obstacle:'
GROUND_NAME = 'ground:z<=0'  # no obstacle's name can clash: theirs carry OBSTACLE_PREFIX
GROUND_DEEPEST_M = 1e3  # a failed ground query (never seen: coal's is analytic) reads this deep
PROBE_ANGLE = 1e-3  # rad: large against GJK's 1e-7 m tolerance over a 0.1 m body
PROBE_SLOTS = 4
SLOTS_PER_PAIR = 8  # row key = SLOTS_PER_PAIR · pair + slot
ENRICHMENT_SLOTS = (5, 6, 7)  # pieces learned from failed trial steps
SAME_POINT_M = 1e-4  # probed pieces closer than this to a known one add nothing
IntArray = npt.NDArray[np.intp]


def collision_geometry(robot: RobotModel, obstacles: Sequence[Obstacle], self_collision: bool,
                       ground: bool = True) -> tuple[pin.GeometryModel, list[tuple[int, int]]]:
    """The robot's collision model with the obstacles added, and the pairs to check.

    With ``ground``, the ground is the half-space z <= 0 (world frame: the soles' plane), paired
    with every robot geometry except those of the feet (the bodies carrying the sole frames,
    which stand on it and never move relative to it).
    """
    geom_model = robot.collision_model.copy()
    robot_geoms = len(geom_model.geometryObjects)
    pairs = list(robot.self_collision_pairs) if self_collision else []
    if ground:
        plane = pin.GeometryObject(GROUND_NAME, 0, 0, pin.SE3.Identity(),
                                   coal.Halfspace(np.array([0.0, 0.0, 1.0]), 0.0))
        gid = geom_model.addGeometryObject(plane)
        feet = {robot.model.frames[f].parentJoint for f in robot.foot_frame_ids}
        pairs.extend((g, gid) for g in range(robot_geoms)
                     if geom_model.geometryObjects[g].parentJoint not in feet)
    for obstacle in obstacles:
        obj = pin.GeometryObject(f'{OBSTACLE_PREFIX}{obstacle.name}', 0, 0,
                                 obstacle.placement(), obstacle.geometry())
        gid = geom_model.addGeometryObject(obj)
        # Obstacles sit on the universe joint, the floating base's parent: pair them with
        # every robot geometry explicitly rather than through a parent-child filter.
        pairs.extend((g, gid) for g in range(robot_geoms))
    geom_model.removeAllCollisionPairs()
    for a, b in pairs:
        geom_model.addCollisionPair(pin.CollisionPair(a, b))
    return geom_model, pairs


@dataclass(frozen=True)
class Pieces:
    """Smooth pieces of pair distances (module docstring), one per entry.

    Attributes:
        pairs: the pair of each piece.
        slots: 0 for a witness piece, 1–4 for a probed one.
        points_a: the piece's point on the pair's first geometry, in that geometry's frame.
        points_b: its point on the second geometry, in the second geometry's frame.
        normals_a: the normal (first to second body), in the first geometry's frame.

    """

    pairs: IntArray
    slots: IntArray
    points_a: FloatArray
    points_b: FloatArray
    normals_a: FloatArray

    @property
    def keys(self) -> IntArray:
        """A stable row id per piece: SLOTS_PER_PAIR · pair + slot."""
        return SLOTS_PER_PAIR * self.pairs + self.slots

    def __len__(self) -> int:
        """Number of pieces."""
        return int(self.pairs.size)

    @staticmethod
    def concatenate(parts: Sequence[Pieces]) -> Pieces:
        """The pieces of ``parts``, in order."""
        return Pieces(np.concatenate([p.pairs for p in parts]).astype(np.intp),
                      np.concatenate([p.slots for p in parts]).astype(np.intp),
                      np.vstack([p.points_a for p in parts]),
                      np.vstack([p.points_b for p in parts]),
                      np.vstack([p.normals_a for p in parts]))


def _no_pieces() -> Pieces:
    empty = np.zeros((0, 3))
    return Pieces(np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp), empty, empty, empty)


@dataclass(frozen=True)
class PairState:
    """The pairs near contact at one q and their distances (witness pieces on demand)."""

    pairs: IntArray
    distances: FloatArray


def _cross(a: FloatArray, b: FloatArray) -> FloatArray:
    """Row-wise a × b (np.cross is slow on small arrays)."""
    return np.stack([a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
                     a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                     a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]], axis=1)


class Collisions:
    """The collision groups of the problem and the distance queries behind them."""

    def __init__(self, model: pin.Model, geom_model: pin.GeometryModel,
                 pairs: Sequence[tuple[int, int]], margin: float, activation_distance: float,
                 probe_band: float) -> None:
        """Check ``pairs`` of ``geom_model`` (its collision pairs, in that order).

        Args:
            model: the robot's kinematic model.
            geom_model: the collision geometry, obstacles included.
            pairs: the geometry index pairs, as added to ``geom_model``.
            margin: the signed distance kept on every pair, metres.
            activation_distance: pairs closer than margin + this are linearized, metres.
            probe_band: pairs closer than margin + this get probed pieces, metres.

        """
        self.model = model
        self.geom_model = geom_model
        self.margin = margin
        self.activation_distance = activation_distance
        self.probe_band = probe_band
        self._geom_data = pin.GeometryData(geom_model)
        for request in self._geom_data.distanceRequests:
            request.enable_signed_distance = True
            # Repeatable distances: no GJK guess carried over from the previous query.
            request.gjk_initial_guess = coal.GJKInitialGuess.DefaultGuess
            with warnings.catch_warnings():
                # Deprecated in coal 3, but still defaults to True and still overrides the
                # initial-guess setting: switched off explicitly, or results drift by ~1e-7.
                warnings.simplefilter('ignore', DeprecationWarning)
                request.enable_cached_gjk_guess = False
            # 1e-6 m (the default) makes distance differences noisy; below 1e-8 GJK can fail.
            request.gjk_tolerance = 1e-7
            request.epa_tolerance = 1e-7
        objects = geom_model.geometryObjects
        self.pairs = np.array(pairs, dtype=np.intp).reshape(-1, 2)
        self._first = self.pairs[:, 0].copy()
        self._second = self.pairs[:, 1].copy()
        self._pair_joints = np.array(
            [[objects[a].parentJoint, objects[b].parentJoint] for a, b in pairs],
            dtype=np.intp).reshape(-1, 2)
        self.labels = [self._label(a) + ' / ' + self._label(b) for a, b in pairs]
        centers, radii = [], []
        for geom in objects:
            if geom.name == GROUND_NAME:
                # Unbounded: ground pairs are culled by height instead (candidates()).
                centers.append(np.zeros(3))
                radii.append(0.0)
                continue
            geom.geometry.computeLocalAABB()
            centers.append(np.asarray(geom.geometry.aabb_center, dtype=float).copy())
            radii.append(float(geom.geometry.aabb_radius))
        ground_ids = [g for g, geom in enumerate(objects) if geom.name == GROUND_NAME]
        self._ground_pairs = np.isin(self._second, ground_ids)
        self._geom_centers = np.array(centers).reshape(-1, 3)
        # Primitives are centred on their frame: their bounding spheres need no offset.
        self._centred = bool(np.all(self._geom_centers == 0.0))
        self._queried: FloatArray | None = None  # the q of the last batch of distance queries
        radius = np.array(radii)
        self._radii = radius
        self._pair_radii = radius[self._first] + radius[self._second] if pairs else \
            np.zeros(0)
        self._deepest = np.where(self._ground_pairs, -GROUND_DEEPEST_M, -self._pair_radii)
        # Row j: the velocity columns that move joint j (its support chain); universe: none.
        masks = np.zeros((model.njoints, model.nv))
        for joint in range(1, model.njoints):
            for ancestor in model.supports[joint]:
                if ancestor > 0:
                    start = model.idx_vs[ancestor]
                    masks[joint, start:start + model.nvs[ancestor]] = 1.0
        self._support_masks = masks
        axes = ([1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0, 0.0])
        self._tilts = [np.asarray(pin.exp3(PROBE_ANGLE * np.array(a))) for a in axes]

    def kernel_config(self) -> dict[str, object]:
        """What the compiled kernel (:mod:`mpm_ros.core.native`) needs: pairs and culling data."""
        return {'pairs': self.pairs.astype(float).reshape(-1, 2),
                'pair_radii': np.asarray(self._pair_radii, dtype=float),
                'ground_pairs': self._ground_pairs.astype(float),
                'deepest': np.asarray(self._deepest, dtype=float),
                'geom_centers': self._geom_centers, 'geom_radii': self._radii,
                'pair_joints': self._pair_joints.astype(float).reshape(-1, 2),
                'support_masks': self._support_masks, 'margin': self.margin,
                'activation_distance': self.activation_distance, 'probe_band': self.probe_band,
                'tilts': np.vstack(self._tilts)}

    @property
    def query_data(self) -> pin.GeometryData:
        """The distance queries' data, with their request settings (the kernel copies it)."""
        return self._geom_data

    def _label(self, gid: int) -> str:
        geom = self.geom_model.geometryObjects[gid]
        if geom.name == GROUND_NAME:
            return 'the ground'
        if geom.name.startswith(OBSTACLE_PREFIX):
            return f"obstacle '{geom.name.removeprefix(OBSTACLE_PREFIX)}'"
        return str(self.model.frames[geom.parentFrame].name)

    @property
    def count(self) -> int:
        """Number of checked pairs."""
        return int(self.pairs.shape[0])

    def _place(self, kin: Kinematics) -> None:
        """Put the query geometries where ``kin`` has them (one copy of the whole vector)."""
        self._geom_data.oMg = kin.geometry_placements

    def distances(self, kin: Kinematics) -> FloatArray:
        """Signed distances of every checked pair, metres."""
        self._place(kin)
        pin.computeDistances(self.geom_model, self._geom_data)
        self._queried = kin.q
        return self._plausible(kin, np.arange(self.count),
                               np.array([r.min_distance for r in self._geom_data.distanceResults]))

    def _plausible(self, kin: Kinematics, pairs: IntArray, distances: FloatArray) -> FloatArray:
        """Distances with coal's failed penetration queries replaced by the spheres' clearance.

        When EPA fails on a deep overlap coal reports −DBL_MAX, nearest points and normal of
        the same size (measured: 1 in 600 uniform starts on WAREC-1), which would pass as data
        into the QPs. Such a pair reads as the clearance of its bounding spheres instead: a
        lower bound on the signed distance (a translation of that length separates the spheres
        and so the bodies), negative since they overlap, and the value of its fallback piece.
        """
        failed = ~self._answered(pairs, distances)
        if not failed.any():
            return distances
        plausible = distances.copy()
        plausible[failed] = self._sphere_pieces(kin, pairs[failed])[3]
        return plausible

    def _answered(self, pairs: IntArray, distances: FloatArray) -> npt.NDArray[np.bool_]:
        """Whether each query answered: a finite distance no deeper than the pair can overlap."""
        return np.isfinite(distances) & (distances >= self._deepest[pairs])

    def _sphere_pieces(self, kin: Kinematics, pairs: IntArray,
                       ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Each pair's bounding-sphere piece in the world: points a, b, normal (a to b), gap.

        a and b are the spheres' points along the line of their centres, so nᵀ(b − a) is the
        spheres' clearance; against the ground the normal points down and b lies under a.
        """
        oMg = kin.geometry_placements
        first, second = self._first[pairs], self._second[pairs]
        centers_a = np.array([oMg[int(g)].act(self._geom_centers[g]) for g in first])
        centers_b = np.array([oMg[int(g)].act(self._geom_centers[g]) for g in second])
        radii = self._radii
        gap = centers_b - centers_a
        length = np.linalg.norm(gap, axis=1)
        down = np.array([0.0, 0.0, -1.0])
        normals = np.where((length > 0.0)[:, None], gap / np.maximum(length, 1e-300)[:, None],
                           down)
        ground = self._ground_pairs[pairs]
        normals[ground] = down
        a = centers_a + radii[first][:, None] * normals
        b = centers_b - radii[second][:, None] * normals
        b[ground] = a[ground] * np.array([1.0, 1.0, 0.0])
        clearance = np.where(ground, a[:, 2], length - radii[first] - radii[second])
        return a, b, normals, clearance

    def candidates(self, kin: Kinematics, reach: float) -> IntArray:
        """Pairs whose bounding spheres are within ``reach`` (m) of each other."""
        oMg = kin.geometry_placements
        if self._centred:
            centers = np.array([placement.translation for placement in oMg])
        else:
            centers = np.array([oMg[g].act(c) for g, c in enumerate(self._geom_centers)])
        gap = centers[self._first] - centers[self._second]
        clearance = np.sqrt(np.einsum('ij,ij->i', gap, gap)) - self._pair_radii
        # A ground pair's clearance is its geometry's bounding sphere's height above z = 0.
        clearance[self._ground_pairs] = gap[self._ground_pairs, 2] - \
            self._pair_radii[self._ground_pairs]
        return np.flatnonzero(clearance < reach)

    def evaluate(self, kin: Kinematics) -> PairState:
        """The pairs within margin + activation distance and their distances."""
        reach = self.margin + self.activation_distance
        candidates = self.candidates(kin, reach)
        self._place(kin)
        distances = self._plausible(kin, candidates, np.array([pin.computeDistance(
            self.geom_model, self._geom_data, int(k)).min_distance for k in candidates]))
        self._queried = kin.q
        near = distances < reach
        return PairState(candidates[near], distances[near])

    def evaluate_pairs(self, kin: Kinematics, pairs: Sequence[int]) -> PairState:
        """Exactly the pairs ``pairs``, in that order, and their distances."""
        self._place(kin)
        self._queried = None
        chosen = np.asarray(pairs, dtype=np.intp)
        return PairState(chosen, self._plausible(kin, chosen, np.array([pin.computeDistance(
            self.geom_model, self._geom_data, int(k)).min_distance for k in chosen])))

    def witnesses(self, kin: Kinematics, state: PairState) -> Pieces:
        """The witness piece (slot 0) of each of ``state``'s pairs at ``kin``.

        The nearest points are queried again here rather than kept by :meth:`evaluate`: most
        evaluated points are trial steps whose derivatives are never needed.
        """
        if not state.pairs.size:
            return _no_pieces()
        # The last queries were at this very point (the step the line search just accepted):
        # their results are still in the query data.
        fresh = self._queried is not None and np.array_equal(self._queried, kin.q)
        if not fresh:
            self._place(kin)
        results = self._geom_data.distanceResults
        queried = [results[int(k)] if fresh else
                   pin.computeDistance(self.geom_model, self._geom_data, int(k))
                   for k in state.pairs]
        points_a = np.array([result.getNearestPoint1() for result in queried])
        points_b = np.array([result.getNearestPoint2() for result in queried])
        normals = np.array([result.normal for result in queried])
        failed = ~self._answered(state.pairs, np.array([r.min_distance for r in queried])) | \
            ~np.isfinite(points_a).all(axis=1) | ~np.isfinite(points_b).all(axis=1) | \
            ~np.isfinite(normals).all(axis=1)
        if failed.any():
            fallback = self._sphere_pieces(kin, state.pairs[failed])
            points_a[failed], points_b[failed], normals[failed] = fallback[:3]
        rot_a, pos_a, rot_b, pos_b = self._frames(kin, state.pairs)
        return Pieces(state.pairs, np.zeros(state.pairs.size, dtype=np.intp),
                      np.einsum('kji,kj->ki', rot_a, points_a - pos_a),
                      np.einsum('kji,kj->ki', rot_b, points_b - pos_b),
                      np.einsum('kji,kj->ki', rot_a, normals))

    def near_margin(self, state: PairState) -> PairState:
        """The pairs of ``state`` within the probe band of their margin."""
        close = state.distances < self.margin + self.probe_band
        return PairState(state.pairs[close], state.distances[close])

    def novel(self, known: Pieces, found: Pieces) -> Pieces:
        """The pieces of ``found`` that are not already in ``known``, in enrichment slots.

        A found piece is known when a piece of the same pair has both points within
        ``SAME_POINT_M``; the new ones take slots 5, 6, 7 of their pair (at most three).
        """
        keep: list[int] = []
        slots: list[int] = []
        for i in range(len(found)):
            pair = found.pairs[i]
            same = known.pairs == pair
            if np.any((np.abs(known.points_a[same] - found.points_a[i]).max(axis=1)
                       < SAME_POINT_M) &
                      (np.abs(known.points_b[same] - found.points_b[i]).max(axis=1)
                       < SAME_POINT_M)):
                continue
            used = {int(s) for s in known.slots[same]} | \
                {s for j, s in zip(keep, slots) if found.pairs[j] == pair}
            free = [s for s in ENRICHMENT_SLOTS if s not in used]
            if free:
                keep.append(i)
                slots.append(free[0])
        chosen = np.array(keep, dtype=np.intp)
        return Pieces(found.pairs[chosen], np.array(slots, dtype=np.intp),
                      found.points_a[chosen], found.points_b[chosen], found.normals_a[chosen])

    def values(self, state: PairState) -> FloatArray:
        """Each near pair's group value, margin − d_k (metres)."""
        return self.margin - state.distances

    def probe(self, kin: Kinematics, state: PairState, witnesses: Pieces) -> Pieces:
        """The probed pieces of the pairs within the probe band (module docstring)."""
        close = np.flatnonzero(state.distances < self.margin + self.probe_band)
        if not close.size:
            return _no_pieces()
        self._place(kin)
        self._queried = None
        oMg = kin.geometry_placements
        found: list[tuple[int, int, FloatArray, FloatArray, FloatArray]] = []
        for i in close:
            k = int(state.pairs[i])
            first = oMg[int(self._first[k])]
            second = oMg[int(self._second[k])]
            b_world = second.act(witnesses.points_b[i])
            normal = first.rotation @ witnesses.normals_a[i]
            frame = _tangent_frame(normal)
            known = [(witnesses.points_a[i], witnesses.points_b[i])]
            for slot, tilt in enumerate(self._tilts, start=1):
                rotation = frame @ tilt @ frame.T
                tilted = pin.SE3(rotation @ second.rotation,
                                 rotation @ (second.translation - b_world) + b_world)
                self._geom_data.oMg[int(self._second[k])] = tilted
                result = pin.computeDistance(self.geom_model, self._geom_data, k)
                if not self._answered(np.array([k]), np.array([result.min_distance]))[0]:
                    continue  # a failed query adds no piece (the witness has the fallback)
                point_a = first.actInv(np.array(result.getNearestPoint1()))
                point_b = tilted.actInv(np.array(result.getNearestPoint2()))
                if any(np.abs(point_a - a).max() < SAME_POINT_M and
                       np.abs(point_b - b).max() < SAME_POINT_M for a, b in known):
                    continue
                known.append((point_a, point_b))
                found.append((k, slot, point_a, point_b,
                              first.rotation.T @ np.array(result.normal)))
            self._geom_data.oMg[int(self._second[k])] = second
        if not found:
            return _no_pieces()
        return Pieces(np.array([f[0] for f in found], dtype=np.intp),
                      np.array([f[1] for f in found], dtype=np.intp),
                      np.array([f[2] for f in found]), np.array([f[3] for f in found]),
                      np.array([f[4] for f in found]))

    def _frames(self, kin: Kinematics, pairs: IntArray,
                ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Rotations and positions of each pair's first and second geometry at ``kin``."""
        oMg = kin.geometry_placements
        first, second = self._first[pairs], self._second[pairs]
        return (np.array([oMg[int(g)].rotation for g in first]),
                np.array([oMg[int(g)].translation for g in first]),
                np.array([oMg[int(g)].rotation for g in second]),
                np.array([oMg[int(g)].translation for g in second]))

    def rows(self, kin: Kinematics, pieces: Pieces) -> tuple[FloatArray, FloatArray]:
        """Each piece's row margin − φ at ``kin`` and its gradient (``kin`` with derivatives)."""
        if not len(pieces):
            return np.zeros(0), np.zeros((0, self.model.nv))
        rot_a, pos_a, rot_b, pos_b = self._frames(kin, pieces.pairs)
        a = np.einsum('kij,kj->ki', rot_a, pieces.points_a) + pos_a
        b = np.einsum('kij,kj->ki', rot_b, pieces.points_b) + pos_b
        normals = np.einsum('kij,kj->ki', rot_a, pieces.normals_a)
        values = self.margin - np.einsum('ij,ij->i', normals, b - a)
        jac = kin.world_jacobians()
        joints = self._pair_joints[pieces.pairs]
        linear = normals @ jac[:3]
        # dφ = nᵀ(v_b − v_a) + (ω_a × n)ᵀ(b − a), with v_p = v_O + ω × p and n turning with a;
        # the second term vanishes at the piece's own witness point (b − a ∥ n).
        rows_a = (linear + (_cross(a, normals) - _cross(normals, b - a)) @ jac[3:]) * \
            self._support_masks[joints[:, 0]]
        rows_b = (linear + _cross(b, normals) @ jac[3:]) * self._support_masks[joints[:, 1]]
        return values, rows_a - rows_b


def _tangent_frame(normal: FloatArray) -> FloatArray:
    """An orthonormal frame (columns t₁, t₂, n) with n the given unit normal."""
    if abs(normal[0]) < 0.9:
        t1 = np.array([0.0, normal[2], -normal[1]])
    else:
        t1 = np.array([-normal[2], 0.0, normal[0]])
    t1 /= np.sqrt(t1 @ t1)
    t2 = np.array([normal[1] * t1[2] - normal[2] * t1[1], normal[2] * t1[0] - normal[0] * t1[2],
                   normal[0] * t1[1] - normal[1] * t1[0]])
    return np.stack([t1, t2, normal], axis=1)


__all__ = ['Collisions', 'GROUND_NAME', 'OBSTACLE_PREFIX', 'PairState', 'Pieces', 'SLOTS_PER_PAIR',
           'collision_geometry']
