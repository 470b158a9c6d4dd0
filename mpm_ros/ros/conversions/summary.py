"""Results -> the JSON summary of the service (``~/suggest_postures``' message, ``~/summary``)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
import json
import math
from typing import Any

from mpm_ros.core.minima import Minimum
from mpm_ros.core.obstacles import Obstacle
from mpm_ros.core.posture import Posture
from mpm_ros.core.search import RunResult
from mpm_ros.core.selection import Suggestion

# Joints listed per suggestion as its largest changes from the nominal.
LARGEST_CHANGES = 3


def largest_changes(posture: Posture, nominal: Posture,
                    count: int = LARGEST_CHANGES) -> list[tuple[str, float]]:
    """The ``count`` joints that move most from the nominal: (name, change in rad), largest first.

    Joints are matched by name; ties keep the model order.
    """
    reference = dict(zip(nominal.joint_names, nominal.positions))
    changes = [(name, float(value) - reference[name])
               for name, value in zip(posture.joint_names, posture.positions)
               if name in reference]
    changes.sort(key=lambda change: -abs(change[1]))
    return changes[:count]


# Fields of Posture.to_json() that ~/suggestions already carries (the rest are details).
_CARRIED_BY_TRAJECTORY = ('joint_names', 'positions', 'torques')


def suggestion_summaries(postures: Sequence[Posture], suggestions: Sequence[Suggestion],
                         nominal: Posture, detailed: bool = False,
                         minima: Sequence[Minimum] = ()) -> list[dict[str, Any]]:
    """Describe the suggestions for the JSON summary, in the order of ``~/suggestions``.

    Each item: ``rank`` (its entry in ``~/postures``, 1 = the best), ``cost`` ((N·m)²),
    ``nominal_share`` (cost / the nominal's cost), ``min_distance_m`` (the closest checked
    pair), ``com_margin_m``, ``cell_size`` (minima it stands for), ``nearest_rad`` (joint-space
    distance to the nearest other suggestion) and ``largest_changes`` ([joint, rad] from the
    nominal, largest first); for the neighbours of a chosen posture also ``from_centre_rad``
    (joint-space distance to it); with ``minima`` (the run's, in the order of ``postures``) also
    ``kkt_residual`` (the certificate's relative first-order residual). With ``detailed`` also
    ``posture``: every other field of the posture's JSON (base pose, feet, ...), whatever the
    core reports.
    """
    out = []
    for suggestion in suggestions:
        posture = postures[suggestion.index]
        share = posture.cost / nominal.cost if nominal.cost > 0.0 else None
        item: dict[str, Any] = {
            'rank': suggestion.index + 1,
            'cost': _rounded(posture.cost, 3),
            'nominal_share': _rounded(share, 6),
            'min_distance_m': _rounded(posture.min_distance, 5),
            'com_margin_m': _rounded(posture.com_margin, 5),
            'cell_size': suggestion.cell_size,
            'nearest_rad': _rounded(suggestion.nearest),
            'largest_changes': [[name, _rounded(change)]
                                for name, change in largest_changes(posture, nominal)],
        }
        if suggestion.from_centre is not None:
            item['from_centre_rad'] = _rounded(suggestion.from_centre)
        if suggestion.index < len(minima):
            item['kkt_residual'] = _rounded(minima[suggestion.index].kkt_residual, 9)
        if detailed:
            item['posture'] = {k: v for k, v in posture.to_json().items()
                               if k not in _CARRIED_BY_TRAJECTORY}
        out.append(item)
    return out


def obstacle_to_json(obstacle: Obstacle) -> dict[str, Any]:
    """An obstacle as JSON: name, shape, dimensions (m), position (m), orientation_xyzw."""
    return {'name': obstacle.name, 'shape': obstacle.shape,
            'dimensions': list(obstacle.dimensions), 'position': list(obstacle.position),
            'orientation_xyzw': list(obstacle.orientation_xyzw)}


def _rounded(value: float | None, digits: int = 4) -> float | None:
    if value is None or not math.isfinite(value):
        return None
    return round(float(value), digits)


def posture_loads(posture: Posture) -> dict[str, Any]:
    """What holding a posture takes, for the summary (same order as ``costs``).

    ``max_torque_nm`` and its joint, ``effort_ratio`` (largest |τ| / the URDF's effort limit)
    and its joint, ``over_effort_limit``; ``max_deviation_rad`` from the nominal and its
    joint; per foot ``wrench`` (force N then moment N·m, sole frame), ``normal_force_n``,
    ``cop_margin_m`` (inside the sole; null when it would pull) and ``friction_use``
    (|f_t| / μ f_z).
    """
    return {
        'max_torque_nm': _rounded(posture.max_torque, 2),
        'max_torque_joint': posture.max_torque_joint,
        'effort_ratio': _rounded(posture.effort_ratio, 4),
        'effort_ratio_joint': posture.effort_ratio_joint,
        'over_effort_limit': posture.over_effort_limit,
        'max_deviation_rad': _rounded(posture.max_deviation, 4),
        'max_deviation_joint': posture.max_deviation_joint,
        'feet': [{'wrench': [_rounded(w, 3) for w in f.wrench],
                  'normal_force_n': _rounded(f.normal_force, 2),
                  'cop_margin_m': _rounded(f.cop_margin, 5),
                  'friction_use': _rounded(f.friction_use, 4)} for f in posture.feet],
    }


def run_summary(result: RunResult, postures: Sequence[Posture], nominal: Posture,
                obstacle_names: Sequence[str], nominal_overrides: int,
                input_warnings: Sequence[str], budget_s: float) -> dict[str, Any]:
    """Summarize a request for the service's ``message`` (a JSON object)."""
    stats = result.stats
    return {
        'postures': len(postures),
        'best_cost': _rounded(postures[0].cost, 3) if postures else None,
        'costs': [_rounded(p.cost, 3) for p in postures],
        'loads': [posture_loads(p) for p in postures],
        'nominal_cost': _rounded(nominal.cost, 3),
        'strategy': result.strategy,
        'seed': result.seed,
        'sigma_rad': _rounded(result.sigma),
        'budget_s': budget_s,
        'stop_reason': result.stop_reason,
        'elapsed_s': _rounded(stats.elapsed_s),
        'setup_s': _rounded(stats.setup_s),
        'time_to_first_s': _rounded(stats.time_to_first_s),
        'maximization_s': _rounded(stats.maximization_s),
        'local_solves': stats.local_solves,
        'converged': stats.converged,
        'stalled': stats.stalled,
        'feasible': stats.feasible,
        'certified': stats.certified,
        'kkt_residuals': [_rounded(m.kkt_residual, 9) for m in result.minima],
        'explore_from': dict(result.explore_from) if result.explore_from else None,
        'returned': stats.returned,
        'distinct': stats.distinct,
        'isolated': stats.isolated,
        'dropped': stats.dropped,
        'worker_failures': stats.worker_failures,
        'workers': stats.workers,
        'arm_solves': dict(stats.arm_solves),
        'obstacles': list(obstacle_names),
        'nominal_overrides': nominal_overrides,
        'warnings': list(result.warnings),
        'input_warnings': list(input_warnings),
    }


def to_json(document: Mapping[str, Any]) -> str:
    """Compact JSON; non-finite numbers become null so any JSON parser reads it."""
    def clean(value: Any) -> Any:
        if isinstance(value, float) and not math.isfinite(value):
            return None
        if isinstance(value, Mapping):
            return {str(k): clean(v) for k, v in value.items()}
        if isinstance(value, (list, tuple)):
            return [clean(v) for v in value]
        return value
    return json.dumps(clean(document), separators=(',', ':'), allow_nan=False)

