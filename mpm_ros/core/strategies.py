"""Max-σ-Min (paper Algorithm 1) and its two baselines: where the local solves start.

A strategy answers two questions: the *centre* of its starts, and *start i*, the point local
solve i minimizes from.

* :class:`MaxSigmaMin` (``mpm``): the centre x̃ is a local maximum of f found from the nominal
  x₀ under the constraints; start i is x̃ + N(0, σ²I) on the joints (σ = 5° by default);
* :class:`NominalSampling` (``nominal``): centre x₀, start i is x₀ + N(0, σ²I) (σ = 20°);
* :class:`UniformSampling` (``uniform``): start i is uniform within the joint limits.

The centre is found from an *origin*: the nominal posture, or the posture an operator asked
for more of (``RunConfig.explore_from``): nominal sampling then draws around it, Max-σ-Min
maximizes from it. Starts are reproducible: start i draws from
``numpy.random.default_rng([seed, i])``, whichever process solves it, so with a solve-count
limit the same seed gives the same set of local solves.

:func:`local_solve` is one minimization from start i, by the project's SQP or the SLSQP
reference, and the certificate of its end point (:mod:`mpm_ros.core.certificate`); a solve that
ends at a saddle goes on downhill along the certificate's direction of negative curvature (at
most ``SADDLE_ESCAPES`` times). The run loop is :mod:`mpm_ros.core.search`; the worker processes
are :mod:`mpm_ros.core.workers`.

``auto`` (beyond the paper) is not a start rule of its own: its run loop asks an
:class:`~mpm_ros.core.allocator.Allocator` which of the three strategies (its *arms*) draws each
next start, from what the run's solves have shown so far (the rule is in its docstring,
:mod:`mpm_ros.core.allocator`); start i is then that arm's start i. Max-σ-Min's maximization
runs once, when its arm is first chosen.

:class:`LocalSampling` (``local``, beyond the paper) is not a choice of ``RunConfig.strategy``
either: it is how a run around a chosen posture draws its starts when ``RunConfig.explore_mode``
is ``local`` ("more like this"), whatever the run's strategy (:mod:`mpm_ros.core.search`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
import math
import time
from typing import ClassVar, Protocol

import numpy as np

from mpm_ros.core.certificate import CertifiableProblem, Certificate, certify
from mpm_ros.core.errors import ConfigError, choices_message
from mpm_ros.core.linearization import Sense
from mpm_ros.core.slsqp import SlsqpSolver
from mpm_ros.core.sqp import SqpResult, SqpSettings, SqpSolver
from mpm_ros.core.types import FloatArray

LOCAL_SOLVERS: tuple[str, ...] = ('sqp', 'slsqp')
SADDLE_ESCAPES = 2
SADDLE_STEP = 0.05  # rad along the direction of negative curvature, before minimizing again


class LocalSolver(Protocol):
    """A local solver: the project's SQP or the SLSQP reference."""

    def solve(self, x0: FloatArray, sense: Sense = 'minimize', deadline: float | None = None,
              should_stop: Callable[[], bool] | None = None,
              hessian: FloatArray | None = None) -> SqpResult:
        """Minimize (or maximize) from x0 (``hessian``: a quasi-Newton warm start, if used)."""


def local_solver(problem: object, name: str, sqp: SqpSettings) -> LocalSolver:
    """The local solver called ``name`` (one of :data:`LOCAL_SOLVERS`) on ``problem``.

    Raises:
        ConfigError: for an unknown name.

    """
    if name == 'sqp':
        return SqpSolver(problem, sqp)  # type: ignore[arg-type]
    if name == 'slsqp':
        return SlsqpSolver(problem)  # type: ignore[arg-type]
    raise ConfigError(choices_message('local solver', name, LOCAL_SOLVERS))


class SearchProblem(CertifiableProblem, Protocol):
    """What a strategy needs beyond the SQP and certificate protocols."""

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

    def with_joints(self, joints: Mapping[str, float]) -> FloatArray:
        """The nominal point with the named coordinates set (InvalidInputError if unknown)."""


class Strategy(Protocol):
    """Where the local solves of a run start."""

    name: ClassVar[str]
    default_sigma_deg: ClassVar[float]

    def centre(self, problem: SearchProblem, solver: LocalSolver, origin: FloatArray,
               deadline: float, should_stop: Callable[[], bool],
               ) -> tuple[FloatArray, SqpResult | None, Certificate | None]:
        """The centre of the starts; the local maximum and its certificate when one was sought."""

    def start(self, problem: SearchProblem, centre: FloatArray, sigma: float,
              rng: np.random.Generator) -> FloatArray:
        """A start drawn with ``rng`` around ``centre`` (σ in compared-coordinate units)."""


