"""Max-σ-Min (paper Algorithm 1) and its two baselines, anytime, under a wall-clock budget.

* ``mpm``: maximize f from the nominal x₀ under the constraints (x̃), then repeatedly minimize
  from x_s = x̃ + N(0, σ²I) on the joints;
* ``nominal``: minimize from x_s = x₀ + N(0, σ²I) (σ = 20° by default);
* ``uniform``: minimize from x_s uniform within the joint limits.

Starts are reproducible: start i draws from ``numpy.random.default_rng([seed, i])``, whichever
process solves it, so with a solve-count limit the same seed gives the same set of local solves.
``workers`` processes share the work: the calling process solves too, and ``workers − 1`` worker
processes (spawned once and reused by a :class:`WorkerPool`) each take every W-th start index
(process k solves k, k + W, k + 2W, ...), so no lock is shared that a killed worker could leave
held; each worker reports through its own queue for the same reason. The GIL would serialize
threads, hence processes.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
import math
import multiprocessing as mp
import os
import pickle
import queue
import signal
import threading
import time
from typing import Any, Literal, Protocol

import numpy as np

from mpm_ros.core.errors import ConfigError, choices_message
from mpm_ros.core.minima import DEFAULT_DISTINCT_THRESHOLD, MinimaSet, Minimum
from mpm_ros.core.sqp import SqpProblem, SqpResult, SqpSettings, SqpSolver
from mpm_ros.core.types import FloatArray

Strategy = Literal['mpm', 'nominal', 'uniform']
STRATEGIES: tuple[str, ...] = ('mpm', 'nominal', 'uniform')
DEFAULT_SIGMA_DEG: dict[str, float] = {'mpm': 5.0, 'nominal': 20.0, 'uniform': 0.0}
MAX_BUDGET_S = 3600.0
PARENT_POLL_S = 0.5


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


class ProblemSpec(Protocol):
    """A picklable recipe for a problem (built once per process)."""

    def build(self) -> Any:
        """Return the SearchProblem."""


@dataclass(frozen=True)
class RunConfig:
    """One run of a strategy.

    Attributes:
        strategy: 'mpm', 'nominal' or 'uniform'.
        budget_s: wall-clock budget of the whole run (maximization included), seconds.
        max_postures: stop once this many distinct feasible minima are found (None: no cap).
        sigma: perturbation standard deviation in compared-coordinate units (radians); None
            uses the strategy's default (``DEFAULT_SIGMA_DEG``).
        seed: seed of the start sequence; None draws one (reported in the result).
        workers: processes solving (the caller counts as one); None uses every core.
        max_solves: stop after this many local solves (None: no cap).
        distinct_threshold: distinctness threshold of :mod:`mpm_ros.core.minima`, radians.
        maximization_share: the maximization gets at most this share of the budget.
        sqp: SQP tuning.

    """

    strategy: str = 'mpm'
    budget_s: float = 3.0
    max_postures: int | None = None
    sigma: float | None = None
    seed: int | None = None
    workers: int | None = 1
    max_solves: int | None = None
    distinct_threshold: float = DEFAULT_DISTINCT_THRESHOLD
    maximization_share: float = 0.5
    sqp: SqpSettings = field(default_factory=SqpSettings)

    def __post_init__(self) -> None:
        """Refuse impossible budgets and unknown strategies with a reason."""
        if self.strategy not in STRATEGIES:
            raise ConfigError(choices_message('strategy', self.strategy, STRATEGIES))
        if not (isinstance(self.budget_s, (int, float)) and math.isfinite(self.budget_s)
                and 0.0 < self.budget_s <= MAX_BUDGET_S):
            raise ConfigError(
                f'budget must be a finite number of seconds in (0, {MAX_BUDGET_S:g}], '
                f'got {self.budget_s!r}')
        if self.max_postures is not None and self.max_postures < 1:
            raise ConfigError(f'max_postures must be >= 1, got {self.max_postures}')
        if self.max_solves is not None and self.max_solves < 1:
            raise ConfigError(f'max_solves must be >= 1, got {self.max_solves}')
        if self.sigma is not None and not (math.isfinite(self.sigma) and 0.0 < self.sigma < 10):
            raise ConfigError(f'sigma must be in (0, 10) rad, got {self.sigma!r}')
        if self.workers is not None and self.workers < 1:
            raise ConfigError(f'workers must be >= 1, got {self.workers}')
        if not 0.0 < self.maximization_share <= 1.0:
            raise ConfigError('maximization_share must be in (0, 1]')
        if not (math.isfinite(self.distinct_threshold) and self.distinct_threshold > 0):
            raise ConfigError('distinct_threshold must be > 0')

    @property
    def effective_sigma(self) -> float:
        """σ in radians."""
        if self.sigma is not None:
            return self.sigma
        return math.radians(DEFAULT_SIGMA_DEG[self.strategy])

    @property
    def effective_workers(self) -> int:
        """Worker count, None resolved to the machine's cores."""
        return self.workers if self.workers is not None else max(1, os.cpu_count() or 1)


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


