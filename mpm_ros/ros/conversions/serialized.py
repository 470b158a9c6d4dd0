"""Raw (CDR) messages from the network, deserialized only when small enough.

rclpy turns a million-name JointState (20 MB) into 300 MB of Python objects, and a MarkerArray
costs about 90 µs per marker to deserialize, so the node subscribes to its large inputs as raw
bytes and checks their size first: the only cheap early refusal. Each message family's module
has its byte cap.
"""

from __future__ import annotations

from typing import TypeVar

from rclpy.serialization import deserialize_message

from mpm_ros.core.errors import InvalidInputError
from mpm_ros.core.files import size_text

MsgT = TypeVar('MsgT')


def deserialize_bounded(data: bytes, msg_type: type[MsgT], max_bytes: int, what: str) -> MsgT:
    """Deserialize a raw (CDR) message, refusing it unread when larger than ``max_bytes``.

    Raises:
        InvalidInputError: too large, or not a valid serialization of ``msg_type``.

    """
    if len(data) > max_bytes:
        raise InvalidInputError(f'{what} of {size_text(len(data))} ignored: larger than the '
                                f'{size_text(max_bytes)} limit')
    try:
        return deserialize_message(data, msg_type)
    except Exception as exc:  # noqa: BLE001 - rmw raises RMWError, TypeError, ... on garbage
        raise InvalidInputError(f'{what} ignored: cannot deserialize it ({exc})') from exc

