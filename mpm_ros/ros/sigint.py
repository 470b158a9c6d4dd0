"""SIGINT for a node whose callbacks run OSQP: taken in a thread of ours, not by a handler.

OSQP swaps in its own SIGINT handler for the length of every QP solve, so a Ctrl-C during a
request would only abort one QP and never reach rclpy. With SIGINT blocked in every thread it
stays pending until ``sigwait`` takes it in :func:`take_sigint`'s thread. Threads inherit the
mask of their creator but rclpy starts threads when imported, so the mask must be set before
the interpreter starts: the first call re-executes the program with SIGINT blocked (the mask
survives exec; worker processes inherit it too, and the node stops them). SIGTERM is left to
rclpy. The re-execution also limits glibc's malloc arenas (``MALLOC_ARENA_MAX``, unless set).
"""

from __future__ import annotations

from multiprocessing import resource_tracker
import os
import signal
import sys
import threading

MALLOC_ARENAS = 2


def reexecute_with_sigint_blocked(module: str) -> None:
    """Re-execute the program as ``python -m <module>`` with SIGINT blocked, unless it is.

    Called before a program's heavy imports (the node's ``__main__``), so that they are paid
    once, by the re-executed process; :func:`take_sigint` calls it too (a console script).

    Args:
        module: the program, as ``python -m <module>`` re-executes it (once, the first time).

    """
    if signal.SIGINT not in signal.pthread_sigmask(signal.SIG_BLOCK, ()):
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        # glibc gives every thread that allocates its own heap ("arena"); the executor's
        # threads each build problems and messages, and their arenas each keep a high-water
        # mark of fragmented memory: with the default 8 per core the node settled about 35 MB
        # higher over a 400-request soak. Read by glibc at start, hence set for the exec.
        os.environ.setdefault('MALLOC_ARENA_MAX', str(MALLOC_ARENAS))
        sys.stdout.flush()
        sys.stderr.flush()
        os.execv(sys.executable, [sys.executable, '-m', module, *sys.argv[1:]])


def take_sigint(module: str) -> threading.Event:
    """Block SIGINT everywhere and return an event set when one arrives.

    Args:
        module: the program, as ``python -m <module>`` re-executes it (once, the first time).

    """
    reexecute_with_sigint_blocked(module)
    # Starting multiprocessing's resource tracker UNBLOCKS SIGINT in the calling thread
    # (CPython 3.11 resource_tracker.ensure_running): start it now, then block again, so the
    # worker pool created later does not reopen the hole.
    resource_tracker.ensure_running()
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    requested = threading.Event()

    def wait() -> None:
        signal.sigwait({signal.SIGINT})
        requested.set()

    threading.Thread(target=wait, name='sigint', daemon=True).start()
    return requested
