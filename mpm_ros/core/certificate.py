"""Certificates of local optimality: only certified points are reported as minima (or maxima).

A point x is *certified* when

1. it passes the problem's nonlinear feasibility check (limits, feet, COM, distances >= 0);
2. it is first-order stationary: with the constraints active at x (rows within
   ``active_tolerance`` of their bound, the pieces of nonsmooth groups included) the
   multipliers that fit best — equality multipliers free, inequality and bound multipliers of
   the right sign, a non-negative least-squares problem independent of the solver that found x —
   leave a residual

       ‖±∇f + J_hᵀν + J_Aᵀμ + w‖₂ <= kkt_tolerance · gradient_scale;

3. it is second-order stationary: the Hessian of the Lagrangian (±f with those multipliers),
   reduced to the directions that keep the equalities and the strongly active rows (μ > 0)
   fixed, has no eigenvalue below −curvature_tolerance · gradient_scale. That Hessian comes
   from forward differences of the Lagrangian's gradient at fixed multipliers and fixed
   pieces, one per reduced direction.

The reduced Hessian also gives the point's *flat directions* (eigenvalues of magnitude below
``flat_tolerance`` · gradient_scale): a minimum with none is isolated; with some, it lies on a
valley of equal cost (a balanced limb's free yaw, a leg's self-motion) and is counted once per
valley. At a saddle the certificate returns the direction of most negative curvature, from
which a solver can go on downhill.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
import math
from typing import Protocol

import numpy as np

from mpm_ros.core.blas import one_blas_thread
from mpm_ros.core.errors import ConfigError
from mpm_ros.core.kkt import first_order, null_space
from mpm_ros.core.linearization import Linearization, Sense, SqpProblem
from mpm_ros.core.types import FloatArray

DESCENT_STEPS = (0.002, 0.01, 0.05)  # rad: the steps that try a descent direction


class CertifiableProblem(SqpProblem, Protocol):
    """What a certificate needs beyond the SQP protocol."""

    @property
    def compared_offset(self) -> int:
        """Index of the first compared coordinate in the tangent space (6 for a robot)."""

    def is_feasible(self, x: FloatArray) -> bool:
        """The nonlinear feasibility check."""

    def adopt(self, lin: Linearization, other: Linearization) -> Linearization:
        """``lin`` plus the nonsmooth groups' pieces of ``other`` it does not have."""

    def lagrangian_gradient(self, x: FloatArray, reference: Linearization, sign: float,
                            eq_multipliers: FloatArray,
                            row_multipliers: FloatArray) -> FloatArray:
        """±∇f(x) + J_h(x)ᵀν + Σ_r μ_r ∇g_r(x), the rows being ``reference``'s pieces at x."""

    def lagrangian_gradients(self, points: FloatArray, reference: Linearization, sign: float,
                             eq_multipliers: FloatArray,
                             row_multipliers: FloatArray) -> FloatArray:
        """:meth:`lagrangian_gradient` at each row of ``points``: one row per point."""


@dataclass(frozen=True)
class CertificateSettings:
    """Tolerances of a certificate.

    Attributes:
        kkt_tolerance: first-order residual, relative to the problem's gradient scale.
        active_tolerance: a row within this of its bound counts as active (metres, radians).
        curvature_tolerance: the reduced Hessian's smallest eigenvalue may not be below
            −this × gradient scale (per rad²).
        flat_tolerance: eigenvalues of magnitude below this × gradient scale are flat
            directions.
        strong_multiplier: multipliers above this make their row strongly active.
        difference_step: forward-difference step of the reduced Hessian (tangent units).

    """

    kkt_tolerance: float = 1e-4
    active_tolerance: float = 1e-5
    curvature_tolerance: float = 1e-4
    flat_tolerance: float = 1e-3
    strong_multiplier: float = 1e-6
    difference_step: float = 1e-6

    def __post_init__(self) -> None:
        """Refuse non-positive tolerances."""
        for name in ('kkt_tolerance', 'active_tolerance', 'curvature_tolerance',
                     'flat_tolerance', 'strong_multiplier', 'difference_step'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f'CertificateSettings.{name} must be finite and > 0, '
                                  f'got {value!r}')


@dataclass(frozen=True)
class Certificate:
    """The verdict on one point (module docstring).

    Attributes:
        certified: all three conditions hold.
        feasible: the nonlinear check passed.
        kkt_residual: the relative first-order residual.
        min_curvature: smallest eigenvalue of the reduced Hessian (inf when it is empty).
        reduced_dim: dimension of the reduced space.
        flat_directions: orthonormal rows in the compared coordinates (k × n_compared).
        reason: why it is not certified ('' when it is).
        descent_direction: at a saddle, the unit tangent direction of most negative curvature
            (None otherwise).

    """

    certified: bool
    feasible: bool
    kkt_residual: float
    min_curvature: float
    reduced_dim: int
    flat_directions: FloatArray
    reason: str = ''
    descent_direction: FloatArray | None = None


