"""The anytime search loop of Algorithm 1, under a wall-clock budget.

    centre, local maximum ← strategy.centre(origin)      (Max-σ-Min: maximize from x₀)
    until the budget, the solve limit or the posture limit:
        x_s ← start i of the strategy                    (:mod:`mpm_ros.core.strategies`)
        x* ← minimize from x_s, certify it, keep it if it is a new distinct minimum

Only certified minima are kept (:mod:`mpm_ros.core.certificate`); the tally counts the others
by why they were not.

The calling process solves start indices 0, W, 2W, ... while the ``W − 1`` worker processes of
a :class:`~mpm_ros.core.workers.WorkerPool` solve the others and report back.

``auto`` (:class:`~mpm_ros.core.allocator.Allocator`) chooses each start's strategy from what
has come back, so its loop hands out one start at a time: to itself, and to each worker
(:data:`AUTO_QUEUED` queued at most, so that no worker waits while this process solves).
Max-σ-Min's maximization runs in this process when its arm is first chosen. Reproducible: with
one worker, a run the solve limit ends before the budget does decides and solves the same way
for the same seed. Not reproducible: with several workers (the choices depend on which solve
comes back first) or when the budget cuts the run (the horizon is measured in seconds).

A run around a chosen posture (``explore_from``) with ``explore_mode`` ``local`` (the default:
"more like this") looks for that posture's neighbours, whatever the strategy: its starts are
:class:`~mpm_ros.core.strategies.LocalSampling`'s around it, the chosen posture is certified
first and every minimum that is it again (the distinctness rule of :mod:`mpm_ros.core.minima`)
is left out (counted in ``RunStats.returned``), and ``RunResult.neighbourhood`` tells
:func:`~mpm_ros.core.selection.select_minima` to suggest the nearest others. More starts in
the budget (more workers, faster solves) find more of them, so the nearest come nearer.
"""

from __future__ import annotations

from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
import math
import numbers
import pickle
import threading
import time
from typing import Any

import numpy as np

from mpm_ros.core.allocator import PRIOR_SOLVE_S, Allocator
from mpm_ros.core.certificate import Certificate, certify
from mpm_ros.core.errors import ConfigError, InvalidInputError, choices_message
from mpm_ros.core.minima import DEFAULT_DISTINCT_THRESHOLD, MinimaSet, Minimum
from mpm_ros.core.selection import Neighbourhood
from mpm_ros.core.sqp import SqpResult, SqpSettings
from mpm_ros.core.strategies import (
    AUTO,
    LOCAL_SOLVERS,
    STRATEGIES,
    LocalSampling,
    LocalSolve,
    LocalSolver,
    MaxSigmaMin,
    NominalSampling,
    SearchProblem,
    Starts,
    UniformSampling,
    local_solve,
    strategy_named,
)
from mpm_ros.core.types import FloatArray
from mpm_ros.core.workers import (
    WORKERS_PER_CORE,
    Prepare,
    ProblemCache,
    ProblemSpec,
    Task,
    WorkerPool,
    max_workers,
    start_indices,
    usable_cores,
)

MAX_BUDGET_S = 3600.0
# A run ends within its budget plus a grace, the larger of these two: the time for the solves in
# flight to stop at their next iteration and for the run to wrap up (:attr:`RunConfig.grace_s`).
GRACE_MIN_S = 0.1
GRACE_SHARE = 0.05
# The workers' solves in flight are collected for this share of the grace (later ones are lost);
# the rest is for this process's own solve in flight to stop.
COLLECT_SHARE = 0.5
# A run whose first starts all fail (raise, or end without a usable point) stops after this
# many: every start failing the same way is a setting or a model that fails them all.
FAILED_STARTS_TO_STOP = 10
# Distinct reasons for dropped starts listed in the warnings (the rest are counted).
FAILURE_REASONS_LISTED = 5
# Statuses of a local solve that produced no usable point (counted as dropped).
DROPPED_STATUSES = ('nonfinite', 'qp_failure')
# Statuses of a solve that stopped short of its first-order test.
STALLED_STATUSES = ('stalled', 'iteration_limit')
# auto: starts queued per worker beyond the one it solves (a worker never waits for this
# process's own solve or maximization to end; choices are at most this many solves stale).
AUTO_QUEUED = 2
# Third entropy word of auto's draws (start i's own draws use (seed, i)).
AUTO_STREAM = 0x6175746F
# What a run around a chosen posture does: look for its neighbours, or run the strategy from it.
EXPLORE_MODES: tuple[str, ...] = ('local', 'strategy')


