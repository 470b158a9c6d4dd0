"""A run as a JSON document: the part the CLI's ``--json`` and the node's summary share.

Keys: ``strategy, seed, sigma_rad, cost_mode, nominal_weight, com_margin_required,
collision_margin_required, stop_reason, explore_from, stats, nominal, local_maximum, postures,
warnings``. ``stats`` holds every :class:`~mpm_ros.core.search.RunStats` field. A posture is
:meth:`~mpm_ros.core.posture.Posture.to_json` plus, for minima, ``isolated``, ``hits``,
``flat_directions``, ``kkt_residual`` and ``min_curvature`` (their certificate), and for the
local maximum ``certified`` and ``kkt_residual``.
"""

from __future__ import annotations

from dataclasses import asdict
from typing import Any

from mpm_ros.core.minima import Minimum
from mpm_ros.core.problem import PostureProblem
from mpm_ros.core.search import RunResult


def minimum_json(problem: PostureProblem, minimum: Minimum) -> dict[str, Any]:
    """One certified minimum: its posture and its certificate."""
    return dict(problem.posture(minimum.x).to_json(), isolated=minimum.isolated,
                hits=minimum.hits, flat_directions=int(minimum.flat_directions.shape[0]),
                kkt_residual=minimum.kkt_residual, min_curvature=minimum.min_curvature)


def run_document(problem: PostureProblem, result: RunResult) -> dict[str, Any]:
    """The shared JSON document of a run (module docstring)."""
    settings = problem.settings
    maximum: dict[str, Any] | None = None
    if result.local_maximum is not None:
        maximum = problem.posture(result.local_maximum.x).to_json()
        certificate = result.maximum_certificate
        maximum['certified'] = certificate is not None and certificate.certified
        maximum['kkt_residual'] = certificate.kkt_residual if certificate is not None else None
    return {
        'strategy': result.strategy, 'seed': result.seed, 'sigma_rad': result.sigma,
        'cost_mode': settings.cost, 'nominal_weight': settings.nominal_weight,
        'com_margin_required': settings.com_margin,
        'collision_margin_required': settings.collision_margin,
        'stop_reason': result.stop_reason,
        'explore_from': dict(result.explore_from) if result.explore_from else None,
        'stats': asdict(result.stats),
        'nominal': problem.posture(result.nominal_x).to_json(),
        'local_maximum': maximum,
        'postures': [minimum_json(problem, m) for m in result.minima],
        'warnings': list(result.warnings),
    }


__all__ = ['minimum_json', 'run_document']