@dataclass(frozen=True)
class MaxSigmaMin:
    """Maximize from the nominal, then perturb the local maximum by σ."""

    name: ClassVar[str] = 'mpm'
    default_sigma_deg: ClassVar[float] = 5.0

    def centre(self, problem: SearchProblem, solver: LocalSolver, origin: FloatArray,
               deadline: float, should_stop: Callable[[], bool],
               ) -> tuple[FloatArray, SqpResult | None, Certificate | None]:
        """The local maximum x̃ reached from the origin by ``deadline``, certified.

        The origin itself when the maximization gives no finite point.
        """
        maximum = solver.solve(origin, 'maximize', deadline=deadline, should_stop=should_stop)
        if not np.all(np.isfinite(maximum.x)):
            return origin, maximum, None
        if maximum.status == 'deadline':
            # Cut by the budget (or a cancel): not a maximum, and no time left to certify it
            # (the certificate's differences cost dozens of linearizations).
            return maximum.x, maximum, None
        return maximum.x, maximum, certify(problem, maximum.x, 'maximize',
                                           hint=maximum.linearization)

    def start(self, problem: SearchProblem, centre: FloatArray, sigma: float,
              rng: np.random.Generator) -> FloatArray:
        """X̃ + N(0, σ²I)."""
        return problem.perturb(centre, sigma, rng)


@dataclass(frozen=True)
class NominalSampling:
    """Perturb the nominal posture by σ."""

    name: ClassVar[str] = 'nominal'
    default_sigma_deg: ClassVar[float] = 20.0

    def centre(self, problem: SearchProblem, solver: LocalSolver, origin: FloatArray,
               deadline: float, should_stop: Callable[[], bool],
               ) -> tuple[FloatArray, SqpResult | None, Certificate | None]:
        """The origin (x₀ unless exploring)."""
        return origin, None, None

    def start(self, problem: SearchProblem, centre: FloatArray, sigma: float,
              rng: np.random.Generator) -> FloatArray:
        """X₀ + N(0, σ²I)."""
        return problem.perturb(centre, sigma, rng)


@dataclass(frozen=True)
class UniformSampling:
    """Sample the box of the joint limits uniformly."""

    name: ClassVar[str] = 'uniform'
    default_sigma_deg: ClassVar[float] = 0.0

    def centre(self, problem: SearchProblem, solver: LocalSolver, origin: FloatArray,
               deadline: float, should_stop: Callable[[], bool],
               ) -> tuple[FloatArray, SqpResult | None, Certificate | None]:
        """The origin (unused by the starts)."""
        return origin, None, None

    def start(self, problem: SearchProblem, centre: FloatArray, sigma: float,
              rng: np.random.Generator) -> FloatArray:
        """Uniform within the bounds."""
        return problem.sample_uniform(rng)


@dataclass(frozen=True)
class LocalSampling(NominalSampling):
    """Neighbours of a chosen posture: perturb it by σ (20° by default), no maximization.

    The start rule of nominal sampling around the chosen posture (the origin). Measured on
    WAREC-1 (``docs/benchmarks/neighbours.py``, 30 solves around each of two suggestions): at
    10° 27-29 of 30 solves fall back into the chosen posture's own basin, at 20° 13-14, at 30°
    5-6; the nearest distinct minimum lay 1-3 rad away whatever σ. What makes the run local is
    the search's (it leaves out every minimum that is the chosen posture again) and the
    selection's (the suggestions are the nearest of the others: :mod:`mpm_ros.core.selection`).
    """

    name: ClassVar[str] = 'local'
    default_sigma_deg: ClassVar[float] = 20.0


_BY_NAME: dict[str, Strategy] = {s.name: s for s in (MaxSigmaMin(), NominalSampling(),
                                                     UniformSampling())}
# The paper's three start rules; ``auto`` allocates its starts among them.
PAPER_STRATEGIES: tuple[str, ...] = tuple(_BY_NAME)
AUTO = 'auto'
STRATEGIES: tuple[str, ...] = PAPER_STRATEGIES + (AUTO,)


