"""Solver faults never poison a run; worker processes never outlive or hang their parent."""

import math
import os
from pathlib import Path
import signal
import struct
import subprocess
import sys
import textwrap
import threading
import time

import numpy as np
import pytest

from mpm_ros.core import qp
from mpm_ros.core.generic import FunctionSpec
from mpm_ros.core.problem import PostureSpec
from mpm_ros.core.robot import default_config_path
from mpm_ros.core.search import RunConfig, Search, run_search
from mpm_ros.ros.clients import wait_until
from mpm_ros.tools.soak import children_of


def sometimes_nan(x):
    """A bowl that is NaN on a quarter of the box: starts there are dropped."""
    if x[0] > 0.5:
        return math.nan
    return float(x @ x)


def test_nonfinite_cost_drops_the_start_and_the_run_goes_on():
    spec = FunctionSpec(cost=sometimes_nan, lower=(-1.0, -1.0), upper=(1.0, 1.0))
    result = run_search(spec, RunConfig(strategy='uniform', budget_s=30.0, max_solves=40,
                                        seed=0, workers=1))
    assert result.stats.local_solves == 40
    assert result.stats.dropped > 0
    assert result.stats.feasible > 0
    assert result.minima[0].x == pytest.approx([0.0, 0.0], abs=1e-3)


def test_qp_failures_drop_the_start_and_the_run_goes_on(monkeypatch):
    original = qp.DaqpSolver.solve
    calls = {'n': 0}

    def failing_in_bursts(self, problem, at_lower=None):
        calls['n'] += 1
        if (calls['n'] // 10) % 3 == 0:
            return qp.QpSolution('failed', np.zeros(problem.dim), np.zeros(problem.b_eq.size),
                                 np.zeros(problem.b_in.size), np.zeros(problem.dim))
        return original(self, problem, at_lower)

    monkeypatch.setattr(qp.DaqpSolver, 'solve', failing_in_bursts)
    monkeypatch.setattr(qp.OsqpSolver, 'solve', failing_in_bursts)
    spec = FunctionSpec(cost=lambda x: float((x[0] - 0.2) ** 2 + x[1] ** 2),
                        lower=(-1.0, -1.0), upper=(1.0, 1.0))
    result = run_search(spec, RunConfig(strategy='nominal', budget_s=30.0, max_solves=30,
                                        seed=1, workers=1, sigma=0.3))
    assert result.stats.local_solves == 30
    assert result.stats.dropped > 0
    assert result.minima and all(np.all(np.isfinite(m.x)) for m in result.minima)
    assert result.minima[0].x == pytest.approx([0.2, 0.0], abs=1e-4)


def test_an_exception_in_one_start_is_counted_not_raised():
    def explodes_on_the_right(x):
        if x[0] > 0.5:
            raise RuntimeError('simulated model failure')
        return float(x @ x)

    spec = FunctionSpec(cost=explodes_on_the_right, lower=(-1.0,), upper=(1.0,))
    result = run_search(spec, RunConfig(strategy='uniform', budget_s=30.0, max_solves=30,
                                        seed=2, workers=1))
    assert result.stats.dropped > 0
    assert any('simulated model failure' in w for w in result.warnings)
    assert result.minima


PARENT = textwrap.dedent("""
    from mpm_ros.core.problem import PostureSpec
    from mpm_ros.core.robot import default_config_path
    from mpm_ros.core.search import RunConfig, Search
    search = Search()
    search.warm(2)
    print(' '.join(str(p.pid) for p in search.pool.processes), flush=True)
    search.run(PostureSpec(str(default_config_path())),
               RunConfig(strategy='nominal', budget_s=60.0, workers=2, seed=0))
""")


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    status = Path(f'/proc/{pid}/status')
    return status.exists() and 'State:\tZ' not in status.read_text()


def _wait_gone(pids, timeout):
    end = time.monotonic() + timeout
    while time.monotonic() < end and any(_alive(p) for p in pids):
        time.sleep(0.1)
    return [p for p in pids if _alive(p)]


def test_workers_exit_when_their_parent_is_killed():
    parent = subprocess.Popen([sys.executable, '-c', PARENT], stdout=subprocess.PIPE, text=True,
                              env=dict(os.environ))
    try:
        workers = [int(p) for p in parent.stdout.readline().split()]
        assert workers
        # Mid-run: each worker in its loop (solving the run's starts), the parent alive.
        assert wait_until(lambda: all(_ignores_sigint(w) for w in workers), 30.0), \
            'the workers did not start solving in 30 s'
        time.sleep(0.5)
        assert parent.poll() is None, 'the parent ended by itself: nothing tested'
        parent.kill()
        parent.wait(timeout=10)
        assert _wait_gone(workers, timeout=10) == []
    finally:
        parent.kill()


def _ignores_sigint(pid):
    """A worker running its loop (it ignores SIGINT there; still importing, it would not)."""
    try:
        command = Path(f'/proc/{pid}/cmdline').read_bytes()
        status = Path(f'/proc/{pid}/status').read_text()
    except OSError:
        return False
    if b'spawn_main' not in command:
        return False
    ignored = next(line.split()[1] for line in status.splitlines() if line.startswith('SigIgn:'))
    return bool(int(ignored, 16) & (1 << (signal.SIGINT - 1)))


def test_ctrl_c_ends_the_cli_with_its_workers():
    proc = subprocess.Popen(
        [sys.executable, '-m', 'mpm_ros.tools.cli', '--budget', '60', '--workers', '2', '--quiet'],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ),
        start_new_session=True)
    try:
        # Not a fixed sleep: the interrupt must come once main() runs the search (its handler
        # is set), with the worker in its loop, however long the imports take.
        started = wait_until(lambda: proc.poll() is not None or any(
            _ignores_sigint(c) for c in children_of(proc.pid)), 30.0)
        assert proc.poll() is None, proc.communicate()
        assert started, 'the CLI did not start its worker in 30 s'
        time.sleep(1.0)  # solving (OSQP running most of the time)
        children = children_of(proc.pid)
        os.killpg(proc.pid, signal.SIGINT)  # what a terminal's Ctrl-C does
        _, err = proc.communicate(timeout=10)
        assert proc.returncode == 130
        assert 'Traceback' not in err
        assert _wait_gone(children, timeout=10) == []
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)


