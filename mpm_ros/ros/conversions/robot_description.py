"""``std_msgs/String`` robot_description -> a URDF text safe to hand to the core."""

from __future__ import annotations

import xml.etree.ElementTree as ElementTree

from mpm_ros.core.errors import RobotModelError
from mpm_ros.core.files import MAX_URDF_BYTES, size_text, unsafe_resource

MAX_ROBOT_DESCRIPTION_BYTES = MAX_URDF_BYTES


def check_robot_description(text: str, max_bytes: int = MAX_ROBOT_DESCRIPTION_BYTES) -> None:
    """Refuse a robot_description that is too large, not XML, or reads files outside a package.

    Mesh and texture paths are checked before pinocchio sees the URDF: a robot_description comes
    from the network, and an absolute or ``..`` path would make the node read any file.

    Raises:
        RobotModelError: the reason.

    """
    size = len(text.encode('utf-8', errors='surrogatepass'))
    if size > max_bytes:
        raise RobotModelError(
            f'robot_description of {size_text(size)} refused: larger than {size_text(max_bytes)}')
    try:
        root = ElementTree.fromstring(text)
    except ElementTree.ParseError as exc:
        raise RobotModelError(f'robot_description refused: not well-formed XML ({exc})') from exc
    if root.tag != 'robot':
        raise RobotModelError(
            f'robot_description refused: the root element is <{root.tag[:40]}>, not <robot>')
    for element in root.iter():
        filename = element.get('filename')
        if filename is None:
            continue
        reason = unsafe_resource(filename)
        if reason is not None:
            raise RobotModelError(
                f'robot_description refused: <{element.tag}> filename {filename[:80]!r} '
                f'{reason}')

