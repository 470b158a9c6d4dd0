"""Worker processes of the search: the pool, its queues and sentinels, each one's start indices.

``workers`` processes share the work of a run: the calling process solves too, and
``workers − 1`` worker processes (spawned once and reused by a :class:`WorkerPool`) each take
every W-th start index (process k solves k, k + W, k + 2W, ..., :func:`start_indices`), so no
lock is shared that a killed worker could leave held; each worker reports through its own queue
for the same reason. The GIL would serialize threads, hence processes.

Messages from a worker are ``(request_id, kind, payload)``: ``('solve', LocalSolve)``,
``('error', text)`` for a start that raised, ``('done', pid)`` once its indices are spent, and
``('ready', (pid, None or the error text))`` answering a :class:`Prepare`. The paper's strategies
send each worker one task for the whole run; ``auto`` sends tasks of one start each
(:meth:`WorkerPool.assign`), since it chooses every start's strategy as it goes.

Before a run's clock starts, :meth:`WorkerPool.prepare` has every worker started and its problem
built (:class:`Prepare`), so a budget is spent solving: a spawned interpreter takes about a
second to import the engine, longer than many budgets. How many workers a machine can run is
:func:`max_workers`: :data:`WORKERS_PER_CORE` per core this process may use; beyond that they
only take turns on the cores (measured: 32 workers on 2 cores, a 0.5 s budget ran 3.2 s and
solved nothing).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
import ctypes
from dataclasses import dataclass, replace
import gc
import multiprocessing as mp
import os
import pickle
import queue
import signal
import struct
import time
from typing import Any, Protocol

from mpm_ros.core.sqp import SqpSettings
from mpm_ros.core.strategies import LocalSolver, Starts, local_solve, local_solver

PARENT_POLL_S = 0.5
CACHED_PROBLEMS = 4
WORKERS_PER_CORE = 2
# How long a run waits for its workers to start and build the problem before its clock starts
# without the late ones (they then find their tasks' deadlines passed); a cancel ends it sooner.
PREPARE_TIMEOUT_S = 60.0


def usable_cores() -> int:
    """The cores this process may run on (its affinity mask, else the machine's count)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # no sched_getaffinity on this platform
        return max(1, os.cpu_count() or 1)


def max_workers() -> int:
    """The most worker processes a run may ask for on this machine (the caller counted)."""
    return WORKERS_PER_CORE * usable_cores()


class ProblemSpec(Protocol):
    """A picklable recipe for a problem (built once per process)."""

    def build(self) -> Any:
        """Return the SearchProblem."""


def return_freed_memory() -> None:
    """Free the dropped problems now and give the heap's free pages back to the system.

    A problem (pinocchio and coal models, the kernel, their caches) is freed in pieces that
    glibc keeps in its heap: building problem after problem raised a process's RSS by ~90 MB
    that stayed, none of it live (measured on S1 with moved obstacles: +79 MB after 10 builds,
    −12 MB after ``malloc_trim``). Without glibc (another libc) only the collection runs.
    """
    gc.collect()
    if _MALLOC_TRIM is not None:
        _MALLOC_TRIM(0)


def _malloc_trim() -> Any:
    try:
        return ctypes.CDLL(None).malloc_trim
    except (OSError, AttributeError):
        return None


_MALLOC_TRIM = _malloc_trim()


class ProblemCache:
    """The problems a process built from specs, each with its local solvers (a few at most)."""

    def __init__(self, size: int = CACHED_PROBLEMS) -> None:
        """Keep at most ``size`` problems; the cache is emptied when it is full."""
        self.size = size
        self._items: dict[Any, tuple[Any, dict[tuple[str, SqpSettings], LocalSolver]]] = {}

    def get(self, spec: ProblemSpec, solver: str = 'sqp',
            sqp: SqpSettings | None = None) -> tuple[Any, LocalSolver]:
        """The problem of ``spec`` and its local solver ``solver``, built on first use."""
        try:
            cached = self._items.get(spec)
        except TypeError:  # an unhashable spec is simply not cached
            cached = None
        if cached is None:
            if len(self._items) >= self.size:
                self._items.clear()
                return_freed_memory()
            cached = (spec.build(), {})
            try:
                self._items[spec] = cached
            except TypeError:
                pass
        problem, solvers = cached
        key = (solver, sqp or SqpSettings())
        if key not in solvers:
            solvers[key] = local_solver(problem, solver, key[1])
        return problem, solvers[key]


def start_indices(slot: int, stride: int, max_solves: int | None) -> Iterator[int]:
    """The start indices of process ``slot`` of ``stride``: slot, slot + stride, ... < max."""
    index = slot
    while max_solves is None or index < max_solves:
        yield index
        index += stride


@dataclass(frozen=True)
class Task:
    """What a worker solves for one request: its slot's starts until the deadline."""

    request_id: int
    spec: Any
    starts: Starts
    deadline: float
    t0: float
    max_solves: int | None
    sqp: SqpSettings
    local_solver: str = 'sqp'
    slot: int = 0
    stride: int = 1

    def indices(self) -> Iterator[int]:
        """This process's start indices: slot, slot + stride, ... below ``max_solves``."""
        return start_indices(self.slot, self.stride, self.max_solves)


@dataclass(frozen=True)
class Prepare:
    """Build (and cache) the problem of ``spec`` and its solver, then answer ``ready``."""

    request_id: int
    spec: Any
    sqp: SqpSettings
    local_solver: str = 'sqp'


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

    cache = ProblemCache()
    while True:
        try:
            task = tasks.get(timeout=PARENT_POLL_S)
        except queue.Empty:
            if orphaned():
                return
            continue
        if task is None or orphaned():
            return
        if isinstance(task, Prepare):
            error = None
            try:
                cache.get(task.spec, task.local_solver, task.sqp)
            except Exception as exc:  # noqa: BLE001 - reported; its starts will report it too
                error = f'{type(exc).__name__}: {exc}'
            results.put((task.request_id, 'ready', (os.getpid(), error)))
            continue
        try:
            problem, solver = cache.get(task.spec, task.local_solver, task.sqp)
            for index in task.indices():
                if should_stop() or time.monotonic() >= task.deadline:
                    break
                try:
                    solve = local_solve(problem, solver, task.starts, index, task.deadline,
                                        task.t0, should_stop)
                except Exception as exc:  # noqa: BLE001 - one bad start must not end the run
                    results.put((task.request_id, 'error', f'{type(exc).__name__}: {exc}'))
                    continue
                results.put((task.request_id, 'solve', solve))
        except Exception as exc:  # noqa: BLE001 - report and keep serving
            results.put((task.request_id, 'error', f'{type(exc).__name__}: {exc}'))
        results.put((task.request_id, 'done', os.getpid()))


class StopFlag:
    """The pool's "stop now" flag, shared with the workers without a lock.

    ``multiprocessing.Event`` guards its flag with a lock in shared memory: a worker killed
    while it asked ``is_set()`` (the compiled SQP loop asks every iteration) leaves that lock
    held, and the parent's next ``set()`` blocks for good. One byte written by one process and
    read by the others needs no lock.
    """

    def __init__(self, context: Any) -> None:
        """A cleared flag in shared memory of ``context`` (a multiprocessing context)."""
        self._flag = context.RawValue(ctypes.c_bool, False)

    def is_set(self) -> bool:
        """Whether the workers are to stop."""
        return bool(self._flag.value)

    def set(self) -> None:
        """Ask every worker to stop."""
        self._flag.value = True

    def clear(self) -> None:
        """Let the workers solve again (a new request)."""
        self._flag.value = False


class MessageReader:
    """Whole messages from a worker's result queue, read without ever blocking.

    ``multiprocessing.Queue.get_nowait`` blocks until the message it started to read is
    complete. A worker killed while its feeder thread writes one leaves half a message that
    never completes (this process holds the pipe's write end too, so no end-of-file comes
    either): the run would hang for good. This reads the pipe's bytes as they come and
    unpickles only complete frames, in :mod:`multiprocessing.connection`'s format: a 4-byte
    big-endian signed length (−1: an 8-byte length follows), then the pickle. A torn frame stays
    in the buffer, and goes with the dead worker's queue.
    """

    def __init__(self, results: Any) -> None:
        """Read ``results`` (a ``multiprocessing.Queue`` this process only reads from)."""
        # The queue's own reading end: nothing else in this process reads it.
        self._fd = results._reader.fileno()
        os.set_blocking(self._fd, False)
        self._buffer = bytearray()

    def read(self) -> list[Any]:
        """Every complete message that has arrived (none if the queue is closed)."""
        while True:
            try:
                chunk = os.read(self._fd, 1 << 16)
            except BlockingIOError:
                break
            except OSError:  # closed with its dead worker
                return []
            if not chunk:
                break
            self._buffer += chunk
        messages = []
        while len(self._buffer) >= 4:
            (size,) = struct.unpack_from('!i', self._buffer)
            start = 4
            if size == -1:
                if len(self._buffer) < 12:
                    break
                (size,) = struct.unpack_from('!Q', self._buffer, 4)
                start = 12
            if len(self._buffer) < start + size:
                break
            frame = bytes(self._buffer[start:start + size])
            del self._buffer[:start + size]
            try:
                messages.append(pickle.loads(frame))
            except Exception:  # noqa: BLE001 - one unreadable message must not end the run
                continue
        return messages


@dataclass
class _Worker:
    process: Any
    tasks: Any
    results: Any
    reader: MessageReader


class WorkerPool:
    """Spawned worker processes, reused across runs; dead workers are replaced on demand."""

    def __init__(self) -> None:
        """Create the stop event; processes start lazily in :meth:`ensure`."""
        self._ctx = mp.get_context('spawn')
        self.stop = StopFlag(self._ctx)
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
            self._workers.append(_Worker(process, tasks, results, MessageReader(results)))

    @property
    def processes(self) -> list[Any]:
        """The worker processes (for tests and fault injection)."""
        return [w.process for w in self._workers]

    def new_request(self) -> int:
        """A fresh request id (results of earlier requests are then ignored)."""
        self._next_request += 1
        self.stop.clear()
        return self._next_request

    def prepare(self, task: Prepare, count: int, timeout_s: float = PREPARE_TIMEOUT_S,
                should_stop: Callable[[], bool] | None = None) -> list[str]:
        """Have the first ``count`` workers build the problem of ``task``; wait for them.

        Returns when each has answered or died, after ``timeout_s``, or when
        ``should_stop()``: the errors of the workers that could not build it (messages of other
        requests are dropped).
        """
        used = self._workers[:count]
        for worker in used:
            worker.tasks.put(task)
        waiting = {w.process.pid for w in used}
        errors: list[str] = []
        end = time.monotonic() + timeout_s
        while waiting and time.monotonic() < end and not (should_stop and should_stop()):
            for rid, kind, payload in self.poll(0.01):
                if rid == task.request_id and kind == 'ready':
                    pid, error = payload
                    waiting.discard(pid)
                    if error is not None:
                        errors.append(error)
            waiting -= {w.process.pid for w in used if not w.process.is_alive()}
        return errors

    def submit(self, task: Task, count: int) -> list[Any]:
        """Send the task to ``count`` workers as slots 1..count; returns those processes."""
        used = self._workers[:count]
        for slot, worker in enumerate(used, start=1):
            worker.tasks.put(replace(task, slot=slot))
        return [w.process for w in used]

    def assign(self, number: int, task: Task) -> Any:
        """Send ``task`` unchanged to worker ``number`` (0-based); returns its process.

        ``auto`` hands out one start at a time this way (a task of one index), a few queued
        per worker, so that each start's strategy is chosen from what came back so far.
        """
        worker = self._workers[number]
        worker.tasks.put(task)
        return worker.process

    def withdraw(self) -> dict[int, int]:
        """Take back the tasks no worker has claimed yet: {worker pid: how many}.

        A task still in its queue's feeder thread cannot be taken back; its deadline (or the
        stop event) makes the worker skip it.
        """
        taken: dict[int, int] = {}
        for worker in self._workers:
            try:
                while True:
                    worker.tasks.get_nowait()
                    taken[worker.process.pid] = taken.get(worker.process.pid, 0) + 1
            except (queue.Empty, EOFError, OSError, ValueError):
                pass
        return taken

    def poll(self, timeout: float) -> list[tuple[Any, ...]]:
        """Messages from every worker, waiting up to ``timeout`` s for the first one."""
        end = time.monotonic() + timeout
        while True:
            messages = [message for worker in self._workers for message in worker.reader.read()]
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


__all__ = ['PREPARE_TIMEOUT_S', 'WORKERS_PER_CORE', 'MessageReader', 'Prepare', 'ProblemCache',
           'ProblemSpec', 'StopFlag', 'Task', 'WorkerPool', 'max_workers', 'start_indices',
           'usable_cores']
