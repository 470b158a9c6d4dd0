"""The reference local solver: scipy's SLSQP on the same problem, set up as a careful user would.

SLSQP (Kraft's sequential least squares, BFGS on the Lagrangian, a line search on an ℓ1 merit)
needs a fixed set of constraint functions, so each solve works in a chart at its start x₀,
x(v) = x₀ ⊕ v, with

* the exact gradient of the cost and the exact Jacobian of every constraint, mapped through
  ∂(x₀ ⊕ v)/∂v;
* the equalities h(x(v)) = 0 (the feet), the joint limits as bounds on v;
* one inequality per group present near the start: the support polygon's edges and every
  collision pair within ``reach`` of its margin at x₀;
* ``ftol`` 1e-9 and at most ``max_iterations`` iterations;
* optionally a neighbourhood: |v_i| <= ``radius`` (a referee polishing a minimum asks whether
  it can be improved nearby, not whether SLSQP's first long step lands in another basin).

If, at SLSQP's answer, a pair outside the set has come within ``reach / 10`` of its margin, the
solve starts again from there with that pair added (``rounds`` at most): the collision pairs
near the start plus any that come close during the solve. Function values and derivatives at
one v are computed once and cached, as a careful user would.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
import math
import time
from typing import Protocol

import numpy as np
from scipy.optimize import minimize

from mpm_ros.core.blas import one_blas_thread
from mpm_ros.core.errors import ConfigError, choices_message
from mpm_ros.core.linearization import Linearization, Sense
from mpm_ros.core.sqp import SqpResult
from mpm_ros.core.types import FloatArray


class ReferenceProblem(Protocol):
    """What the reference solver needs from a problem."""

    @property
    def tangent_dim(self) -> int:
        """Dimension of the tangent space."""

    def step_bounds(self, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Bounds on dx from the variable bounds at x."""

    def chart(self, x0: FloatArray, v: FloatArray) -> tuple[FloatArray, FloatArray]:
        """x₀ ⊕ v and its Jacobian ∂(x₀ ⊕ v)/∂v (tangent at the result × tangent at x₀)."""

    def near_groups(self, x: FloatArray, reach: float) -> tuple[int, ...]:
        """Keys of the optional inequality groups within ``reach`` of their bound at x."""

    def fixed_linearization(self, x: FloatArray, groups: tuple[int, ...]) -> Linearization:
        """One row per always-present group and per group of ``groups``, in a fixed order."""


@dataclass(frozen=True)
class SlsqpSettings:
    """SLSQP as configured for the reference (module docstring)."""

    ftol: float = 1e-9
    max_iterations: int = 200
    reach: float = 0.05
    rounds: int = 3
    radius: float = math.inf

    def __post_init__(self) -> None:
        """Refuse non-positive settings."""
        for name in ('ftol', 'max_iterations', 'reach', 'rounds'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f'SlsqpSettings.{name} must be finite and > 0, got {value!r}')
        if not self.radius > 0:
            raise ConfigError(f'SlsqpSettings.radius must be > 0 (inf: no neighbourhood), '
                              f'got {self.radius!r}')


class _OutOfTimeError(Exception):
    """Raised from SLSQP's callback to cut a solve at its deadline."""


