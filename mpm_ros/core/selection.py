"""Choosing k suggestions among the minima of a run: cheap, and far apart in joint space.

An operator wants a handful of *different* good postures, not hundreds. The rule, with its
defaults in brackets (:class:`SelectionRule`):

1. **Cheap.** The candidates are the minima whose cost is at most

       limit = best + max((cost_factor − 1) · |best|, cost_floor)       [cost_factor 2, floor 0]

   (with a non-negative best cost and no floor: within ``cost_factor`` times the best). The
   floor keeps the band from collapsing when the best cost is about zero: for postures,
   :meth:`SelectionRule.for_nominal` sets it to 5 % of the nominal posture's cost (certified
   minima of WAREC-1 cost about 1 % of it). The cheapest minimum is always a candidate.
2. **Far apart.** Greedy farthest-point selection (the 2-approximation of k-centre) on the
   Euclidean joint-space distance (radians): start with the cheapest; then repeatedly add the
   candidate whose distance to its nearest chosen one is largest. Ties go to the cheaper, then
   to the earlier in the input.
3. **Cheap within its neighbourhood.** Every candidate belongs to the *cell* of its nearest
   chosen one (a tie: the one chosen first). Each chosen one except the first is replaced by the
   cheapest member of its cell, so a cluster is represented by its best posture rather than by
   the outlier that farthest-point selection reaches first.
4. The suggestions are sorted by cost; each says which input it is, how many candidates its
   cell holds and how far the nearest other suggestion is.

With well-separated clusters (every cluster's diameter smaller than the distance between any
two clusters) and k equal to their number, step 2 picks one posture per cluster and step 3 the
cheapest of each. With fewer candidates than k, every candidate is suggested.

**Neighbours** ("more like this", a run around a chosen posture: :class:`Neighbourhood`). The
operator has chosen a posture and asks for others like it, so the rule changes:

1. the candidates cost at most ``rule.cost_limit(c)`` where c is the *chosen* posture's cost
   (cheaper than it, or within ``cost_factor`` times it, with :meth:`SelectionRule.for_neighbours`'
   floor of the problem's cost resolution); the chosen posture itself is never one (the run left
   out every minimum that is it again);
2. the suggestions are the k candidates nearest to the chosen posture (Euclidean joint-space
   distance, radians), nearest first (ties: the cheaper, then the earlier); each says how far
   it is from the chosen one (``from_centre``) and from the nearest other suggestion. None may
   qualify: then there are no suggestions.

Pure numpy: no robot, no ROS. :func:`select_minima` applies the rule to
:class:`~mpm_ros.core.minima.Minimum` objects, :func:`select_suggestions` and
:func:`select_neighbours` to plain arrays.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
import math

import numpy as np

from mpm_ros.core.errors import ConfigError, InvalidInputError
from mpm_ros.core.minima import Minimum
from mpm_ros.core.types import FloatArray

DEFAULT_SUGGESTIONS = 8
MAX_SUGGESTIONS = 50
DEFAULT_COST_FACTOR = 2.0
# The floor of the cost band for postures, as a share of the nominal posture's cost.
NOMINAL_SHARE_FLOOR = 0.05


@dataclass(frozen=True)
class SelectionRule:
    """How many suggestions, and how cheap (module docstring).

    Attributes:
        k: how many suggestions, 1 to :data:`MAX_SUGGESTIONS`.
        cost_factor: candidates cost at most ``cost_factor`` times the best (>= 1; 1 keeps only
            the minima as cheap as the best).
        cost_floor: candidates may always cost up to the best plus this (cost units, e.g.
            (N·m)², >= 0).

    """

    k: int = DEFAULT_SUGGESTIONS
    cost_factor: float = DEFAULT_COST_FACTOR
    cost_floor: float = 0.0

    def __post_init__(self) -> None:
        """Refuse values outside the documented ranges, with a reason."""
        if isinstance(self.k, bool) or not isinstance(self.k, (int, np.integer)) or \
                not 1 <= self.k <= MAX_SUGGESTIONS:
            raise ConfigError(f'suggestions must be an integer in [1, {MAX_SUGGESTIONS}], '
                              f'got {self.k!r}')
        if not (math.isfinite(self.cost_factor) and self.cost_factor >= 1.0):
            raise ConfigError(f'cost_factor must be finite and >= 1, got {self.cost_factor!r}')
        if not (math.isfinite(self.cost_floor) and self.cost_floor >= 0.0):
            raise ConfigError(f'cost_floor must be finite and >= 0, got {self.cost_floor!r}')

    @classmethod
    def for_nominal(cls, nominal_cost: float, k: int = DEFAULT_SUGGESTIONS,
                    cost_factor: float = DEFAULT_COST_FACTOR,
                    share: float = NOMINAL_SHARE_FLOOR) -> SelectionRule:
        """The rule for postures: the floor is ``share`` of the nominal's cost ((N·m)²)."""
        return cls(k=k, cost_factor=cost_factor, cost_floor=share * max(float(nominal_cost), 0.0))

    @classmethod
    def for_neighbours(cls, cost_resolution: float, k: int = DEFAULT_SUGGESTIONS,
                       cost_factor: float = DEFAULT_COST_FACTOR) -> SelectionRule:
        """The rule for the neighbours of a chosen posture: within ``cost_factor`` times its cost.

        The floor is the problem's cost resolution (costs closer than that are equal), so a
        chosen posture of cost about zero still has a band.
        """
        return cls(k=k, cost_factor=cost_factor, cost_floor=max(float(cost_resolution), 0.0))

    def cost_limit(self, best: float) -> float:
        """The highest candidate cost when the cheapest (or the chosen posture) costs ``best``."""
        return best + max((self.cost_factor - 1.0) * abs(best), self.cost_floor)