@dataclass(frozen=True)
class RunConfig:
    """One run of a strategy.

    Attributes:
        strategy: 'mpm', 'nominal', 'uniform' or 'auto' (each start from one of the three,
            chosen by what they have yielded so far: :class:`~mpm_ros.core.allocator.Allocator`).
        budget_s: wall-clock budget of the whole run (maximization included), seconds.
        max_postures: stop once this many distinct feasible minima are found (None: no cap).
        sigma: perturbation standard deviation in compared-coordinate units (radians); None
            uses the strategy's default (``default_sigma_deg`` of its strategy object; auto:
            each arm its own, 20° for nominal sampling and 5° for Max-σ-Min; a given sigma
            applies to both).
        seed: seed of the start sequence, a non-negative integer; None draws one (reported in
            the result).
        workers: processes solving (the caller counts as one), at most
            :func:`~mpm_ros.core.workers.max_workers` (2 per core); None uses every core.
        max_solves: stop after this many local solves (None: no cap).
        distinct_threshold: distinctness threshold of :mod:`mpm_ros.core.minima`, radians.
        maximization_share: the maximization gets at most this share of the budget.
        sqp: SQP tuning.
        local_solver: 'sqp' (the project's) or 'slsqp' (scipy's, the reference).
        centre_solver: the local solver of Max-σ-Min's maximization (None: ``local_solver``);
            comparing local solvers on the same starts needs the same local maximum.
        explore_from: (name, radians) of a posture to look around instead of the nominal
            ("more like this"); the nominal still fixes the feet and the closeness term.
            Empty: the nominal.
        explore_mode: what a run with ``explore_from`` does: 'local' looks for that posture's
            neighbours whatever the strategy (module docstring); 'strategy' runs the strategy
            from it (nominal sampling draws around it, Max-σ-Min maximizes from it).

    """

    strategy: str = 'mpm'
    budget_s: float = 2.0
    max_postures: int | None = None
    sigma: float | None = None
    seed: int | None = None
    workers: int | None = 1
    max_solves: int | None = None
    distinct_threshold: float = DEFAULT_DISTINCT_THRESHOLD
    maximization_share: float = 0.5
    sqp: SqpSettings = field(default_factory=SqpSettings)
    local_solver: str = 'sqp'
    centre_solver: str | None = None
    explore_from: tuple[tuple[str, float], ...] = ()
    explore_mode: str = 'local'

    def __post_init__(self) -> None:
        """Refuse impossible budgets, unknown strategies and solvers with a reason."""
        if self.strategy not in STRATEGIES:
            raise ConfigError(choices_message('strategy', self.strategy, STRATEGIES))
        if self.explore_mode not in EXPLORE_MODES:
            raise ConfigError(choices_message('explore mode', self.explore_mode, EXPLORE_MODES))
        for solver in (self.local_solver, self.centre_solver or self.local_solver):
            if solver not in LOCAL_SOLVERS:
                raise ConfigError(choices_message('local solver', solver, LOCAL_SOLVERS))
        for name, value in self.explore_from:
            if not (isinstance(value, (int, float)) and math.isfinite(value)):
                raise InvalidInputError(f'explore_from joint {name!r} is {value!r}, not a '
                                        'finite number')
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
        if self.seed is not None and not (_is_integer(self.seed) and self.seed >= 0):
            raise ConfigError(f'seed must be a non-negative integer (None: a fresh one per run), '
                              f'got {self.seed!r}')
        if self.workers is not None:
            check_workers(self.workers)
        if not 0.0 < self.maximization_share <= 1.0:
            raise ConfigError('maximization_share must be in (0, 1]')
        if not (math.isfinite(self.distinct_threshold) and self.distinct_threshold > 0):
            raise ConfigError('distinct_threshold must be > 0')

    @property
    def local(self) -> bool:
        """The run looks for the neighbours of ``explore_from`` (``explore_mode`` 'local')."""
        return bool(self.explore_from) and self.explore_mode == 'local'

    @property
    def effective_sigma(self) -> float:
        """σ in radians."""
        if self.sigma is not None:
            return self.sigma
        if self.local:
            return math.radians(LocalSampling.default_sigma_deg)
        if self.strategy == AUTO:  # auto reports its nominal arm's σ
            return math.radians(NominalSampling.default_sigma_deg)
        return math.radians(strategy_named(self.strategy).default_sigma_deg)

    @property
    def effective_workers(self) -> int:
        """Worker count, None resolved to the cores this process may use."""
        return self.workers if self.workers is not None else usable_cores()

    @property
    def grace_s(self) -> float:
        """How far past its budget a run may end: the larger of 0.1 s and 5 % of the budget."""
        return max(GRACE_MIN_S, GRACE_SHARE * self.budget_s)


