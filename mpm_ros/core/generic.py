"""Max-σ-Min on any smooth function on a box, no robot involved.

    optimize f(x)  subject to  lower <= x <= upper

The gradient is the user's when given, else central differences (step 1e-6 · max(1, |x_i|)).
The minimization model of the curvature is a central-difference Hessian of the gradient,
projected onto the positive semidefinite cone (negative eigenvalues set to zero).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
import math

import numpy as np

from mpm_ros.core.errors import InvalidInputError
from mpm_ros.core.minima import reduced_flat_directions
from mpm_ros.core.sqp import Evaluation, Linearization
from mpm_ros.core.types import FloatArray

CostFunction = Callable[[FloatArray], float]
GradientFunction = Callable[[FloatArray], Sequence[float] | FloatArray]
_EMPTY = np.zeros(0)


@dataclass(frozen=True)
class FunctionSpec:
    """A user function on a box; picklable when the callables are module-level functions.

    Attributes:
        cost: f(x) -> float.
        lower, upper: finite box bounds, lower < upper elementwise.
        gradient: ∇f(x), optional.
        nominal: the point Max-σ-Min and nominal sampling start from (default: box centre).

    """

    cost: CostFunction
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    gradient: GradientFunction | None = None
    nominal: tuple[float, ...] | None = None

    def build(self) -> FunctionProblem:
        """The problem object the strategies and the SQP work on."""
        return FunctionProblem(self)


class FunctionProblem:
    """Implements :class:`mpm_ros.core.sqp.SqpProblem` and the search hooks for a FunctionSpec."""

    def __init__(self, spec: FunctionSpec) -> None:
        """Validate the box and the nominal point.

        Raises:
            InvalidInputError: bounds of different sizes, non-finite, or lower >= upper; a
                nominal point outside the box or of the wrong size.

        """
        lower = np.asarray(spec.lower, dtype=float)
        upper = np.asarray(spec.upper, dtype=float)
        if lower.ndim != 1 or lower.shape != upper.shape or lower.size == 0:
            raise InvalidInputError('lower and upper must be 1-D sequences of the same size')
        if not (np.all(np.isfinite(lower)) and np.all(np.isfinite(upper))):
            raise InvalidInputError('the box bounds must be finite')
        if np.any(lower >= upper):
            raise InvalidInputError('every lower bound must be below its upper bound')
        self.spec = spec
        self.lower = lower
        self.upper = upper
        nominal = 0.5 * (lower + upper) if spec.nominal is None else \
            np.asarray(spec.nominal, dtype=float)
        if nominal.shape != lower.shape or not np.all(np.isfinite(nominal)):
            raise InvalidInputError(f'the nominal point must be {lower.size} finite numbers')
        if np.any(nominal < lower) or np.any(nominal > upper):
            raise InvalidInputError('the nominal point must lie inside the box')
        self._nominal = nominal
        self.warnings: list[str] = []
        nominal_cost = self.cost(nominal)
        self.cost_resolution = 1e-5 * max(1.0, abs(nominal_cost) if math.isfinite(
            nominal_cost) else 1.0)

    @property
    def tangent_dim(self) -> int:
        """N."""
        return int(self.lower.size)

    @property
    def eq_dim(self) -> int:
        """No equality constraints."""
        return 0

    @property
    def ineq_dim(self) -> int:
        """No inequality constraints besides the box."""
        return 0

    def step_bounds(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """The box as bounds on dx."""
        return self.lower - x, self.upper - x

    def integrate(self, x: FloatArray, dx: FloatArray) -> FloatArray:
        """X + dx projected into the box (the QP honours bounds only to its tolerance)."""
        return np.clip(x + dx, self.lower, self.upper)

    def cost(self, x: FloatArray) -> float:
        """f(x); non-finite or non-numeric values become inf so the SQP rejects the step."""
        try:
            value = float(self.spec.cost(np.array(x)))
        except (TypeError, ValueError, OverflowError, ZeroDivisionError):
            return math.inf
        return value if math.isfinite(value) else math.inf

    def gradient(self, x: FloatArray) -> FloatArray:
        """∇f(x): the user's, else central differences."""
        if self.spec.gradient is not None:
            grad = np.asarray(self.spec.gradient(np.array(x)), dtype=float)
            if grad.shape != x.shape:
                raise InvalidInputError(
                    f'the gradient returned shape {grad.shape}, expected {x.shape}')
            return grad
        grad = np.empty_like(x)
        for i in range(x.size):
            h = 1e-6 * max(1.0, abs(x[i]))
            e = np.zeros_like(x)
            e[i] = h
            grad[i] = (self.cost(x + e) - self.cost(x - e)) / (2 * h)
        return grad

    def _psd_hessian(self, x: FloatArray) -> FloatArray:
        n = x.size
        hess = np.empty((n, n))
        for i in range(n):
            h = 1e-5 * max(1.0, abs(x[i]))
            e = np.zeros_like(x)
            e[i] = h
            hess[:, i] = (self.gradient(x + e) - self.gradient(x - e)) / (2 * h)
        hess = 0.5 * (hess + hess.T)
        if not np.all(np.isfinite(hess)):
            return np.zeros((n, n))
        values, vectors = np.linalg.eigh(hess)
        return np.asarray((vectors * np.maximum(values, 0.0)) @ vectors.T)

    def linearize(self, x: FloatArray, with_hessian: bool) -> Linearization:
        """Cost, gradient and (if asked) the PSD Hessian model; no constraint rows."""
        n = x.size
        return Linearization(
            cost=self.cost(x), gradient=self.gradient(x),
            hessian=self._psd_hessian(x) if with_hessian else None,
            eq=_EMPTY, eq_jacobian=np.zeros((0, n)), ineq=_EMPTY,
            ineq_jacobian=np.zeros((0, n)))

    def evaluate(self, x: FloatArray) -> Evaluation:
        """Cost only."""
        return Evaluation(cost=self.cost(x), eq=_EMPTY, ineq=_EMPTY)

    @property
    def nominal_x(self) -> FloatArray:
        """The nominal point."""
        return self._nominal.copy()

    def coordinates(self, x: FloatArray) -> FloatArray:
        """All coordinates are compared between minima."""
        return x

    def perturb(self, x: FloatArray, sigma: float, rng: np.random.Generator) -> FloatArray:
        """X + N(0, σ²) clamped into the box."""
        return np.clip(x + rng.normal(0.0, sigma, size=x.size), self.lower, self.upper)

    def sample_uniform(self, rng: np.random.Generator) -> FloatArray:
        """Uniform in the box."""
        return rng.uniform(self.lower, self.upper)

    def is_feasible(self, x: FloatArray) -> bool:
        """Inside the box with a finite cost."""
        return bool(np.all(x >= self.lower - 1e-9) and np.all(x <= self.upper + 1e-9)
                    and math.isfinite(self.cost(x)))

    def flat_directions(self, x: FloatArray) -> FloatArray:
        """Directions of (near) zero curvature of the PSD Hessian model, in x."""
        lower_active = x <= self.lower + 1e-7
        upper_active = x >= self.upper - 1e-7
        active = np.eye(x.size)[lower_active | upper_active]
        return reduced_flat_directions(self._psd_hessian(x), active, joint_offset=0,
                                       tolerance=1e-6)
