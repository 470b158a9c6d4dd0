"""The exceptions raised by the mpm_ros core.

Every message names the problem and, where there is a finite set of valid choices, lists them.
"""


class MpmError(Exception):
    """Base class of every error the core raises on bad input."""


class RobotModelError(MpmError):
    """The URDF or the robot config cannot be used (missing, unparsable, inconsistent)."""


class UnreadableFileError(RobotModelError):
    """A file the user named is refused: missing, not a regular file, too large, not text."""


class ConfigError(MpmError):
    """A run or problem setting is out of range or not one of the valid choices."""


class InvalidInputError(MpmError):
    """A posture, obstacle or function given to the core is malformed (NaN, wrong size, ...)."""


class CancelledError(MpmError):
    """Work was stopped before it ended (a cancel, or the node shutting down)."""


class TimeLimitError(MpmError):
    """Work took longer than it may and was stopped."""


class InfeasibleNominalError(MpmError):
    """The nominal posture cannot seed the problem (feet off the ground, in collision, ...)."""


def choices_message(what: str, value: object, valid: object) -> str:
    """Format 'unknown <what> <value>; valid: a, b, c'."""
    valid_list = ', '.join(sorted(str(v) for v in valid))  # type: ignore[attr-defined]
    return f'unknown {what} {value!r}; valid: {valid_list}'