@dataclass(frozen=True)
class Neighbourhood:
    """The chosen posture whose neighbours a run looks for.

    Attributes:
        coordinates: its compared coordinates (joint angles, radians).
        cost: its cost (the band is measured from it).
        certified: it is a certified minimum (then the run left out every minimum that is it
            again).

    """

    coordinates: FloatArray
    cost: float
    certified: bool = False


@dataclass(frozen=True)
class Suggestion:
    """One chosen posture.

    Attributes:
        index: its position in the input (0-based; for a run's sorted minima, rank − 1).
        cost: its cost.
        cell_size: how many candidates it stands for (itself included).
        nearest: joint-space distance to the nearest other suggestion, radians (inf when it is
            the only one).
        from_centre: neighbours only: joint-space distance to the chosen posture, radians
            (None otherwise).

    """

    index: int
    cost: float
    cell_size: int
    nearest: float
    from_centre: float | None = None


def _checked(coordinates: FloatArray, costs: FloatArray) -> tuple[FloatArray, FloatArray]:
    points = np.asarray(coordinates, dtype=float)
    values = np.asarray(costs, dtype=float)
    if values.ndim != 1:
        raise InvalidInputError(f'costs must be a vector, got shape {values.shape}')
    if points.ndim != 2 or points.shape[0] != values.shape[0]:
        raise InvalidInputError(
            f'coordinates must be one row per cost ({values.shape[0]}), got shape '
            f'{points.shape}')
    if not (np.all(np.isfinite(points)) and np.all(np.isfinite(values))):
        raise InvalidInputError('coordinates and costs must be finite')
    return points, values


def select_suggestions(coordinates: FloatArray, costs: FloatArray,
                       rule: SelectionRule | None = None) -> tuple[Suggestion, ...]:
    """Choose up to ``rule.k`` cheap and mutually distant points (module docstring).

    Args:
        coordinates: n × d joint coordinates (radians), one row per minimum.
        costs: the n costs.
        rule: k, cost factor and floor; the defaults when None.

    Returns:
        The suggestions by increasing cost (ties: input order); empty when n is 0.

    Raises:
        InvalidInputError: shapes that do not match, or values that are not finite.

    """
    rule = rule or SelectionRule()
    points, values = _checked(coordinates, costs)
    if values.size == 0:
        return ()
    # Cheapest first, ties by input order: every later tie-break is "earlier in this order".
    order = np.lexsort((np.arange(values.size), values))
    limit = rule.cost_limit(float(values[order[0]]))
    candidates = order[values[order] <= limit]
    pts = points[candidates]

    chosen = [0]  # positions in ``candidates``
    nearest = np.linalg.norm(pts - pts[0], axis=1)
    while len(chosen) < min(rule.k, candidates.size):
        # Largest distance to the chosen set; argmax takes the first maximum, i.e. the
        # cheapest (candidates are sorted by cost).
        best = int(np.argmax(nearest))
        if nearest[best] <= 0.0 and best in chosen:
            best = next(i for i in range(candidates.size) if i not in chosen)
        chosen.append(best)
        nearest = np.minimum(nearest, np.linalg.norm(pts - pts[best], axis=1))

    # Cells: each candidate goes to its nearest chosen one (argmin: the first chosen on ties).
    distances = np.column_stack([np.linalg.norm(pts - pts[c], axis=1) for c in chosen])
    cell = np.argmin(distances, axis=1)
    cell[np.array(chosen)] = np.arange(len(chosen))  # duplicates of a point stay in their cell
    representatives = []
    for c in range(len(chosen)):
        members = np.flatnonzero(cell == c)
        # Members are in cost order: the first is the cell's cheapest (for the first cell, the
        # cheapest candidate of all, which is always suggested).
        representatives.append((int(members[0]), members.size))

    gaps = _gaps(pts[np.array([r for r, _ in representatives])])
    out = [Suggestion(index=int(candidates[r]), cost=float(values[candidates[r]]),
                      cell_size=int(size), nearest=float(gaps[i]))
           for i, (r, size) in enumerate(representatives)]
    return tuple(sorted(out, key=lambda s: (s.cost, s.index)))


