"""One BLAS thread while the engine computes.

Every matrix of the engine is small (at most a few hundred entries a side: 34 tangent
coordinates, tens of rows), where a multi-threaded BLAS only adds synchronization; on a
loaded machine its spinning threads compete with the work itself. Measured on this 2-core
machine under load (4 nominal-σ starts, same iterations): our SQP 1.0–1.5 s with OpenBLAS's
default threads against 0.63–0.67 s with one, scipy's SLSQP 14–21 s against 2.4–2.6 s.

:func:`single_threaded_blas` (and the decorator :func:`one_blas_thread`, on the solvers'
and the certificate) limits every BLAS library loaded in the process (numpy's and
scipy's) to one thread for the duration of a ``with`` block, and restores them after:
the engine never changes a user's settings outside its own calls.
"""

from __future__ import annotations

from collections.abc import Callable
import contextlib
import functools
from typing import Any, ParamSpec, TypeVar

from threadpoolctl import ThreadpoolController

_controller: ThreadpoolController | None = None
_P = ParamSpec('_P')
_R = TypeVar('_R')


def single_threaded_blas() -> contextlib.AbstractContextManager[Any]:
    """A context in which BLAS runs on one thread (about 8 µs to enter and leave)."""
    global _controller
    if _controller is None:
        # Created on first use, once numpy and scipy have loaded their BLAS libraries.
        _controller = ThreadpoolController()
    return _controller.limit(limits=1, user_api='blas')


def one_blas_thread(function: Callable[_P, _R]) -> Callable[_P, _R]:
    """``function`` run inside :func:`single_threaded_blas` (a decorator)."""
    @functools.wraps(function)
    def limited(*args: _P.args, **kwargs: _P.kwargs) -> _R:
        with single_threaded_blas():
            return function(*args, **kwargs)
    return limited


__all__ = ['one_blas_thread', 'single_threaded_blas']