def _is_integer(value: object) -> bool:
    """An integer (Python's or numpy's), not a bool."""
    return isinstance(value, numbers.Integral) and not isinstance(value, (bool, np.bool_))


def check_workers(workers: int) -> None:
    """Refuse a worker count below 1 or above what this machine can run.

    Raises:
        ConfigError: the reason, with the machine's limit.

    """
    limit = max_workers()
    if not _is_integer(workers) or workers < 1:
        raise ConfigError(f'workers must be an integer >= 1, got {workers!r}')
    if workers > limit:
        raise ConfigError(f'workers must be at most {limit} on this machine ({WORKERS_PER_CORE} '
                          f'per core, {usable_cores()} cores), got {workers}')


@dataclass(frozen=True)
class RunStats:
    """Counts and times of a run (seconds from the call).

    Attributes:
        local_solves: solves finished (every process).
        converged: solves whose solver passed its own first-order test.
        stalled: solves that stopped short of it (no merit decrease, iteration limit).
        feasible: end points passing the nonlinear check.
        certified: end points passing the certificate (the minima come from these).
        saddles_escaped: saddles the solves went on downhill from.
        distinct: distinct certified minima.
        isolated: those without a flat direction.
        elapsed_s, time_to_first_s (first certified minimum): seconds from the start of the
            clock, which is after ``setup_s``; a run ends within ``budget_s`` plus its grace
            (:attr:`RunConfig.grace_s`), ``elapsed_s`` says by how much it did.
        maximization_s: how long the maximization took (Max-σ-Min: from the call; auto: from
            when its Max-σ-Min arm was first chosen); None when there was none.
        dropped: solves that gave no usable point (non-finite, QP failure, exception).
        worker_failures: worker processes that died.
        workers: processes that solved.
        arm_solves: auto only: starts handed out per arm, (name, count) in
            :data:`~mpm_ros.core.allocator.ARMS` order (empty for the other strategies).
        budget_s: the run's budget.
        setup_s: before the clock started: the problem built, the worker processes started
            and each with the problem built (seconds).
        returned: a local run only: certified solves that came back to the chosen posture
            (left out of the minima).

    """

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
    stalled: int = 0
    certified: int = 0
    saddles_escaped: int = 0
    arm_solves: tuple[tuple[str, int], ...] = ()
    budget_s: float = 0.0
    setup_s: float = 0.0
    returned: int = 0


@dataclass(frozen=True)
class RunResult:
    """Outcome of a run: distinct feasible minima sorted by cost, and what it took.

    ``strategy`` is 'local' for a run that looked for a chosen posture's neighbours;
    ``neighbourhood`` is then that posture (else None), for
    :func:`~mpm_ros.core.selection.select_minima`.
    """

    strategy: str
    seed: int
    sigma: float
    minima: tuple[Minimum, ...]
    nominal_x: FloatArray
    local_maximum: SqpResult | None
    stats: RunStats
    stop_reason: str
    warnings: tuple[str, ...]
    maximum_certificate: Certificate | None = None
    explore_from: tuple[tuple[str, float], ...] = ()
    centre_x: FloatArray | None = None
    neighbourhood: Neighbourhood | None = None


ProgressCallback = Callable[[LocalSolve, tuple[Minimum, ...], bool], None]