@one_blas_thread
def certify(problem: CertifiableProblem, x: FloatArray, sense: Sense = 'minimize',
            settings: CertificateSettings | None = None,
            hint: Linearization | None = None) -> Certificate:
    """Certify x as a local minimum (or maximum) of ``problem`` (module docstring).

    ``hint``: the solver's last linearization. Its pieces of nonsmooth groups (a distance's
    witnesses found elsewhere) may certify what x's own rows cannot: a piece can block a
    direction its group's true value does not (a mesh vertex against a face's plane, past the
    face's edge). So a point certified only with the hint's pieces must also survive its own
    rows' descent direction, tried in the true problem: a feasible step along it that lowers
    the cost refutes the certificate (``DESCENT_STEPS``).
    """
    s = settings or CertificateSettings()
    sign = 1.0 if sense == 'minimize' else -1.0
    n_compared = problem.tangent_dim - problem.compared_offset
    empty = np.zeros((0, n_compared))
    feasible = bool(np.all(np.isfinite(x))) and problem.is_feasible(x)
    if not feasible:
        return Certificate(False, False, math.inf, math.nan, 0, empty, 'infeasible')
    own = problem.linearize(problem.evaluate(x), True, False)
    verdict = _verdict(problem, x, own, sign, s)
    if verdict.certified or hint is None:
        return verdict
    adopted = problem.adopt(own, hint)
    if adopted is own:
        return verdict
    with_pieces = _verdict(problem, x, adopted, sign, s)
    if with_pieces.certified and verdict.descent_direction is not None and \
            _descends(problem, x, sign, verdict.descent_direction):
        return replace(verdict, reason=verdict.reason + ' (a step along it descends)')
    return with_pieces


def _verdict(problem: CertifiableProblem, x: FloatArray, lin: Linearization, sign: float,
             s: CertificateSettings) -> Certificate:
    """The first- and second-order conditions at x with the rows of ``lin``.

    Where they fail, the descent direction is the one of most negative curvature, or, at a
    point that is not first-order stationary, the NNLS residual −∇L: it descends to first
    order and keeps every active row (a Farkas certificate).
    """
    n_compared = problem.tangent_dim - problem.compared_offset
    empty = np.zeros((0, n_compared))
    if not lin.finite:
        return Certificate(False, True, math.inf, math.nan, 0, empty, 'non-finite derivatives')
    step_lower, step_upper = problem.step_bounds(x)
    residual, eq_mult, row_mult, w, bound_sign = first_order(
        lin, sign, step_lower, step_upper, s.active_tolerance)
    scale = problem.gradient_scale
    kkt = residual / scale
    reasons = []
    descent: FloatArray | None = None
    if kkt > s.kkt_tolerance:
        reasons.append(f'KKT residual {kkt:.1e} > {s.kkt_tolerance:g}')
        descent = -(sign * lin.gradient + lin.eq_jacobian.T @ eq_mult
                    + lin.ineq_jacobian.T @ row_mult + w)
    strong = row_mult > s.strong_multiplier
    held = np.abs(w) > s.strong_multiplier
    fixed_rows = [lin.eq_jacobian, lin.ineq_jacobian[strong]]
    fixed_rows.append(np.eye(problem.tangent_dim)[held])
    basis = null_space(np.vstack(fixed_rows), problem.tangent_dim)
    k = basis.shape[1]
    if k == 0:
        return Certificate(not reasons, True, kkt, math.inf, 0, empty, '; '.join(reasons),
                           descent)
    h = s.difference_step
    points = np.array([x] + [problem.integrate(x, h * basis[:, j]) for j in range(k)])
    gradients = problem.lagrangian_gradients(points, lin, sign, eq_mult, row_mult)
    columns = (gradients[1:] - gradients[0]).T / h
    reduced = basis.T @ columns
    reduced = 0.5 * (reduced + reduced.T)
    values, vectors = np.linalg.eigh(reduced)
    min_curvature = float(values[0])
    flat = _orthonormal_rows((basis @ vectors[:, np.abs(values) < s.flat_tolerance * scale])
                             [problem.compared_offset:])
    if min_curvature < -s.curvature_tolerance * scale:
        reasons.append(f'negative curvature {min_curvature:.1e}')
        descent = basis @ vectors[:, 0]
    return Certificate(not reasons, True, kkt, min_curvature, k, flat, '; '.join(reasons),
                       descent)


def _descends(problem: CertifiableProblem, x: FloatArray, sign: float,
              direction: FloatArray) -> bool:
    """A step along ±direction (``DESCENT_STEPS``, rad) reaches a feasible point of lower ±f."""
    value = sign * problem.evaluate(x).cost
    lower = value - 1e-10 * max(1.0, abs(value))  # below the rounding of a flat valley
    unit = direction / max(float(np.abs(direction).max()), 1e-12)
    for length in DESCENT_STEPS:
        for side in (1.0, -1.0):
            moved = problem.project(problem.integrate(x, side * length * unit))
            if moved is not None and sign * problem.evaluate(moved).cost < lower and \
                    problem.is_feasible(moved):
                return True
    return False


def _orthonormal_rows(columns: FloatArray) -> FloatArray:
    """The columns' span as orthonormal rows (rank-revealing QR)."""
    if columns.shape[1] == 0:
        return np.zeros((0, columns.shape[0]))
    q_mat, r_mat = np.linalg.qr(columns)
    keep = np.abs(np.diag(r_mat)) > 1e-6
    return np.asarray(q_mat[:, keep].T)


__all__ = ['CertifiableProblem', 'Certificate', 'CertificateSettings', 'certify']