def _gaps(points: FloatArray) -> FloatArray:
    """Each point's distance to its nearest other one (inf when it is alone)."""
    gaps = np.linalg.norm(points[:, None, :] - points[None, :, :], axis=2)
    np.fill_diagonal(gaps, np.inf)
    return gaps.min(axis=1)


def select_neighbours(coordinates: FloatArray, costs: FloatArray, around: Neighbourhood,
                      rule: SelectionRule | None = None) -> tuple[Suggestion, ...]:
    """The ``rule.k`` points nearest the chosen posture within its cost band (module docstring).

    Args:
        coordinates: n × d joint coordinates (radians), one row per minimum.
        costs: the n costs.
        around: the chosen posture (its coordinates, d of them, and cost).
        rule: k and the band; :meth:`SelectionRule.for_neighbours` is the one for postures.

    Returns:
        The suggestions, nearest first (``cell_size`` 1); empty when none is in the band.

    Raises:
        InvalidInputError: shapes that do not match, or values that are not finite.

    """
    rule = rule or SelectionRule()
    points, values = _checked(coordinates, costs)
    centre = np.asarray(around.coordinates, dtype=float)
    if values.size == 0:
        return ()
    if centre.shape != (points.shape[1],) or not np.all(np.isfinite(centre)) or \
            not math.isfinite(around.cost):
        raise InvalidInputError(f'the chosen posture must be {points.shape[1]} finite '
                                f'coordinates and a finite cost, got shape {centre.shape}')
    distances = np.linalg.norm(points - centre, axis=1)
    limit = rule.cost_limit(float(around.cost))
    candidates = [i for i in np.lexsort((np.arange(values.size), values, distances))
                  if values[i] <= limit][:rule.k]
    if not candidates:
        return ()
    gaps = _gaps(points[candidates])
    return tuple(Suggestion(index=int(i), cost=float(values[i]), cell_size=1,
                            nearest=float(gap), from_centre=float(distances[i]))
                 for i, gap in zip(candidates, gaps))


def select_minima(minima: Sequence[Minimum], rule: SelectionRule | None = None,
                  around: Neighbourhood | None = None) -> tuple[Suggestion, ...]:
    """:func:`select_suggestions` on minima (their ``coordinates`` and ``cost``).

    With ``around`` (a run looking for a chosen posture's neighbours): :func:`select_neighbours`.
    ``index`` is the position in ``minima``: for a run's ``RunResult.minima`` (sorted by cost)
    the suggestion is posture ``index + 1`` of the node's ``~/postures``.
    """
    if not minima:
        return ()
    coordinates = np.vstack([m.coordinates for m in minima])
    costs = np.array([m.cost for m in minima])
    if around is not None:
        return select_neighbours(coordinates, costs, around, rule)
    return select_suggestions(coordinates, costs, rule)


__all__ = ['DEFAULT_COST_FACTOR', 'DEFAULT_SUGGESTIONS', 'MAX_SUGGESTIONS', 'NOMINAL_SHARE_FLOOR',
           'Neighbourhood', 'SelectionRule', 'Suggestion', 'select_minima', 'select_neighbours',
           'select_suggestions']