@dataclass
class SlsqpSolver:
    """scipy SLSQP from many starts on one problem (module docstring)."""

    problem: ReferenceProblem
    settings: SlsqpSettings = field(default_factory=SlsqpSettings)

    @one_blas_thread
    def solve(self, x0: FloatArray, sense: Sense = 'minimize', deadline: float | None = None,
              should_stop: Callable[[], bool] | None = None,
              hessian: FloatArray | None = None) -> SqpResult:
        """Minimize (or maximize) from x0; status 'converged' when SLSQP reports success.

        ``hessian`` is ignored: SLSQP always starts its BFGS from the identity.
        """
        if sense not in ('minimize', 'maximize'):
            raise ConfigError(choices_message('sense', sense, ('maximize', 'minimize')))
        start = time.monotonic()
        sign = 1.0 if sense == 'minimize' else -1.0
        s, problem = self.settings, self.problem
        x = np.array(x0, dtype=float)
        groups = problem.near_groups(x, s.reach)
        iterations = evaluations = 0
        status = 'iteration_limit'
        for _ in range(s.rounds):
            outcome = self._round(x, groups, sign, deadline, should_stop)
            x, message, iters, evals = outcome
            iterations += iters
            evaluations += evals
            status = message
            if status in ('deadline', 'nonfinite'):
                break
            near = set(problem.near_groups(x, s.reach / 10.0))
            if near <= set(groups):
                break
            groups = tuple(sorted(set(groups) | set(problem.near_groups(x, s.reach))))
        final = problem.fixed_linearization(x, groups).evaluation
        return SqpResult(x=x, cost=float(final.cost), status=status,  # type: ignore[arg-type]
                         iterations=iterations, evaluations=evaluations,
                         kkt_residual=math.nan,
                         violation=max(final.eq_violation, final.ineq_violation),
                         refined=False, elapsed_s=time.monotonic() - start)

    def _round(self, base: FloatArray, groups: tuple[int, ...], sign: float,
               deadline: float | None, should_stop: Callable[[], bool] | None,
               ) -> tuple[FloatArray, str, int, int]:
        problem, s = self.problem, self.settings
        n = problem.tangent_dim
        cache: dict[bytes, tuple[float, FloatArray, FloatArray, FloatArray, FloatArray,
                                 FloatArray]] = {}
        count = [0]

        def values(v: FloatArray) -> tuple[float, FloatArray, FloatArray, FloatArray,
                                           FloatArray, FloatArray]:
            key = v.tobytes()
            if key not in cache:
                cache.clear()
                x, jac = problem.chart(base, v)
                lin = problem.fixed_linearization(x, groups)
                ev = lin.evaluation
                cache[key] = (sign * ev.cost, sign * lin.gradient @ jac, ev.eq,
                              lin.eq_jacobian @ jac, -lin.ineq, -lin.ineq_jacobian @ jac)
                count[0] += 1
            return cache[key]

        last = [np.zeros(n)]

        def callback(v: FloatArray) -> None:
            last[0] = np.array(v)
            if (deadline is not None and time.monotonic() >= deadline) or \
                    (should_stop is not None and should_stop()):
                raise _OutOfTimeError

        lower, upper = problem.step_bounds(base)
        lower, upper = np.maximum(lower, -s.radius), np.minimum(upper, s.radius)
        bounds = [(lo if math.isfinite(lo) else None, hi if math.isfinite(hi) else None)
                  for lo, hi in zip(lower, upper)]
        constraints = [
            {'type': 'eq', 'fun': lambda v: values(v)[2], 'jac': lambda v: values(v)[3]},
            {'type': 'ineq', 'fun': lambda v: values(v)[4], 'jac': lambda v: values(v)[5]},
        ]
        try:
            result = minimize(lambda v: values(v)[0], np.zeros(n), jac=lambda v: values(v)[1],
                              method='SLSQP', bounds=bounds, constraints=constraints,
                              callback=callback,
                              options={'ftol': s.ftol, 'maxiter': s.max_iterations})
        except _OutOfTimeError:
            x, _ = problem.chart(base, last[0])
            return x, 'deadline', 0, count[0]
        if not np.all(np.isfinite(result.x)):
            return base, 'nonfinite', int(result.nit), count[0]
        x, _ = problem.chart(base, np.asarray(result.x))
        status = 'converged' if result.success else (
            'iteration_limit' if result.status == 9 else 'stalled')
        return x, status, int(result.nit), count[0]


__all__ = ['ReferenceProblem', 'SlsqpSettings', 'SlsqpSolver']