def strategy_named(name: str) -> Strategy:
    """The start rule called ``name`` (one of :data:`PAPER_STRATEGIES`); ConfigError otherwise.

    ``auto`` has no start rule of its own (its arms are these three).
    """
    if name not in _BY_NAME:
        raise ConfigError(choices_message('strategy', name, PAPER_STRATEGIES))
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
    """One local minimization and the certificate of its end point, as reported to callbacks.

    Attributes:
        index: the start's index.
        x: the end point.
        cost: f(x), unscaled.
        converged: the solver's own first-order test passed.
        feasible: the nonlinear feasibility check passed.
        certified: the certificate passed (only these become minima).
        status: the solver's last status ('converged', 'stalled', ...).
        iterations: solver iterations, all legs included.
        elapsed_s: time of the solve and its certificates, seconds.
        finished_at_s: when it finished, seconds from the run's start.
        kkt_residual: the certificate's relative first-order residual (inf if infeasible).
        min_curvature: the certificate's smallest reduced curvature.
        saddle_escapes: how often it went on downhill from a saddle.
        reason: why it is not certified ('' when it is).
        flat_directions: the certificate's flat directions (None unless certified).
        arm: the strategy whose start rule drew the start ('mpm', 'nominal' or 'uniform').

    """

    index: int
    x: FloatArray
    cost: float
    converged: bool
    feasible: bool
    certified: bool
    status: str
    iterations: int
    elapsed_s: float
    finished_at_s: float
    kkt_residual: float = math.inf
    min_curvature: float = math.nan
    saddle_escapes: int = 0
    reason: str = ''
    flat_directions: FloatArray | None = None
    arm: str = ''


def local_solve(problem: SearchProblem, solver: LocalSolver, starts: Starts, index: int,
                deadline: float, t0: float,
                should_stop: Callable[[], bool] | None) -> LocalSolve:
    """Minimize from start ``index`` and certify the end point; escape saddles downhill."""
    began = time.monotonic()
    result = solver.solve(starts.point(problem, index), 'minimize', deadline=deadline,
                          should_stop=should_stop)
    iterations = result.iterations
    escapes = 0
    certificate = _certificate(problem, result)
    while certificate is not None and certificate.descent_direction is not None and \
            escapes < SADDLE_ESCAPES and time.monotonic() < deadline and \
            not (should_stop is not None and should_stop()):
        escapes += 1
        restart = _downhill(problem, result.x, certificate.descent_direction)
        result = solver.solve(restart, 'minimize', deadline=deadline, should_stop=should_stop,
                              hessian=result.hessian)
        iterations += result.iterations
        certificate = _certificate(problem, result)
    finite = bool(np.all(np.isfinite(result.x)))
    cost = problem.cost(result.x) if finite else math.inf
    certified = certificate is not None and certificate.certified
    return LocalSolve(
        index=index, x=result.x, cost=cost, converged=result.converged,
        feasible=certificate is not None and certificate.feasible, certified=certified,
        status=result.status, iterations=iterations, elapsed_s=time.monotonic() - began,
        finished_at_s=time.monotonic() - t0,
        kkt_residual=certificate.kkt_residual if certificate is not None else math.inf,
        min_curvature=certificate.min_curvature if certificate is not None else math.nan,
        saddle_escapes=escapes,
        reason=certificate.reason if certificate is not None else f'solver: {result.status}',
        flat_directions=certificate.flat_directions if certified and certificate else None,
        arm=starts.strategy.name)


def _certificate(problem: SearchProblem, result: SqpResult) -> Certificate | None:
    """The end point's certificate; None when the solve gave no usable point."""
    if result.status in ('nonfinite', 'qp_failure', 'deadline') or \
            not np.all(np.isfinite(result.x)):
        return None
    return certify(problem, result.x, hint=result.linearization)


def _downhill(problem: SearchProblem, x: FloatArray, direction: FloatArray) -> FloatArray:
    """A step of ``SADDLE_STEP`` along ±direction, whichever side costs less."""
    best, best_cost = x, math.inf
    step = SADDLE_STEP * direction / max(float(np.abs(direction).max()), 1e-12)
    for sign in (1.0, -1.0):
        moved = problem.project(problem.integrate(x, sign * step))
        if moved is None:
            continue
        cost = problem.cost(moved)
        if cost < best_cost:
            best, best_cost = moved, cost
    return best


__all__ = ['AUTO', 'LOCAL_SOLVERS', 'PAPER_STRATEGIES', 'STRATEGIES', 'LocalSampling',
           'LocalSolve', 'LocalSolver', 'MaxSigmaMin', 'NominalSampling', 'SearchProblem',
           'Starts', 'Strategy', 'UniformSampling', 'local_solve', 'local_solver',
           'strategy_named']
