"""The terms of the posture problem, one per module, each evaluated at an explicit Kinematics.

* :mod:`~mpm_ros.core.terms.static_torque`: the cost Σ τ² (contact, unconstrained-wrench or
  gravity mode; the contact mode's feet wrenches by a small QP);
* :mod:`~mpm_ros.core.terms.nominal`: the optional closeness term w · Σ (q_i − q_nom,i)²;
* :mod:`~mpm_ros.core.terms.feet`: the feet's 6D pose equalities;
* :mod:`~mpm_ros.core.terms.support_polygon`: the COM ground projection inside the support
  polygon, as rows <= 0;
* :mod:`~mpm_ros.core.terms.collisions`: signed distances >= margin, as rows <= 0.

A constraint term has ``dim`` rows, ``values(kin)`` and ``linearize(kin)`` (the values and
their dim × nv Jacobian in the tangent space); a cost term has ``value(kin)`` and
``linearize(kin)``. Every method reads only the :class:`~mpm_ros.core.kinematics.Kinematics` it is
given (and the term's own scratch data), so terms may be called in any order.
:class:`~mpm_ros.core.problem.PostureProblem` stacks them into the SQP's linearization.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from mpm_ros.core.kinematics import Kinematics
from mpm_ros.core.types import FloatArray


@dataclass(frozen=True)
class CostLinearization:
    """A cost term at one q: value, gradient, and the Jacobian of its residual.

    Attributes:
        value: the term's cost, in its own units ((N·m)² for torques).
        gradient: ∂value/∂v (nv), exact.
        residual_jacobian: R (k × nv) such that 2 RᵀR is the term's Gauss–Newton model of
            the cost curvature (PSD).

    """

    value: float
    gradient: FloatArray
    residual_jacobian: FloatArray


class CostTerm(Protocol):
    """A term of the cost f(q)."""

    def value(self, kin: Kinematics) -> float:
        """The cost at ``kin.q``."""

    def linearize(self, kin: Kinematics) -> CostLinearization:
        """Value, gradient and Gauss–Newton residual Jacobian (``kin`` with derivatives)."""


class ConstraintTerm(Protocol):
    """Rows h(q) = 0 or g(q) <= 0 of the problem."""

    @property
    def dim(self) -> int:
        """How many rows."""

    def values(self, kin: Kinematics) -> FloatArray:
        """The rows at ``kin.q`` (dim)."""

    def linearize(self, kin: Kinematics) -> tuple[FloatArray, FloatArray]:
        """The rows and their Jacobian (dim × nv) at ``kin.q`` (``kin`` with derivatives)."""


__all__ = ['ConstraintTerm', 'CostLinearization', 'CostTerm']