def test_a_killed_worker_neither_hangs_the_run_nor_starves_the_next():

    spec = PostureSpec(str(default_config_path()))
    search = Search()
    try:
        # Workers started and the problem built in each: the kill lands inside the budget.
        search.run(spec, RunConfig(strategy='nominal', budget_s=30.0, workers=3, seed=0,
                                   max_solves=3))
        victim = search.pool.processes[0]
        threading.Timer(1.0, lambda: os.kill(victim.pid, signal.SIGKILL)).start()
        config = RunConfig(strategy='nominal', budget_s=2.5, workers=3, seed=0)
        result = search.run(spec, config)
        # The budget, the grace for solves in flight, and slack: the dead worker holds nothing.
        assert result.stats.elapsed_s < config.budget_s + config.grace_s + 1.0
        assert result.stats.worker_failures == 1
        assert result.stats.local_solves > 0
        # The survivor's results still arrive (no queue shared with the dead worker) ...
        survivor = search.pool.processes[1].pid
        again = search.run(spec, RunConfig(strategy='nominal', budget_s=120.0, workers=3,
                                           seed=1, max_solves=9))
        # ... and the next run has a full pool again, every slot solving its share.
        assert len([p for p in search.pool.processes if p.is_alive()]) == 2
        assert survivor in [p.pid for p in search.pool.processes]
        assert again.stats.local_solves == 9 and again.stats.worker_failures == 0
    finally:
        search.close()


def _put_and_die(results, payload, torn: bool) -> None:
    """A worker's last act: a whole message, then (torn) half of the next, then SIGKILL."""
    pipe = os.dup(results._writer.fileno())  # the queue's feeder closes its own on exit
    results.put(('request', 'solve', payload))
    results.close()
    results.join_thread()  # the whole message is in the pipe
    if torn:
        header = struct.pack('!i', 1 << 20)  # promises a megabyte ...
        os.write(pipe, header + b'\x80' * 1000)  # ... and sends a kilobyte
    os.kill(os.getpid(), signal.SIGKILL)


@pytest.mark.parametrize('torn', [False, True])
def test_a_message_torn_by_a_killed_worker_does_not_hang_the_reader(torn):
    import multiprocessing as mp

    from mpm_ros.core.workers import MessageReader

    context = mp.get_context('spawn')
    results = context.Queue()
    reader = MessageReader(results)
    payload = np.arange(300_000, dtype=float)  # 2.4 MB: read over many chunks
    child = context.Process(target=_put_and_die, args=(results, payload, torn))
    child.start()
    messages = []
    began = time.monotonic()
    # Read while it writes (the message is larger than the pipe holds), until it is dead.
    while child.is_alive() and time.monotonic() - began < 60.0:
        messages += reader.read()
        time.sleep(0.01)
    child.join(timeout=5.0)
    assert child.exitcode == -signal.SIGKILL
    messages += reader.read()
    # The whole message arrives; the torn one neither blocks nor shows up, now or later.
    assert len(messages) == 1 and messages[0][:2] == ('request', 'solve')
    np.testing.assert_array_equal(messages[0][2], payload)
    assert reader.read() == []
    results.close()


def _wait_for_stop(flag, forever: bool) -> None:
    """A worker's view of the stop flag: until it is set (or, ``forever``, until killed)."""
    while forever or not flag.is_set():
        flag.is_set()


def test_the_stop_flag_reaches_workers_and_survives_a_worker_killed_reading_it():
    import multiprocessing as mp

    from mpm_ros.core.workers import StopFlag

    context = mp.get_context('spawn')
    flag = StopFlag(context)
    reader = context.Process(target=_wait_for_stop, args=(flag, False))
    reader.start()
    time.sleep(0.5)
    flag.set()
    reader.join(timeout=60.0)
    assert reader.exitcode == 0  # it saw the flag set by this process
    flag.clear()
    # A worker killed in the middle of reading the flag (it reads nothing else) holds no lock
    # that the next set() would wait for: multiprocessing.Event's did.
    busy = context.Process(target=_wait_for_stop, args=(flag, True))
    busy.start()
    time.sleep(1.0)
    os.kill(busy.pid, signal.SIGKILL)
    busy.join(timeout=10.0)
    done = threading.Event()
    threading.Thread(target=lambda: (flag.set(), flag.clear(), flag.set(), done.set()),
                     daemon=True).start()
    assert done.wait(10.0) and flag.is_set()
