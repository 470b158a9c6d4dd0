"""``sensor_msgs/JointState`` -> joint values by name: the nominal, or the centre of sampling.

The nominal posture comes from ``nominal_joint_states``; the centre of the next runs' sampling
from ``~/explore_from``, read more strictly.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping, Sequence
import math

from sensor_msgs.msg import JointState

from mpm_ros.core.errors import InvalidInputError
from mpm_ros.core.types import FloatArray

MAX_JOINT_NAMES = 1000
# A million-name JointState is 20 MB: refused unread, before rclpy makes 300 MB of objects.
MAX_JOINT_STATE_BYTES = 256 * 1024


def _checked_joint_state(msg: JointState, max_names: int) -> None:
    """Refuse a JointState that cannot be trusted as a whole (see the callers)."""
    names = msg.name
    positions = msg.position
    if len(names) > max_names:
        raise InvalidInputError(
            f'JointState with {len(names)} names ignored: more than the {max_names} allowed')
    if len(names) != len(positions):
        raise InvalidInputError(
            f'JointState ignored: {len(names)} names but {len(positions)} positions')
    if len(set(names)) != len(names):
        duplicates = sorted(n[:40] for n, count in Counter(names).items() if count > 1)
        raise InvalidInputError(f'JointState ignored: duplicate joint names {duplicates[:5]}')
    bad = [(n, p) for n, p in zip(names, positions) if not math.isfinite(p)]
    if bad:
        listed = ', '.join(f'{n!r}={p}' for n, p in bad[:5])
        raise InvalidInputError(f'JointState ignored: non-finite positions {listed}')


def _clamped(names: Sequence[str], positions: Sequence[float], index: Mapping[str, int],
             lower: FloatArray, upper: FloatArray, what: str,
             warnings: list[str]) -> dict[str, float]:
    values: dict[str, float] = {}
    for name, position in zip(names, positions):
        i = index.get(name)
        if i is None:
            continue
        value = float(position)
        clamped = min(max(value, float(lower[i])), float(upper[i]))
        if clamped != value:
            warnings.append(
                f'{what}: {name!r} = {value:.4f} rad is outside '
                f'[{float(lower[i]):.4f}, {float(upper[i]):.4f}]; clamped to {clamped:.4f}')
        values[name] = clamped
    return values


def nominal_from_joint_state(
    msg: JointState, joint_names: Sequence[str], lower: FloatArray, upper: FloatArray,
    max_names: int = MAX_JOINT_NAMES,
) -> tuple[dict[str, float], list[str]]:
    """Read the joint values of a nominal-posture JointState, matched by name.

    Unknown joints are ignored and values outside the limits are clamped, each with a warning.
    A message that cannot be trusted as a whole (too many names, names and positions of
    different lengths, duplicate names, a NaN or infinite position) is refused: applying part of
    a corrupt posture would silently move joints the operator did not choose.

    Args:
        msg: the message; ``velocity`` and ``effort`` are ignored.
        joint_names: the robot's actuated joints, in model order.
        lower: their lower limits (rad).
        upper: their upper limits (rad).
        max_names: the cap on ``len(msg.name)``.

    Returns:
        The values by joint name (only the joints the message sets) and the warnings.

    Raises:
        InvalidInputError: the message is refused (the message says why).

    """
    _checked_joint_state(msg, max_names)
    index = {name: i for i, name in enumerate(joint_names)}
    warnings: list[str] = []
    unknown = [n for n in msg.name if n not in index]
    if unknown:
        shown = ', '.join(repr(n[:40]) for n in unknown[:5])
        more = f' and {len(unknown) - 5} more' if len(unknown) > 5 else ''
        warnings.append(f'JointState: unknown joints ignored: {shown}{more}')
    values = _clamped(msg.name, msg.position, index, lower, upper, 'JointState', warnings)
    return values, warnings


def explore_from_joint_state(
    msg: JointState, joint_names: Sequence[str], lower: FloatArray, upper: FloatArray,
    max_names: int = MAX_JOINT_NAMES,
) -> tuple[dict[str, float], list[str]]:
    """Read a ``~/explore_from`` JointState: the centre of the next runs' sampling, by name.

    Stricter than the nominal: a joint the robot does not have refuses the whole message (a
    centre meant for another robot must not be half applied), as do the nominal's reasons. An
    empty message (no names) clears the centre: the runs sample around the nominal again. Values
    outside the limits are clamped with a warning; joints left out take the nominal's values.

    Returns:
        The values by joint name (empty: back to the nominal) and the warnings.

    Raises:
        InvalidInputError: the message is refused (the message says why).

    """
    _checked_joint_state(msg, max_names)
    index = {name: i for i, name in enumerate(joint_names)}
    unknown = [n for n in msg.name if n not in index]
    if unknown:
        shown = ', '.join(repr(n[:40]) for n in unknown[:5])
        more = f' and {len(unknown) - 5} more' if len(unknown) > 5 else ''
        valid = ', '.join(joint_names[:4])
        raise InvalidInputError(
            f'explore_from ignored: unknown joints {shown}{more} (the robot has '
            f'{len(joint_names)}: {valid}, ...)')
    warnings: list[str] = []
    values = _clamped(msg.name, msg.position, index, lower, upper, 'explore_from', warnings)
    return values, warnings

