"""Telling local minima apart: flat valleys and the distinctness rule.

Two minima a and b are the same when, in the compared coordinates (joint angles, radians),

    ‖(I − F Fᵀ)(x_b − x_a)‖₂ < threshold   and   |f_b − f_a| <= 0.05 max(|f_a|, |f_b|) + ε_f

where the columns of F span the flat directions of either minimum (eigenvectors of the reduced
Hessian of the Lagrangian with near-zero eigenvalue, from the minimum's certificate:
:mod:`mpm_ros.core.certificate`). Zero-torque minima often come as continua (a
balanced arm's yaw joints are free); projecting those directions out counts such a valley once
instead of once per sample of it. A minimum with no flat direction is *isolated*. ε_f is the
problem's cost resolution (costs closer than that are equal: 1e-6 of the robot's cost scale,
about 0.02 (N·m)² for WAREC-1).

A :class:`MinimaSet` can be told minima it must not keep (``excluded``: the chosen posture of a
run that looks for its neighbours): a candidate that is the same as one of them by this rule is
counted in ``returned`` and left out.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from mpm_ros.core.types import FloatArray

DEFAULT_DISTINCT_THRESHOLD = 0.1
COST_RELATIVE_TOLERANCE = 0.05


@dataclass(frozen=True)
class Minimum:
    """A certified local minimum.

    Attributes:
        x: the configuration (problem coordinates).
        coordinates: the compared coordinates (joint angles for robots).
        cost: f(x) in the problem's units ((N·m)² for robots).
        flat_directions: k × len(coordinates), orthonormal rows; empty when isolated.
        solve_index: index of the local solve that found it (its start's seed index).
        hits: how many local solves reached this minimum.
        kkt_residual: the certificate's relative first-order residual.
        min_curvature: the smallest eigenvalue of the reduced Hessian of the Lagrangian
            (scaled cost per rad²; inf when no direction is free).

    """

    x: FloatArray
    coordinates: FloatArray
    cost: float
    flat_directions: FloatArray
    solve_index: int
    hits: int = 1
    kkt_residual: float = 0.0
    min_curvature: float = float('inf')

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
                 cost_resolution: float = 1e-9, excluded: Sequence[Minimum] = ()) -> None:
        """Start empty; ``threshold`` in compared-coordinate units (radians).

        ``excluded``: minima never kept (module docstring); ``returned`` counts the candidates
        that were one of them.
        """
        self.threshold = threshold
        self.cost_resolution = cost_resolution
        self.excluded = tuple(excluded)
        self.returned = 0
        self._items: list[Minimum] = []

    def add(self, candidate: Minimum) -> bool:
        """Insert; True when it is a new distinct minimum (never when it is an excluded one)."""
        if any(same_minimum(e, candidate, self.threshold, self.cost_resolution)
               for e in self.excluded):
            self.returned += 1
            return False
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