@dataclass(frozen=True)
class RunStats:
    """Counts and times of a run (seconds from the call)."""

    local_solves: int
    converged: int
    feasible: int
    distinct: int
    isolated: int
    elapsed_s: float
    time_to_first_s: float | None
    maximization_s: float | None
    dropped: int
    worker_failures: int
    workers: int


@dataclass(frozen=True)
class RunResult:
    """Outcome of a run: distinct feasible minima sorted by cost, and what it took."""

    strategy: str
    seed: int
    sigma: float
    minima: tuple[Minimum, ...]
    nominal_x: FloatArray
    local_maximum: SqpResult | None
    stats: RunStats
    stop_reason: str
    warnings: tuple[str, ...]


ProgressCallback = Callable[[LocalSolve, tuple[Minimum, ...], bool], None]


def start_point(problem: SearchProblem, strategy: str, center: FloatArray, sigma: float,
                seed: int, index: int) -> FloatArray:
    """The start of local solve ``index`` (depends only on its arguments)."""
    rng = np.random.default_rng([seed, index])
    if strategy == 'uniform':
        return problem.sample_uniform(rng)
    return problem.perturb(center, sigma, rng)


def local_solve(problem: SearchProblem, solver: SqpSolver, strategy: str, center: FloatArray,
                sigma: float, seed: int, index: int, deadline: float, t0: float,
                should_stop: Callable[[], bool] | None) -> LocalSolve:
    """Minimize from start ``index``; check the result with the nonlinear functions."""
    x0 = start_point(problem, strategy, center, sigma, seed, index)
    result = solver.solve(x0, 'minimize', deadline=deadline, should_stop=should_stop)
    finite = bool(np.all(np.isfinite(result.x)))
    feasible = finite and result.converged and problem.is_feasible(result.x)
    flat = problem.flat_directions(result.x) if feasible else None
    cost = problem.cost(result.x) if finite else math.inf
    return LocalSolve(index=index, x=result.x, cost=cost, converged=result.converged,
                      feasible=feasible, status=result.status, iterations=result.iterations,
                      elapsed_s=result.elapsed_s, finished_at_s=time.monotonic() - t0,
                      flat_directions=flat)


@dataclass(frozen=True)
class _Task:
    request_id: int
    spec: Any
    strategy: str
    center: FloatArray
    sigma: float
    seed: int
    deadline: float
    t0: float
    max_solves: int | None
    sqp: SqpSettings
    slot: int = 0
    stride: int = 1

    def indices(self) -> Iterator[int]:
        """This process's start indices: slot, slot + stride, ... below ``max_solves``."""
        index = self.slot
        while self.max_solves is None or index < self.max_solves:
            yield index
            index += self.stride


