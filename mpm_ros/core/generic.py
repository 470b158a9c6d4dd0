"""Max-σ-Min on any smooth function on a box, no robot involved.

    optimize f(x)  subject to  lower <= x <= upper

The gradient is the user's when given, else central differences (step 1e-6 · max(1, |x_i|));
the SQP's quasi-Newton model learns the curvature, and the certificate differentiates the
gradient once more at a candidate minimum.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
import math

import numpy as np

from mpm_ros.core.errors import InvalidInputError, choices_message
from mpm_ros.core.linearization import Evaluation, Linearization
from mpm_ros.core.types import FloatArray

CostFunction = Callable[[FloatArray], float]
GradientFunction = Callable[[FloatArray], Sequence[float] | FloatArray]
_EMPTY = np.zeros(0)
_NO_KEYS = np.zeros(0, dtype=np.int64)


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
        scale = float(np.linalg.norm(self.gradient(nominal))) if math.isfinite(nominal_cost) \
            else 1.0
        self._gradient_scale = max(1.0, scale) if math.isfinite(scale) else 1.0

    @property
    def tangent_dim(self) -> int:
        """N."""
        return int(self.lower.size)

    @property
    def gradient_scale(self) -> float:
        """‖∇f‖ at the nominal point, at least 1: the scale of KKT residuals."""
        return self._gradient_scale

    @property
    def compared_offset(self) -> int:
        """Every coordinate is compared between minima."""
        return 0

    def step_bounds(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """The box as bounds on dx."""
        return self.lower - x, self.upper - x

    def integrate(self, x: FloatArray, dx: FloatArray) -> FloatArray:
        """X + dx projected into the box (round-off of the QP's bounds)."""
        return np.clip(x + dx, self.lower, self.upper)

    def difference(self, x0: FloatArray, x1: FloatArray) -> FloatArray:
        """X1 − x0."""
        return np.asarray(x1 - x0)

    def project(self, x: FloatArray, near: Linearization | None = None) -> FloatArray:
        """No equality constraints: x itself."""
        return x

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

    def evaluate(self, x: FloatArray) -> Evaluation:
        """The cost; no constraint besides the box."""
        return Evaluation(x=np.array(x, dtype=float), cost=self.cost(x), eq=_EMPTY,
                          group_keys=_NO_KEYS, group_values=_EMPTY)

    def linearize(self, evaluation: Evaluation, refine: bool,
                  curvature: bool = True) -> Linearization:
        """The gradient (no curvature model: the SQP's BFGS learns it)."""
        n = self.tangent_dim
        return Linearization(evaluation=evaluation, gradient=self.gradient(evaluation.x),
                             curvature=None, eq_jacobian=np.zeros((0, n)), ineq=_EMPTY,
                             ineq_jacobian=np.zeros((0, n)), ineq_groups=_NO_KEYS,
                             ineq_keys=_NO_KEYS)

    def enrich(self, lin: Linearization, trial: Evaluation) -> Linearization:
        """Nothing to learn from a trial (smooth cost, box only): ``lin`` itself."""
        return lin

    def adopt(self, lin: Linearization, other: Linearization) -> Linearization:
        """No pieces to adopt: ``lin`` itself."""
        return lin

    def lagrangian_gradient(self, x: FloatArray, reference: Linearization, sign: float,
                            eq_multipliers: FloatArray,
                            row_multipliers: FloatArray) -> FloatArray:
        """±∇f(x) (the box's multipliers are fixed by the certificate)."""
        return sign * self.gradient(x)

    def lagrangian_gradients(self, points: FloatArray, reference: Linearization, sign: float,
                             eq_multipliers: FloatArray,
                             row_multipliers: FloatArray) -> FloatArray:
        """:meth:`lagrangian_gradient` at each row of ``points``."""
        return np.array([self.lagrangian_gradient(x, reference, sign, eq_multipliers,
                                                  row_multipliers) for x in points]
                        ).reshape(len(points), self.tangent_dim)

    def chart(self, x0: FloatArray, v: FloatArray) -> tuple[FloatArray, FloatArray]:
        """X₀ + v and the identity."""
        return self.integrate(x0, v), np.eye(self.tangent_dim)

    def near_groups(self, x: FloatArray, reach: float) -> tuple[int, ...]:
        """No optional constraints."""
        return ()

    def fixed_linearization(self, x: FloatArray, groups: tuple[int, ...]) -> Linearization:
        """The same linearization as the SQP's (no constraint rows)."""
        return self.linearize(self.evaluate(x), False)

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

    def with_joints(self, joints: Mapping[str, float]) -> FloatArray:
        """The nominal point with coordinates set by name ('x0', 'x1', ...), clipped.

        Raises:
            InvalidInputError: an unknown coordinate name or a non-finite value.

        """
        x = self.nominal_x
        names = [f'x{i}' for i in range(self.tangent_dim)]
        for name, value in joints.items():
            if name not in names:
                raise InvalidInputError(choices_message('coordinate', name, names))
            if not math.isfinite(value):
                raise InvalidInputError(f'coordinate {name!r} is {value}, not finite')
            x[names.index(name)] = value
        return np.clip(x, self.lower, self.upper)
