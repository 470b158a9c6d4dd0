"""Work that can block in C code, done in a child process that a cancel or a deadline kills.

pinocchio parses a URDF holding the interpreter lock, and nothing interrupts a parse: measured,
a 1 MB URDF of 3000 links took 48 s to build its geometry, during which no other thread of the
process ran. In a thread of the node it would stop every callback and keep the process from
exiting; in a child process the node keeps serving and stops it at once. :func:`call_in_child`
runs a function there and returns its result (or raises its :class:`~mpm_ros.core.errors.MpmError`
again), or kills the child at the deadline or when the cancel event is set.

The children are forked from multiprocessing's fork server, a process started once with the
robot modules imported (:func:`start_child_server`), so each costs milliseconds, not the second
a fresh interpreter takes to import pinocchio. A child dies with the server
(``PR_SET_PDEATHSIG``), and the server with its parent, even by SIGKILL.
"""

from __future__ import annotations

from collections.abc import Callable
import ctypes
import multiprocessing as mp
from multiprocessing import forkserver
import os
import signal
import sys
import threading
import time
from typing import Any

from mpm_ros.core.errors import CancelledError, MpmError, TimeLimitError

# Imported once in the fork server, so a child starts with them.
CHILD_PRELOAD = ('mpm_ros.core.problem',)
# How often the parent looks at the cancel event and the deadline while a child works.
POLL_S = 0.02
PR_SET_PDEATHSIG = 1


def start_child_server() -> None:
    """Start the fork server if it is not up, with :data:`CHILD_PRELOAD` imported.

    A child imports the program's main module, as multiprocessing's children do; when the
    program is a module (``python -m mpm_ros.ros.node``) the server imports it too, so that a
    child finds it imported (0.25 s less per child for the node).
    """
    main = getattr(sys.modules['__main__'], '__spec__', None)
    name = getattr(main, 'name', None)
    program = [name] if name and not name.endswith('__main__') else []
    mp.set_forkserver_preload([*CHILD_PRELOAD, *program])
    forkserver.ensure_running()


def stop_child_server() -> None:
    """Stop the fork server at once (its children die with it); a later call starts a new one.

    Left alone it exits when its parent does, but only after tearing down its interpreter
    (measured 0.2–0.4 s after the node); a program that ends stops it first.
    """
    server = forkserver._forkserver
    state = vars(server)
    with state['_lock']:
        pid = state.get('_forkserver_pid')
        if pid is None:
            return
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass
        # multiprocessing's own stop (as its tests use it): close the pipe, reap, forget.
        server._stop_unlocked()  # type: ignore[attr-defined]


def _die_with_parent() -> None:
    """Have the kernel kill this process when its parent (the fork server) dies (Linux)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    except (OSError, AttributeError):
        return
    if os.getppid() == 1:  # the parent died before the call: nobody waits for the answer
        os._exit(1)


def _child_main(connection: Any, function: Callable[..., Any], args: tuple[Any, ...]) -> None:
    # multiprocessing hands every child the parent's end of the server's "alive" pipe; while a
    # child holds it, the server does not notice that the parent died, and neither exits.
    server = vars(forkserver._forkserver)
    alive = server.get('_forkserver_alive_fd')
    if alive is not None:
        try:
            os.close(alive)
        except OSError:
            pass
        server['_forkserver_alive_fd'] = None
    _die_with_parent()
    try:
        answer: tuple[str, Any] = ('ok', function(*args))
    except MpmError as exc:
        answer = ('error', exc)
    except BaseException as exc:  # noqa: BLE001 - reported to the parent as text
        answer = ('crash', f'{type(exc).__name__}: {exc}')
    try:
        connection.send(answer)
    except Exception as exc:  # noqa: BLE001 - e.g. a result that cannot be pickled
        connection.send(('crash', f'cannot return the result: {type(exc).__name__}: {exc}'))


def call_in_child(function: Callable[..., Any], args: tuple[Any, ...], what: str,
                  timeout_s: float, cancel: threading.Event | None = None) -> Any:
    """``function(*args)`` in a child process; its result.

    Args:
        function: a module-level function (it is named to the child, not copied).
        args: its picklable arguments.
        what: what the call does, for the messages ('loading the robot').
        timeout_s: the child is killed after this many seconds.
        cancel: the child is killed when this is set.

    Raises:
        MpmError: the one ``function`` raised, or one saying the child died.
        TimeLimitError: it took longer than ``timeout_s``.
        CancelledError: ``cancel`` was set.

    """
    start_child_server()
    context = mp.get_context('forkserver')
    receiver, sender = context.Pipe(duplex=False)
    process = context.Process(target=_child_main, args=(sender, function, args), daemon=True,
                              name='mpm-isolated')
    process.start()
    sender.close()
    deadline = time.monotonic() + timeout_s
    try:
        while not receiver.poll(POLL_S):
            if cancel is not None and cancel.is_set():
                raise CancelledError(f'{what} was cancelled')
            if time.monotonic() >= deadline:
                raise TimeLimitError(f'{what} took longer than {timeout_s:g} s; stopped')
            if not process.is_alive() and not receiver.poll(0):
                break
        try:
            kind, payload = receiver.recv()
        except (EOFError, OSError):
            process.join(timeout=1.0)
            raise MpmError(f'{what} failed: the process doing it died (exit code '
                           f'{process.exitcode})') from None
    finally:
        if process.is_alive():
            process.kill()
        process.join(timeout=1.0)
        receiver.close()
    if kind == 'ok':
        return payload
    if kind == 'error':
        raise payload
    raise MpmError(f'{what} failed: {payload}')


__all__ = ['CHILD_PRELOAD', 'call_in_child', 'start_child_server', 'stop_child_server']