@dataclass
class Tally:
    """The counts of a run so far (every process's solves)."""

    solves: int = 0
    converged: int = 0
    stalled: int = 0
    feasible: int = 0
    certified: int = 0
    saddles_escaped: int = 0
    dropped: int = 0
    worker_failures: int = 0
    first_certified_s: float | None = None

    def count(self, solve: LocalSolve) -> bool:
        """Count ``solve``; True when it is a certified minimum (with its flat directions)."""
        self.solves += 1
        self.converged += int(solve.converged)
        self.stalled += int(solve.status in STALLED_STATUSES)
        self.feasible += int(solve.feasible)
        self.saddles_escaped += solve.saddle_escapes
        if solve.status in DROPPED_STATUSES:
            self.dropped += 1
        if not solve.certified or solve.flat_directions is None:
            return False
        self.certified += 1
        if self.first_certified_s is None:
            self.first_certified_s = solve.finished_at_s
        return True


@dataclass
class _Run:
    """One run in progress: the distinct minima, the tally, and the workers still solving."""

    problem: SearchProblem
    minima: MinimaSet
    on_solve: ProgressCallback | None
    warnings: list[str]
    pool: WorkerPool | None = None
    request_id: int = 0
    pending: set[Any] = field(default_factory=set)
    tally: Tally = field(default_factory=Tally)
    # auto: told of every finished solve (solve, certified minimum, new) and of every start
    # that came back without a solve (its index).
    on_record: Callable[[LocalSolve, bool, bool], None] | None = None
    on_lost: Callable[[int], None] | None = None
    # auto: each worker's (pid) starts handed out and not yet done, oldest first.
    assigned: dict[int, deque[int]] = field(default_factory=dict)
    returned: set[int] = field(default_factory=set)
    # Starts that gave a usable point, and the reasons of those that did not (by reason).
    usable: int = 0
    failures: Counter[str] = field(default_factory=Counter)

    def record(self, solve: LocalSolve) -> None:
        """Count a solve, keep its minimum if it is feasible, tell the callback."""
        if solve.status in DROPPED_STATUSES:
            self.failures[f'the local solve ended {solve.status}'] += 1
        else:
            self.usable += 1
        certified = self.tally.count(solve)
        is_new = False
        if certified:
            assert solve.flat_directions is not None
            is_new = self.minima.add(Minimum(
                x=solve.x, coordinates=self.problem.coordinates(solve.x), cost=solve.cost,
                flat_directions=solve.flat_directions, solve_index=solve.index,
                kkt_residual=solve.kkt_residual, min_curvature=solve.min_curvature))
        if self.on_record is not None:
            self.on_record(solve, certified, is_new)
        if certified and self.on_solve is not None:
            self.on_solve(solve, self.minima.sorted(), is_new)

    def solve_own(self, solver: LocalSolver, starts: Starts, index: int, deadline: float,
                  t0: float, should_stop: Callable[[], bool]) -> None:
        """Solve start ``index`` in this process; a start that raises is dropped and counted."""
        try:
            solve = local_solve(self.problem, solver, starts, index, deadline, t0, should_stop)
        except Exception as exc:  # noqa: BLE001 - a failing start is dropped and counted
            self.tally.dropped += 1
            self.failures[f'{type(exc).__name__}: {exc}'] += 1
            self.tally.solves += 1
            if self.on_lost is not None:
                self.on_lost(index)
            return
        self.record(solve)
        if self.pool is not None:
            self.drain(0.0)

    def drain(self, block_s: float) -> None:
        """Take the workers' messages (waiting up to ``block_s``); notice dead workers."""
        assert self.pool is not None
        for rid, kind, payload in self.pool.poll(block_s):
            if rid != self.request_id:
                continue
            if kind == 'solve':
                self.returned.add(payload.index)
                self.record(payload)
            elif kind == 'error':
                self.tally.dropped += 1
                self.failures[payload] += 1
            elif kind == 'done':
                indices = self.assigned.get(payload)
                if indices:
                    index = indices.popleft()
                    if index not in self.returned and self.on_lost is not None:
                        self.on_lost(index)
                    if indices:  # more of its starts to come
                        continue
                self.pending.difference_update([p for p in self.pending if p.pid == payload])
        for process in list(self.pending):
            if not process.is_alive():
                self.pending.discard(process)
                self.tally.worker_failures += 1

    def wait_for_workers(self, deadline: float, should_stop: Callable[[], bool]) -> None:
        """Collect the workers' last solves until they are done, the deadline or a cancel."""
        while self.pool is not None and self.pending and time.monotonic() < deadline \
                and not should_stop():
            self.drain(0.05)

    def solve_interleaved(self, solver: LocalSolver, starts: Starts, workers: int,
                          config: RunConfig, deadline: float, t0: float,
                          should_stop: Callable[[], bool]) -> str:
        """Solve this process's slot 0 of ``workers`` start sequences; why it ended."""
        own_indices = start_indices(0, workers, config.max_solves)
        while (stop_reason := self.end_reason(deadline, config.max_postures, should_stop)) \
                is None:
            index = next(own_indices, None)
            if index is None:
                self.wait_for_workers(deadline, should_stop)
                return 'max_solves'
            self.solve_own(solver, starts, index, deadline, t0, should_stop)
        return stop_reason

    def assign(self, number: int, task: Task, index: int) -> None:
        """Hand start ``index`` (a task of that one start) to worker ``number`` (auto)."""
        assert self.pool is not None
        process = self.pool.assign(number, task)
        self.assigned.setdefault(process.pid, deque()).append(index)
        self.pending.add(process)

    @property
    def failing(self) -> bool:
        """No start has given a usable point, and :data:`FAILED_STARTS_TO_STOP` have failed."""
        return self.usable == 0 and sum(self.failures.values()) >= FAILED_STARTS_TO_STOP

    def failure_warnings(self) -> list[str]:
        """The dropped starts by reason, the most frequent first (a few reasons, then a count)."""
        ranked = self.failures.most_common()
        lines = [f'{count} start{"s" if count > 1 else ""} dropped: {reason}'
                 for reason, count in ranked[:FAILURE_REASONS_LISTED]]
        if len(ranked) > FAILURE_REASONS_LISTED:
            others = sum(count for _, count in ranked[FAILURE_REASONS_LISTED:])
            lines.append(f'{others} more starts dropped for {len(ranked) - FAILURE_REASONS_LISTED}'
                         ' other reasons')
        return lines

    def failed_warning(self) -> str:
        """Why a ``failed`` run stopped: how many starts failed, and the most frequent reason."""
        reason = self.failures.most_common(1)[0][0]
        return (f'stopped: the first {sum(self.failures.values())} starts all failed and none '
                f'gave a usable point (the most frequent reason: {reason})')

    def stop_workers(self, until: float) -> None:
        """Stop the workers' solves and collect those in flight until ``until`` (monotonic)."""
        if self.pool is None:
            return
        self.pool.stop.set()
        if self.assigned:
            # auto's starts still queued will never be solved: stop waiting for them.
            for pid, count in self.pool.withdraw().items():
                indices = self.assigned.get(pid, deque())
                for _ in range(min(count, len(indices))):
                    indices.pop()
                if not indices:
                    self.pending.difference_update(
                        [p for p in self.pending if p.pid == pid])
        self.drain(0.0)
        while self.pending and time.monotonic() < until:
            self.drain(min(0.01, max(0.0, until - time.monotonic())))
        self.tally.worker_failures += sum(1 for p in self.pending if not p.is_alive())

    def end_reason(self, deadline: float, max_postures: int | None,
                   should_stop: Callable[[], bool]) -> str | None:
        """Why the run must end now (``cancelled``, ``failed``, ``budget``, ``max_postures``)."""
        if should_stop():
            return 'cancelled'
        if self.failing:
            return 'failed'
        if time.monotonic() >= deadline:
            return 'budget'
        if max_postures is not None and len(self.minima) >= max_postures:
            return 'max_postures'
        return None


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
        self._problems = ProblemCache()

    @property
    def pool(self) -> WorkerPool:
        """The worker pool (created on first use)."""
        if self._pool is None:
            self._pool = WorkerPool()
        return self._pool

    def warm(self, workers: int) -> None:
        """Start the worker processes a run with ``workers`` will use (the caller is one).

        They start in the background; a run waits for them before its clock starts.

        Raises:
            ConfigError: more workers than this machine can run (:func:`check_workers`).

        """
        check_workers(workers)
        if workers > 1:
            self.pool.ensure(workers - 1)

    def close(self) -> None:
        """Stop the worker processes."""
        if self._pool is not None:
            self._pool.close()
            self._pool = None

    def problem(self, spec: ProblemSpec, solver: str = 'sqp',
                sqp: SqpSettings | None = None) -> tuple[Any, LocalSolver]:
        """Build (or reuse) the problem of a spec and its local solver."""
        return self._problems.get(spec, solver, sqp)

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

        The clock starts once the problem is built and every worker process has started and
        built it too (``stats.setup_s``); the run then ends within ``config.budget_s`` plus
        ``config.grace_s``.

        Raises:
            MpmError: when the spec cannot be built (bad URDF, nominal in collision, ...).

        """
        began = time.monotonic()
        problem, solver = self.problem(spec, config.local_solver, config.sqp)
        _, centre_solver = self.problem(spec, config.centre_solver or config.local_solver,
                                        config.sqp)
        origin = problem.with_joints(dict(config.explore_from)) if config.explore_from else \
            problem.nominal_x
        seed = config.seed if config.seed is not None else \
            int(np.random.default_rng().integers(2 ** 62))
        neighbourhood, chosen = _chosen(problem, origin) if config.local else (None, None)
        run = _Run(problem, MinimaSet(config.distinct_threshold, problem.cost_resolution,
                                      excluded=(chosen,) if chosen is not None else ()),
                   on_solve, warnings=list(problem.warnings))
        workers = config.effective_workers
        if workers > 1 and not _picklable(spec):
            run.warnings.append('the problem cannot be pickled (a lambda or local function?); '
                                'running with one worker')
            workers = 1

        def should_stop() -> bool:
            return cancel is not None and cancel.is_set()

        if workers > 1:
            run.pool = self.pool
            run.pool.ensure(workers - 1)
            run.request_id = run.pool.new_request()
            errors = run.pool.prepare(Prepare(run.request_id, spec, config.sqp,
                                              config.local_solver), workers - 1,
                                      should_stop=should_stop)
            run.warnings.extend(f'a worker cannot build the problem: {error}'
                                for error in sorted(set(errors)))
        t0 = time.monotonic()
        deadline = t0 + config.budget_s
        arm_solves: tuple[tuple[str, int], ...] = ()
        if config.strategy == AUTO and not config.local:
            auto = _Auto(run, spec, problem, centre_solver, config, origin, seed, t0, deadline,
                         workers, should_stop)
            stop_reason = auto.run(solver)
            centre, local_maximum, maximum_certificate = auto.centre, auto.local_maximum, \
                auto.maximum_certificate
            maximization_s = auto.maximization_s
            arm_solves = auto.allocator.solves()
        else:
            strategy = LocalSampling() if config.local else strategy_named(config.strategy)
            centre, local_maximum, maximum_certificate = strategy.centre(
                problem, centre_solver, origin,
                t0 + config.maximization_share * config.budget_s, should_stop)
            maximization_s = time.monotonic() - t0 if local_maximum is not None else None
            starts = Starts(strategy, centre, config.effective_sigma, seed)
            if run.pool is not None:
                # The caller is slot 0 of ``workers`` interleaved start sequences.
                task = Task(request_id=run.request_id, spec=spec, starts=starts,
                            deadline=deadline, t0=t0, max_solves=config.max_solves,
                            sqp=config.sqp, local_solver=config.local_solver, stride=workers)
                run.pending = set(run.pool.submit(task, workers - 1))
            stop_reason = run.solve_interleaved(solver, starts, workers, config, deadline, t0,
                                                should_stop)
        run.stop_workers(min(time.monotonic(), deadline) + COLLECT_SHARE * config.grace_s)
        run.warnings.extend(run.failure_warnings())
        if stop_reason == 'failed':
            run.warnings.insert(0, run.failed_warning())
        if maximum_certificate is not None and not maximum_certificate.certified:
            run.warnings.append(f'the local maximum is not certified: '
                                f'{maximum_certificate.reason}')
        elif local_maximum is not None and local_maximum.status == 'deadline':
            run.warnings.append('the maximization was cut by the budget (or a cancel) before '
                                'it converged: no certified local maximum')
        minima = run.minima.sorted()
        tally = run.tally
        stats = RunStats(
            local_solves=tally.solves, converged=tally.converged, feasible=tally.feasible,
            distinct=len(minima), isolated=sum(1 for m in minima if m.isolated),
            elapsed_s=time.monotonic() - t0, time_to_first_s=tally.first_certified_s,
            maximization_s=maximization_s, dropped=tally.dropped,
            worker_failures=tally.worker_failures, workers=workers, stalled=tally.stalled,
            certified=tally.certified, saddles_escaped=tally.saddles_escaped,
            arm_solves=arm_solves, budget_s=config.budget_s, setup_s=t0 - began,
            returned=run.minima.returned)
        return RunResult(strategy=LocalSampling.name if config.local else config.strategy,
                         seed=seed, sigma=config.effective_sigma,
                         minima=minima,
                         nominal_x=problem.nominal_x, local_maximum=local_maximum, stats=stats,
                         stop_reason=stop_reason, warnings=tuple(run.warnings),
                         maximum_certificate=maximum_certificate,
                         explore_from=config.explore_from, centre_x=centre,
                         neighbourhood=neighbourhood)


def _chosen(problem: SearchProblem, x: FloatArray) -> tuple[Neighbourhood, Minimum | None]:
    """The chosen posture of a local run, and itself as a minimum when it is a certified one."""
    certificate = certify(problem, x)
    cost = problem.cost(x)
    coordinates = problem.coordinates(x)
    neighbourhood = Neighbourhood(coordinates=coordinates, cost=cost,
                                  certified=certificate.certified)
    if not certificate.certified:
        return neighbourhood, None
    return neighbourhood, Minimum(x=x, coordinates=coordinates, cost=cost,
                                  flat_directions=certificate.flat_directions, solve_index=-1,
                                  kkt_residual=certificate.kkt_residual,
                                  min_curvature=certificate.min_curvature)


class _Auto:
    """The ``auto`` side of one run: the allocator, each arm's starts, the lazy maximization."""

    def __init__(self, run: _Run, spec: ProblemSpec, problem: SearchProblem,
                 centre_solver: LocalSolver, config: RunConfig, origin: FloatArray, seed: int,
                 t0: float, deadline: float, workers: int,
                 should_stop: Callable[[], bool]) -> None:
        """Nothing is solved yet; the nominal and uniform arms' starts are known already."""
        self.run_ = run
        self.spec = spec
        self.problem = problem
        self.centre_solver = centre_solver
        self.config = config
        self.origin = origin
        self.seed = seed
        self.t0 = t0
        self.deadline = deadline
        self.workers = workers
        self.should_stop = should_stop
        self.allocator = Allocator(problem.cost_resolution)
        sigma = config.sigma
        self.starts: dict[str, Starts] = {
            NominalSampling.name: Starts(
                NominalSampling(), origin,
                sigma if sigma is not None else math.radians(NominalSampling.default_sigma_deg),
                seed),
            UniformSampling.name: Starts(UniformSampling(), origin, 0.0, seed)}
        self.mpm_sigma = sigma if sigma is not None else \
            math.radians(MaxSigmaMin.default_sigma_deg)
        self.arm_of: dict[int, str] = {}
        self.next_index = 0
        self.exhausted = False  # the solve limit is reached: no more starts
        self.seconds = 0.0  # of the finished solves and the maximization, every process
        self.work = 0.0  # their SQP iterations
        self.centre: FloatArray = origin
        self.local_maximum: SqpResult | None = None
        self.maximum_certificate: Certificate | None = None
        self.maximization_s: float | None = None
        run.on_record = self.observe
        run.on_lost = self.lost

    def observe(self, solve: LocalSolve, certified: bool, new: bool) -> None:
        """A solve came back: tell the allocator, and time it for the horizon."""
        self.seconds += solve.elapsed_s
        self.work += solve.iterations
        self.allocator.record(self.arm_of.get(solve.index, solve.arm), solve.iterations,
                              solve.cost if certified else None, new)

    def lost(self, index: int) -> None:
        """A start came back without a solve (it raised)."""
        if index in self.arm_of:
            self.allocator.dropped(self.arm_of[index])

    def horizon(self) -> float:
        """SQP iterations the run can still do: every process, budget and solve limit.

        At the pace measured so far in the run; before anything has finished, at
        :data:`~mpm_ros.core.allocator.PRIOR_SOLVE_S` per solve of the pooled mean work.
        """
        processes = 1 + (sum(1 for p in self.run_.pool.processes[:self.workers - 1]
                             if p.is_alive()) if self.run_.pool is not None else 0)
        remaining_s = max(0.0, self.deadline - time.monotonic())
        if self.work > 0 and self.seconds > 0:
            by_time = remaining_s * processes * self.work / self.seconds
        else:
            by_time = remaining_s * processes / PRIOR_SOLVE_S * self.allocator.mean_work()
        by_solves = math.inf
        if self.config.max_solves is not None:
            by_solves = (self.config.max_solves - self.next_index) * \
                self.allocator.mean_work()
        return min(by_time, by_solves)

    def next_start(self) -> tuple[int, Starts] | None:
        """The next start (index and its arm's starts); None at the solve limit or the end."""
        if self.config.max_solves is not None and self.next_index >= self.config.max_solves:
            self.exhausted = True
            return None
        # The Thompson draws of start i come from (seed, i): a one-worker run with a solve
        # limit chooses the same way every time.
        draws = np.random.default_rng([self.seed, self.next_index, AUTO_STREAM])
        arm = self.allocator.choose(self.horizon(), draws)
        if arm not in self.starts:
            self.maximize()
            if time.monotonic() >= self.deadline or self.should_stop():
                return None
        index = self.next_index
        self.next_index += 1
        self.arm_of[index] = arm
        self.allocator.started(arm)
        return index, self.starts[arm]

    def maximize(self) -> None:
        """Max-σ-Min's maximization, from the origin, at most its share of the time left."""
        began = time.monotonic()
        share = self.config.maximization_share * max(0.0, self.deadline - began)
        centre, maximum, certificate = MaxSigmaMin().centre(
            self.problem, self.centre_solver, self.origin, began + share, self.should_stop)
        self.maximization_s = time.monotonic() - began
        self.centre, self.local_maximum, self.maximum_certificate = centre, maximum, certificate
        iterations = maximum.iterations if maximum is not None else 0
        self.seconds += self.maximization_s
        self.work += iterations
        self.allocator.maximization_done()
        self.starts[MaxSigmaMin.name] = Starts(MaxSigmaMin(), centre, self.mpm_sigma, self.seed)

    def task(self, index: int, starts: Starts) -> Task:
        """A worker's task of the one start ``index``."""
        return Task(request_id=self.run_.request_id, spec=self.spec, starts=starts,
                    deadline=self.deadline, t0=self.t0, max_solves=index + 1,
                    sqp=self.config.sqp, local_solver=self.config.local_solver, slot=index,
                    stride=1)

    def feed_workers(self) -> None:
        """Give every live worker starts until it has ``1 + AUTO_QUEUED`` in hand."""
        pool = self.run_.pool
        if pool is None:
            return
        for number, process in enumerate(pool.processes[:self.workers - 1]):
            if not process.is_alive():
                continue
            while len(self.run_.assigned.get(process.pid, ())) < 1 + AUTO_QUEUED:
                start = self.next_start()
                if start is None:
                    return
                index, starts = start
                self.run_.assign(number, self.task(index, starts), index)

    def run(self, solver: LocalSolver) -> str:
        """Solve until the budget, the solve limit, the posture limit or a cancel; the reason."""
        run = self.run_
        while (stop_reason := run.end_reason(self.deadline, self.config.max_postures,
                                             self.should_stop)) is None:
            self.feed_workers()
            start = self.next_start() if not self.exhausted else None
            if start is None:
                if not self.exhausted:
                    continue  # the maximization took the rest of the time (or a cancel)
                run.wait_for_workers(self.deadline, self.should_stop)
                return 'max_solves'
            index, starts = start
            run.solve_own(solver, starts, index, self.deadline, self.t0, self.should_stop)
        return stop_reason


def run_search(spec: ProblemSpec, config: RunConfig, on_solve: ProgressCallback | None = None,
               cancel: threading.Event | None = None) -> RunResult:
    """One-shot :meth:`Search.run` (worker processes are stopped afterwards)."""
    search = Search()
    try:
        return search.run(spec, config, on_solve=on_solve, cancel=cancel)
    finally:
        search.close()


__all__ = ['EXPLORE_MODES', 'GRACE_MIN_S', 'GRACE_SHARE', 'MAX_BUDGET_S', 'ProgressCallback',
           'RunConfig', 'RunResult', 'RunStats', 'Search', 'Tally', 'check_workers', 'run_search']
