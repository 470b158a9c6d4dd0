"""What every command-line tool's entry point does with its ``run``: exit with its status."""

from __future__ import annotations

from collections.abc import Callable, Sequence
import sys
from typing import NoReturn

INTERRUPTED = 130  # the shell's status for a command ended by SIGINT (128 + 2)


def exit_with(run: Callable[[Sequence[str] | None], int],
              argv: Sequence[str] | None = None) -> NoReturn:
    """Exit with ``run(argv)``'s status; Ctrl-C exits with 130 and no traceback."""
    try:
        sys.exit(run(argv))
    except KeyboardInterrupt:
        sys.exit(INTERRUPTED)


__all__ = ['INTERRUPTED', 'exit_with']
