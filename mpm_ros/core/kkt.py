"""First-order optimality at a point: the best-fitting multipliers and their residual.

At x with the rows active within a tolerance (inequality rows, nonsmooth groups' pieces
included, and variable bounds), the multipliers that make

    ‖±∇f + J_hᵀν + J_Aᵀμ + w‖₂

smallest — ν free, μ >= 0, w >= 0 at an upper bound and <= 0 at a lower one — come from one
non-negative least squares. Used by the SQP when its line search can make no progress (is the
point first-order stationary after all?) and by the certificate, independently of any QP.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import nnls

from mpm_ros.core.linearization import Linearization
from mpm_ros.core.types import FloatArray


def null_space(rows: FloatArray, n: int) -> FloatArray:
    """Orthonormal basis (n × k) of the directions orthogonal to ``rows``."""
    if rows.shape[0] == 0:
        return np.eye(n)
    _, sing, vt = np.linalg.svd(rows)
    rank = int(np.sum(sing > 1e-9 * max(1.0, float(sing[0]))))
    return np.asarray(vt[rank:].T)


def first_order(lin: Linearization, sign: float, step_lower: FloatArray,
                step_upper: FloatArray, active_tolerance: float,
                ) -> tuple[float, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Best-fitting multipliers at ``lin``'s point and the absolute residual.

    Returns:
        (residual ‖∇L‖₂, ν, μ per row (0 where inactive), bound multipliers w (signed),
        the bound rows' activity mask as ±1/0 per tangent coordinate).

    """
    ev = lin.evaluation
    n = lin.gradient.shape[0]
    group_value = dict(zip((int(k) for k in ev.group_keys), ev.group_values))
    active = np.array([lin.ineq[r] >= -active_tolerance and
                       group_value.get(int(lin.ineq_groups[r]), 0.0) >= -active_tolerance
                       for r in range(lin.ineq.shape[0])], dtype=bool)
    at_lower = np.isfinite(step_lower) & (step_lower >= -active_tolerance)
    at_upper = np.isfinite(step_upper) & (step_upper <= active_tolerance)
    bound_sign = np.where(at_upper, 1.0, 0.0) - np.where(at_lower & ~at_upper, 1.0, 0.0)
    bound_rows = np.flatnonzero(bound_sign)
    m_eq = lin.eq_jacobian.shape[0]
    columns = [lin.eq_jacobian.T, -lin.eq_jacobian.T, lin.ineq_jacobian[active].T]
    bounds = np.zeros((n, bound_rows.size))
    bounds[bound_rows, np.arange(bound_rows.size)] = bound_sign[bound_rows]
    columns.append(bounds)
    matrix = np.hstack(columns)
    target = -sign * lin.gradient
    if matrix.shape[1]:
        coefficients, residual = nnls(matrix, target, maxiter=50 * matrix.shape[1])
    else:
        coefficients, residual = np.zeros(0), float(np.linalg.norm(target))
    eq_mult = coefficients[:m_eq] - coefficients[m_eq:2 * m_eq]
    n_active = int(active.sum())
    row_mult = np.zeros(lin.ineq.shape[0])
    row_mult[active] = coefficients[2 * m_eq:2 * m_eq + n_active]
    w = np.zeros(n)
    w[bound_rows] = bound_sign[bound_rows] * coefficients[2 * m_eq + n_active:]
    return float(residual), eq_mult, row_mult, w, bound_sign



__all__ = ['first_order', 'null_space']