def _worker_main(tasks: Any, results: Any, stop: Any) -> None:
    """Worker process loop: build (and cache) the problem, claim starts, report solves.

    A worker ignores SIGINT (a terminal's Ctrl-C goes to the whole process group; the parent
    stops its workers itself) and exits on its own when its parent dies, even by SIGKILL.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # The parent's sentinel (a pipe end only the parent holds) closes the moment it dies, even
    # by SIGKILL and before it is reaped; the parent pid alone would not tell a zombie apart.
    parent = mp.parent_process()

    def orphaned() -> bool:
        if parent is None or parent.is_alive():
            return False
        # Nobody reads the results any more: exiting must not wait to flush them into a pipe
        # that may be full.
        results.cancel_join_thread()
        return True

    def should_stop() -> bool:
        return bool(stop.is_set()) or orphaned()

    cache: dict[Any, tuple[Any, SqpSolver]] = {}
    while True:
        try:
            task = tasks.get(timeout=PARENT_POLL_S)
        except queue.Empty:
            if orphaned():
                return
            continue
        if task is None or orphaned():
            return
        try:
            if task.spec not in cache:
                if len(cache) >= 4:
                    cache.clear()
                problem = task.spec.build()
                cache[task.spec] = (problem, SqpSolver(problem, task.sqp))
            problem, solver = cache[task.spec]
            solver.settings = task.sqp
            for index in task.indices():
                if should_stop() or time.monotonic() >= task.deadline:
                    break
                try:
                    solve = local_solve(problem, solver, task.strategy, task.center, task.sigma,
                                        task.seed, index, task.deadline, task.t0, should_stop)
                except Exception as exc:  # noqa: BLE001 - one bad start must not end the run
                    results.put((task.request_id, 'error', f'{type(exc).__name__}: {exc}'))
                    continue
                results.put((task.request_id, 'solve', solve))
        except Exception as exc:  # noqa: BLE001 - report and keep serving
            results.put((task.request_id, 'error', f'{type(exc).__name__}: {exc}'))
        results.put((task.request_id, 'done', os.getpid()))


@dataclass
class _Worker:
    process: Any
    tasks: Any
    results: Any


class WorkerPool:
    """Spawned worker processes, reused across runs; dead workers are replaced on demand."""

    def __init__(self) -> None:
        """Create the stop event; processes start lazily in :meth:`ensure`."""
        self._ctx = mp.get_context('spawn')
        self.stop = self._ctx.Event()
        self._workers: list[_Worker] = []
        self._next_request = 0

    def ensure(self, count: int) -> None:
        """Have ``count`` live workers (replacing dead ones, whose queues are discarded)."""
        alive = []
        for worker in self._workers:
            if worker.process.is_alive():
                alive.append(worker)
            else:
                worker.process.join(timeout=0)
                for channel in (worker.tasks, worker.results):
                    channel.cancel_join_thread()
                    channel.close()
        self._workers = alive
        while len(self._workers) < count:
            tasks, results = self._ctx.Queue(), self._ctx.Queue()
            process = self._ctx.Process(target=_worker_main, args=(tasks, results, self.stop),
                                        daemon=True, name='mpm-worker')
            process.start()
            self._workers.append(_Worker(process, tasks, results))

    @property
    def processes(self) -> list[Any]:
        """The worker processes (for tests and fault injection)."""
        return [w.process for w in self._workers]

    def new_request(self) -> int:
        """A fresh request id (results of earlier requests are then ignored)."""
        self._next_request += 1
        self.stop.clear()
        return self._next_request

    def submit(self, task: _Task, count: int) -> list[Any]:
        """Send the task to ``count`` workers as slots 1..count; returns those processes."""
        used = self._workers[:count]
        for slot, worker in enumerate(used, start=1):
            worker.tasks.put(replace(task, slot=slot))
        return [w.process for w in used]

    def poll(self, timeout: float) -> list[tuple[Any, ...]]:
        """Messages from every worker, waiting up to ``timeout`` s for the first one."""
        end = time.monotonic() + timeout
        while True:
            messages = []
            for worker in self._workers:
                try:
                    while True:
                        messages.append(worker.results.get_nowait())
                except queue.Empty:
                    pass
                except (EOFError, OSError, ValueError, pickle.UnpicklingError):
                    # A worker killed mid-write leaves a torn message: its queue is dead.
                    pass
            if messages or time.monotonic() >= end:
                return messages
            time.sleep(min(0.005, max(0.0, end - time.monotonic())))

    def close(self, timeout: float = 1.0) -> None:
        """Stop every worker: ask, then terminate, then kill; no orphans left."""
        self.stop.set()
        for worker in self._workers:
            try:
                worker.tasks.put_nowait(None)
            except (ValueError, OSError, queue.Full):
                pass
        end = time.monotonic() + timeout
        for worker in self._workers:
            process = worker.process
            process.join(timeout=max(0.0, end - time.monotonic()))
            if process.is_alive():
                process.terminate()
                process.join(timeout=0.5)
            if process.is_alive():
                process.kill()
                process.join(timeout=0.5)
        for worker in self._workers:
            for channel in (worker.tasks, worker.results):
                channel.cancel_join_thread()
                channel.close()
        self._workers = []


def _picklable(obj: object) -> bool:
    try:
        pickle.dumps(obj)
    except (pickle.PicklingError, AttributeError, TypeError):
        return False
    return True


class Search:
    """Runs strategies on problems built from specs; owns the worker pool and a problem cache.

    Not thread-safe: one run at a time (the ROS node refuses concurrent requests as busy).
    """

    def __init__(self) -> None:
        """No processes are started until a run asks for more than one worker."""
        self._pool: WorkerPool | None = None
        self._cache: dict[Any, tuple[Any, SqpSolver]] = {}

    @property
    def pool(self) -> WorkerPool:
        """The worker pool (created on first use)."""
        if self._pool is None:
            self._pool = WorkerPool()
        return self._pool

    def warm(self, workers: int) -> None:
        """Start the worker processes a run with ``workers`` will use (the caller is one)."""
        if workers > 1:
            self.pool.ensure(workers - 1)

    def close(self) -> None:
        """Stop the worker processes."""
        if self._pool is not None:
            self._pool.close()
            self._pool = None

    def problem(self, spec: ProblemSpec) -> tuple[Any, SqpSolver]:
        """Build (or reuse) the problem of a spec and its solver."""
        try:
            cached = self._cache.get(spec)
        except TypeError:  # an unhashable spec is simply not cached
            cached = None
        if cached is None:
            problem = spec.build()
            cached = (problem, SqpSolver(problem))
            try:
                if len(self._cache) >= 4:
                    self._cache.clear()
                self._cache[spec] = cached
            except TypeError:
                pass
        return cached

    def run(self, spec: ProblemSpec, config: RunConfig,
            on_solve: ProgressCallback | None = None,
            cancel: threading.Event | None = None) -> RunResult:
        """Run ``config.strategy`` on the problem of ``spec``.

        Args:
            spec: how to build the problem (e.g. :class:`mpm_ros.core.problem.PostureSpec`).
            config: strategy, budget and limits.
            on_solve: called after every local solve with (solve, distinct minima sorted by
                cost, whether this solve found a new distinct minimum).
            cancel: set it to end the run early; the run returns what it found.

        Raises:
            MpmError: when the spec cannot be built (bad URDF, nominal in collision, ...).

        """
        t0 = time.monotonic()
        deadline = t0 + config.budget_s
        problem, solver = self.problem(spec)
        solver.settings = config.sqp
        seed = config.seed if config.seed is not None else \
            int(np.random.default_rng().integers(2 ** 62))
        sigma = config.effective_sigma
        warnings = list(problem.warnings)
        workers = config.effective_workers
        if workers > 1 and not _picklable(spec):
            warnings.append('the problem cannot be pickled (a lambda or local function?); '
                            'running with one worker')
            workers = 1

        def should_stop() -> bool:
            return cancel is not None and cancel.is_set()

        pool = self.pool if workers > 1 else None
        request_id = 0
        if pool is not None:
            pool.ensure(workers - 1)
            request_id = pool.new_request()

        center = problem.nominal_x
        local_maximum: SqpResult | None = None
        maximization_s: float | None = None
        if config.strategy == 'mpm':
            local_maximum = solver.solve(center, 'maximize',
                                         deadline=t0 + config.maximization_share * config.budget_s,
                                         should_stop=should_stop)
            maximization_s = time.monotonic() - t0
            if np.all(np.isfinite(local_maximum.x)):
                center = local_maximum.x

        minima = MinimaSet(config.distinct_threshold, problem.cost_resolution)
        counts = {'solves': 0, 'converged': 0, 'feasible': 0, 'dropped': 0}
        first: list[float] = []
        stop_reason = 'budget'

        def record(solve: LocalSolve) -> None:
            counts['solves'] += 1
            counts['converged'] += int(solve.converged)
            if solve.status in ('nonfinite', 'qp_failure'):
                counts['dropped'] += 1
            if not solve.feasible or solve.flat_directions is None:
                return
            counts['feasible'] += 1
            if not first:
                first.append(solve.finished_at_s)
            is_new = minima.add(Minimum(
                x=solve.x, coordinates=problem.coordinates(solve.x), cost=solve.cost,
                flat_directions=solve.flat_directions, solve_index=solve.index))
            if on_solve is not None:
                on_solve(solve, minima.sorted(), is_new)

        # The caller is slot 0 of ``workers`` interleaved start sequences.
        own_starts = _Task(request_id=0, spec=spec, strategy=config.strategy, center=center,
                           sigma=sigma, seed=seed, deadline=deadline, t0=t0,
                           max_solves=config.max_solves, sqp=config.sqp, slot=0, stride=workers)
        own_indices = own_starts.indices()
        worker_processes: list[Any] = []
        if pool is not None:
            worker_processes = pool.submit(replace(own_starts, request_id=request_id),
                                           workers - 1)
        pending = set(worker_processes)
        worker_failures = 0

        def drain(block_s: float) -> None:
            nonlocal worker_failures
            assert pool is not None
            for rid, kind, payload in pool.poll(block_s):
                if rid != request_id:
                    continue
                if kind == 'solve':
                    record(payload)
                elif kind == 'error':
                    counts['dropped'] += 1
                elif kind == 'done':
                    pending.difference_update([p for p in pending if p.pid == payload])
            for process in list(pending):
                if not process.is_alive():
                    pending.discard(process)
                    worker_failures += 1

        while True:
            if should_stop():
                stop_reason = 'cancelled'
                break
            if time.monotonic() >= deadline:
                stop_reason = 'budget'
                break
            if config.max_postures is not None and len(minima) >= config.max_postures:
                stop_reason = 'max_postures'
                break
            index = next(own_indices, None)
            if index is None:
                stop_reason = 'max_solves'
                # Wait for the workers' last solves.
                while pool is not None and pending and time.monotonic() < deadline \
                        and not should_stop():
                    drain(0.05)
                break
            try:
                solve = local_solve(problem, solver, config.strategy, center, sigma, seed,
                                    index, deadline, t0, should_stop)
            except Exception as exc:  # noqa: BLE001 - a failing start is dropped and counted
                counts['dropped'] += 1
                warnings.append(f'start {index} dropped: {type(exc).__name__}: {exc}')
                counts['solves'] += 1
                continue
            record(solve)
            if pool is not None:
                drain(0.0)

        if pool is not None:
            pool.stop.set()
            # In-flight worker solves stop at their next SQP iteration; collect them briefly.
            grace_end = time.monotonic() + 0.5
            while pending and time.monotonic() < grace_end:
                drain(0.02)
            worker_failures += sum(1 for p in pending if not p.is_alive())

        sorted_minima = minima.sorted()
        stats = RunStats(
            local_solves=counts['solves'], converged=counts['converged'],
            feasible=counts['feasible'], distinct=len(sorted_minima),
            isolated=sum(1 for m in sorted_minima if m.isolated),
            elapsed_s=time.monotonic() - t0, time_to_first_s=first[0] if first else None,
            maximization_s=maximization_s, dropped=counts['dropped'],
            worker_failures=worker_failures, workers=workers)
        return RunResult(strategy=config.strategy, seed=seed, sigma=sigma, minima=sorted_minima,
                         nominal_x=problem.nominal_x, local_maximum=local_maximum, stats=stats,
                         stop_reason=stop_reason, warnings=tuple(warnings))


def run_search(spec: ProblemSpec, config: RunConfig, on_solve: ProgressCallback | None = None,
               cancel: threading.Event | None = None) -> RunResult:
    """One-shot :meth:`Search.run` (worker processes are stopped afterwards)."""
    search = Search()
    try:
        return search.run(spec, config, on_solve=on_solve, cancel=cancel)
    finally:
        search.close()


__all__ = ['LocalSolve', 'RunConfig', 'RunResult', 'RunStats', 'Search', 'STRATEGIES',
           'WorkerPool', 'run_search', 'start_point']
