"""Telling local minima apart: flat valleys and the distinctness rule.

Two minima a and b are the same when, in the compared coordinates (joint angles, radians),

    ‖(I − F Fᵀ)(x_b − x_a)‖₂ < threshold   and   |f_b − f_a| <= 0.05 max(|f_a|, |f_b|) + ε_f

where the columns of F span the flat directions of either minimum (eigenvectors of the reduced
cost-curvature model with near-zero eigenvalue). Zero-torque minima often come as continua (a
balanced arm's yaw joints are free); projecting those directions out counts such a valley once
instead of once per sample of it. A minimum with no flat direction is *isolated*. ε_f is the
problem's cost resolution (costs closer than that are equal: 1e-6 of the robot's cost scale,
about 0.02 (N·m)² for WAREC-1).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from mpm_ros.core.types import FloatArray

DEFAULT_DISTINCT_THRESHOLD = 0.1
COST_RELATIVE_TOLERANCE = 0.05


def reduced_flat_directions(hessian: FloatArray, constraints: FloatArray,
                            joint_offset: int, tolerance: float = 1e-4) -> FloatArray:
    """Flat directions of a Hessian restricted to a constraint null space, in joint coordinates.

    Args:
        hessian: n × n model of the cost curvature in the tangent space.
        constraints: m × n Jacobian of the active constraints (rows may be dependent).
        joint_offset: index of the first compared coordinate in the tangent space.
        tolerance: eigenvalue threshold below which a direction counts as flat.

    Returns:
        k × (n − joint_offset) matrix with orthonormal rows.

    """
    n = hessian.shape[0]
    if constraints.size:
        _, sing, vt = np.linalg.svd(constraints)
        rank = int(np.sum(sing > 1e-8 * max(1.0, float(sing[0]))))
        basis = vt[rank:].T
    else:
        basis = np.eye(n)
    empty = np.zeros((0, n - joint_offset))
    if basis.shape[1] == 0:
        return empty
    values, vectors = np.linalg.eigh(basis.T @ hessian @ basis)
    flat = (basis @ vectors[:, values < tolerance])[joint_offset:]
    if flat.shape[1] == 0:
        return empty
    q_mat, r_mat = np.linalg.qr(flat)
    keep = np.abs(np.diag(r_mat)) > 1e-6
    return np.asarray(q_mat[:, keep].T)


@dataclass(frozen=True)
class Minimum:
    """A feasible local minimum.

    Attributes:
        x: the configuration (problem coordinates).
        coordinates: the compared coordinates (joint angles for robots).
        cost: f(x) in the problem's units ((N·m)² for robots).
        flat_directions: k × len(coordinates), orthonormal rows; empty when isolated.
        solve_index: index of the local solve that found it (its start's seed index).
        hits: how many local solves reached this minimum.

    """

    x: FloatArray
    coordinates: FloatArray
    cost: float
    flat_directions: FloatArray
    solve_index: int
    hits: int = 1

    @property
    def isolated(self) -> bool:
        """No flat direction: a point minimum rather than a valley."""
        return self.flat_directions.shape[0] == 0


def same_minimum(a: Minimum, b: Minimum, threshold: float, cost_resolution: float) -> bool:
    """The distinctness rule of the module docstring."""
    scale = max(abs(a.cost), abs(b.cost))
    if abs(a.cost - b.cost) > COST_RELATIVE_TOLERANCE * scale + cost_resolution:
        return False
    diff = b.coordinates - a.coordinates
    flat = np.vstack([a.flat_directions, b.flat_directions])
    if flat.shape[0]:
        q_mat, r_mat = np.linalg.qr(flat.T)
        q_mat = q_mat[:, np.abs(np.diag(r_mat)) > 1e-6]
        diff = diff - q_mat @ (q_mat.T @ diff)
    return bool(np.linalg.norm(diff) < threshold)


class MinimaSet:
    """The distinct minima found so far; a duplicate keeps the cheaper representative."""

    def __init__(self, threshold: float = DEFAULT_DISTINCT_THRESHOLD,
                 cost_resolution: float = 1e-9) -> None:
        """Start empty; ``threshold`` in compared-coordinate units (radians)."""
        self.threshold = threshold
        self.cost_resolution = cost_resolution
        self._items: list[Minimum] = []

    def add(self, candidate: Minimum) -> bool:
        """Insert; True when it is a new distinct minimum."""
        for k, kept in enumerate(self._items):
            if same_minimum(kept, candidate, self.threshold, self.cost_resolution):
                best = candidate if candidate.cost < kept.cost else kept
                self._items[k] = replace(best, hits=kept.hits + 1)
                return False
        self._items.append(candidate)
        return True

    def __len__(self) -> int:
        """Number of distinct minima."""
        return len(self._items)

    def sorted(self) -> tuple[Minimum, ...]:
        """By increasing cost."""
        return tuple(sorted(self._items, key=lambda m: m.cost))
