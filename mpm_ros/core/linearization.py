"""What a local solver sees of a problem: values and first derivatives at one point.

:class:`Evaluation` (values: the merit and the line search need only these) and
:class:`Linearization` (first derivatives, the rows of the QP) are the data the SQP
(:mod:`mpm_ros.core.sqp`), the first-order test (:mod:`mpm_ros.core.kkt`), the certificate and
the reference solver share; :class:`SqpProblem` is the protocol a problem implements to produce
them. They live apart from the solver so that every one of those modules can import them
without importing the others.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any, Literal, Protocol

import numpy as np

from mpm_ros.core.types import FloatArray

Sense = Literal['minimize', 'maximize']
IntArray = Any  # numpy int64 arrays (row and group keys)


@dataclass(frozen=True)
class Evaluation:
    """Values at one point: all the merit and the line search need.

    Attributes:
        x: the point.
        cost: f(x), in the problem's (scaled) units.
        eq: h(x).
        group_keys: a stable id per inequality group present at x (e.g. a collision pair).
        group_values: each group's true value g_k(x) (<= 0 when satisfied).
        state: the problem's own cache, for :meth:`SqpProblem.linearize`.

    """

    x: FloatArray
    cost: float
    eq: FloatArray
    group_keys: IntArray
    group_values: FloatArray
    state: Any = None

    # The merit and the line search read these several times per point: computed once each.
    @cached_property
    def violation(self) -> float:
        """‖h‖₁ + Σ_k max(g_k, 0)."""
        return float(np.abs(self.eq).sum() + np.maximum(self.group_values, 0.0).sum())

    @cached_property
    def eq_violation(self) -> float:
        """‖h‖∞."""
        return float(np.abs(self.eq).max(initial=0.0))

    @cached_property
    def ineq_violation(self) -> float:
        """max(0, max_k g_k)."""
        return float(max(0.0, self.group_values.max(initial=0.0)))

    @cached_property
    def finite(self) -> bool:
        """Every value is finite."""
        return _all_finite(self.cost, self.eq, self.group_values)


@dataclass(frozen=True)
class Linearization:
    """First derivatives at one point (and the problem's PSD curvature model of the cost).

    Attributes:
        evaluation: the values at the point.
        gradient: ∇f (tangent space).
        curvature: a PSD model of ∇²f (Gauss–Newton), or None.
        eq_jacobian: J_h.
        ineq: the inequality rows g_r(x) (one or more per group).
        ineq_jacobian: their gradients.
        ineq_groups: the group key of each row.
        ineq_keys: a stable id per row (pairs rows of two points for the quasi-Newton update).
        state: the problem's own record of what the rows are.

    """

    evaluation: Evaluation
    gradient: FloatArray
    curvature: FloatArray | None
    eq_jacobian: FloatArray
    ineq: FloatArray
    ineq_jacobian: FloatArray
    ineq_groups: IntArray
    ineq_keys: IntArray
    state: Any = None

    @property
    def x(self) -> FloatArray:
        """The point."""
        return self.evaluation.x

    @cached_property
    def finite(self) -> bool:
        """Values and derivatives are finite."""
        arrays = [self.gradient, self.eq_jacobian, self.ineq, self.ineq_jacobian]
        if self.curvature is not None:
            arrays.append(self.curvature)
        return self.evaluation.finite and _all_finite(*arrays)


def _all_finite(*values: float | FloatArray) -> bool:
    """Every entry of every value is finite."""
    return all(bool(np.isfinite(v).all()) for v in values)


class SqpProblem(Protocol):
    """What the SQP needs from a problem."""

    @property
    def tangent_dim(self) -> int:
        """Dimension n of the tangent space (the step dx)."""

    @property
    def gradient_scale(self) -> float:
        """The scale of KKT residuals (e.g. ‖∇f‖ at the nominal point), > 0."""

    def step_bounds(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Bounds on dx from the variable bounds at x (±inf where unbounded)."""

    def integrate(self, x: FloatArray, dx: FloatArray) -> FloatArray:
        """Return x ⊕ dx (within the variable bounds)."""

    def difference(self, x0: FloatArray, x1: FloatArray) -> FloatArray:
        """Return x1 ⊖ x0 in the tangent space at x0."""

    def project(self, x: FloatArray, near: Linearization | None = None) -> FloatArray | None:
        """X moved onto h = 0 (or x itself when there are no equalities); None on failure.

        ``near``: the linearization at a nearby point, whose Jacobian may serve.
        """

    def evaluate(self, x: FloatArray) -> Evaluation:
        """Values at x."""

    def enrich(self, lin: Linearization, trial: Evaluation) -> Linearization:
        """``lin`` plus the rows a rejected trial revealed (nonsmooth pieces), or ``lin``."""

    def linearize(self, evaluation: Evaluation, refine: bool,
                  curvature: bool = True) -> Linearization:
        """Derivatives at ``evaluation.x``; ``refine`` adds the nonsmooth groups' pieces.

        ``curvature``: the solver uses the cost's curvature model (else it may be None).
        """


__all__ = ['Evaluation', 'IntArray', 'Linearization', 'Sense', 'SqpProblem']
