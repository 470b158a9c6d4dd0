"""Closeness to the nominal posture: w · Σ_i (q_i − q_nom,i)² over the actuated joints.

An optional cost term (``nominal_weight`` w in (N·m)² per rad², 0 by default so the paper's
problem stays the default) that keeps suggestions related to what the operator asked for. Its
residual is √w (q − q_nom) on the joint coordinates, so its Gauss–Newton model 2 w I on the
joints is also its exact Hessian.
"""

from __future__ import annotations

import math

import numpy as np

from mpm_ros.core.kinematics import Kinematics
from mpm_ros.core.terms import CostLinearization
from mpm_ros.core.types import BASE_NQ, BASE_NV, FloatArray


class NominalCloseness:
    """w · ‖q_joints − q_nom‖² (module docstring)."""

    def __init__(self, nominal_q: FloatArray, weight: float) -> None:
        """The nominal configuration (nq) and the weight w >= 0, (N·m)² per rad²."""
        self.nominal_joints = np.array(nominal_q[BASE_NQ:], dtype=float)
        self.weight = float(weight)
        self._residual_jacobian = np.hstack([
            np.zeros((self.nominal_joints.size, BASE_NV)),
            math.sqrt(self.weight) * np.eye(self.nominal_joints.size)])

    def kernel_config(self) -> dict[str, object]:
        """What the compiled kernel (:mod:`mpm_ros.core.native`) needs: nominal and weight."""
        return {'nominal_joints': self.nominal_joints, 'nominal_weight': self.weight}

    def deviation(self, q: FloatArray) -> FloatArray:
        """q_joints − q_nom, radians."""
        return np.asarray(q[BASE_NQ:] - self.nominal_joints)

    def value(self, kin: Kinematics) -> float:
        """W Σ (q_i − q_nom,i)², (N·m)²."""
        deviation = self.deviation(kin.q)
        return self.weight * float(deviation @ deviation)

    def linearize(self, kin: Kinematics) -> CostLinearization:
        """Value, gradient 2 w (q − q_nom) on the joints, residual Jacobian √w [0 I]."""
        deviation = self.deviation(kin.q)
        gradient = np.concatenate([np.zeros(BASE_NV), 2.0 * self.weight * deviation])
        return CostLinearization(self.weight * float(deviation @ deviation), gradient,
                                 self._residual_jacobian)


__all__ = ['NominalCloseness']
