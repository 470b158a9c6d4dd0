"""Max-σ-Min (paper Algorithm 1) and its two baselines: where the local solves start.

A strategy answers two questions: the *centre* of its starts, and *start i*, the point local
solve i minimizes from.

* :class:`MaxSigmaMin` (``mpm``): the centre x̃ is a local maximum of f found from the nominal
  x₀ under the constraints; start i is x̃ + N(0, σ²I) on the joints (σ = 5° by default);
* :class:`NominalSampling` (``nominal``): centre x₀, start i is x₀ + N(0, σ²I) (σ = 20°);
* :class:`UniformSampling` (``uniform``): start i is uniform within the joint limits.

Starts are reproducible: start i draws from ``numpy.random.default_rng([seed, i])``, whichever
process solves it, so with a solve-count limit the same seed gives the same set of local solves.
:func:`local_solve` is one minimization from start i, checked with the nonlinear functions.
The run loop is :mod:`mpm_ros.core.search`; the worker processes are :mod:`mpm_ros.core.workers`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
import math
import time
from typing import ClassVar, Protocol

import numpy as np

from mpm_ros.core.errors import ConfigError, choices_message
from mpm_ros.core.sqp import SqpProblem, SqpResult, SqpSolver
from mpm_ros.core.types import FloatArray


class SearchProblem(SqpProblem, Protocol):
    """What a strategy needs beyond the SQP protocol."""

    warnings: list[str]
    cost_resolution: float

    @property
    def nominal_x(self) -> FloatArray:
        """Start of the maximization and centre of nominal sampling."""

    def cost(self, x: FloatArray) -> float:
        """Unscaled cost."""

    def coordinates(self, x: FloatArray) -> FloatArray:
        """Coordinates compared between minima."""

    def perturb(self, x: FloatArray, sigma: float, rng: np.random.Generator) -> FloatArray:
        """X + N(0, σ²) on the compared coordinates, kept within bounds."""

    def sample_uniform(self, rng: np.random.Generator) -> FloatArray:
        """A uniform sample within the bounds."""

    def is_feasible(self, x: FloatArray) -> bool:
        """Nonlinear feasibility check of a final point."""

    def flat_directions(self, x: FloatArray) -> FloatArray:
        """Flat valley directions at a minimum, in compared coordinates."""


class Strategy(Protocol):
    """Where the local solves of a run start."""

    name: ClassVar[str]
    default_sigma_deg: ClassVar[float]

    def centre(self, problem: SearchProblem, solver: SqpSolver, deadline: float,
               should_stop: Callable[[], bool]) -> tuple[FloatArray, SqpResult | None]:
        """The centre of the starts, and the local maximum when one was sought."""

    def start(self, problem: SearchProblem, centre: FloatArray, sigma: float,
              rng: np.random.Generator) -> FloatArray:
        """A start drawn with ``rng`` around ``centre`` (σ in compared-coordinate units)."""


@dataclass(frozen=True)
class MaxSigmaMin:
    """Maximize from the nominal, then perturb the local maximum by σ."""

    name: ClassVar[str] = 'mpm'
    default_sigma_deg: ClassVar[float] = 5.0

    def centre(self, problem: SearchProblem, solver: SqpSolver, deadline: float,
               should_stop: Callable[[], bool]) -> tuple[FloatArray, SqpResult | None]:
        """The local maximum x̃ reached from x₀ by ``deadline`` (x₀ if it is not finite)."""
        maximum = solver.solve(problem.nominal_x, 'maximize', deadline=deadline,
                               should_stop=should_stop)
        centre = maximum.x if np.all(np.isfinite(maximum.x)) else problem.nominal_x
        return centre, maximum

    def start(self, problem: SearchProblem, centre: FloatArray, sigma: float,
              rng: np.random.Generator) -> FloatArray:
        """X̃ + N(0, σ²I)."""
        return problem.perturb(centre, sigma, rng)


@dataclass(frozen=True)
class NominalSampling:
    """Perturb the nominal posture by σ."""

    name: ClassVar[str] = 'nominal'
    default_sigma_deg: ClassVar[float] = 20.0

    def centre(self, problem: SearchProblem, solver: SqpSolver, deadline: float,
               should_stop: Callable[[], bool]) -> tuple[FloatArray, SqpResult | None]:
        """X₀."""
        return problem.nominal_x, None

    def start(self, problem: SearchProblem, centre: FloatArray, sigma: float,
              rng: np.random.Generator) -> FloatArray:
        """X₀ + N(0, σ²I)."""
        return problem.perturb(centre, sigma, rng)


@dataclass(frozen=True)
class UniformSampling:
    """Sample the box of the joint limits uniformly."""

    name: ClassVar[str] = 'uniform'
    default_sigma_deg: ClassVar[float] = 0.0

    def centre(self, problem: SearchProblem, solver: SqpSolver, deadline: float,
               should_stop: Callable[[], bool]) -> tuple[FloatArray, SqpResult | None]:
        """X₀ (unused by the starts)."""
        return problem.nominal_x, None

    def start(self, problem: SearchProblem, centre: FloatArray, sigma: float,
              rng: np.random.Generator) -> FloatArray:
        """Uniform within the bounds."""
        return problem.sample_uniform(rng)


_BY_NAME: dict[str, Strategy] = {s.name: s for s in (MaxSigmaMin(), NominalSampling(),
                                                     UniformSampling())}
STRATEGIES: tuple[str, ...] = tuple(_BY_NAME)


def strategy_named(name: str) -> Strategy:
    """The strategy called ``name`` (one of :data:`STRATEGIES`); ConfigError otherwise."""
    if name not in _BY_NAME:
        raise ConfigError(choices_message('strategy', name, STRATEGIES))
    return _BY_NAME[name]


@dataclass(frozen=True)
class Starts:
    """The start points of one run: start i of ``strategy`` around ``centre``, from ``seed``."""

    strategy: Strategy
    centre: FloatArray
    sigma: float
    seed: int

    def point(self, problem: SearchProblem, index: int) -> FloatArray:
        """Start ``index`` (depends only on these fields and ``index``)."""
        rng = np.random.default_rng([self.seed, index])
        return self.strategy.start(problem, self.centre, self.sigma, rng)


@dataclass(frozen=True)
class LocalSolve:
    """One local minimization, as reported to callbacks."""

    index: int
    x: FloatArray
    cost: float
    converged: bool
    feasible: bool
    status: str
    iterations: int
    elapsed_s: float
    finished_at_s: float
    flat_directions: FloatArray | None = None


def local_solve(problem: SearchProblem, solver: SqpSolver, starts: Starts, index: int,
                deadline: float, t0: float,
                should_stop: Callable[[], bool] | None) -> LocalSolve:
    """Minimize from start ``index``; check the result with the nonlinear functions."""
    result = solver.solve(starts.point(problem, index), 'minimize', deadline=deadline,
                          should_stop=should_stop)
    finite = bool(np.all(np.isfinite(result.x)))
    feasible = finite and result.converged and problem.is_feasible(result.x)
    flat = problem.flat_directions(result.x) if feasible else None
    cost = problem.cost(result.x) if finite else math.inf
    return LocalSolve(index=index, x=result.x, cost=cost, converged=result.converged,
                      feasible=feasible, status=result.status, iterations=result.iterations,
                      elapsed_s=result.elapsed_s, finished_at_s=time.monotonic() - t0,
                      flat_directions=flat)


__all__ = ['STRATEGIES', 'LocalSolve', 'MaxSigmaMin', 'NominalSampling', 'SearchProblem',
           'Starts', 'Strategy', 'UniformSampling', 'local_solve', 'strategy_named']
