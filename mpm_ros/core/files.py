"""Files a user names (robot configs, URDFs, their meshes, SRDFs): one way to read them.

A file name can come from the network as easily as a message can (any participant of a ROS
domain may set a node's ``robot_config``), so a named file is trusted no more than a message.
The rules, checked before a byte is read:

1. symlinks are resolved, and the rules apply to the file they lead to;
2. only a regular file is read: a device (``/dev/zero``, ``/dev/urandom``), a FIFO, a socket
   or a directory is refused (reading one never ends, or blocks, or means nothing);
3. a file larger than the cap of its kind is refused (:data:`MAX_CONFIG_BYTES`,
   :data:`MAX_URDF_BYTES` — the ``robot_description`` message's cap —, :data:`MAX_SRDF_BYTES`,
   :data:`MAX_MESH_BYTES`), and so is a robot whose meshes add up to more than
   :data:`MAX_ROBOT_MESH_BYTES`.

The file is then opened without following a symlink and without blocking, checked again on the
open descriptor (a file swapped in between is refused, not read) and read up to its cap. A
refusal is an :class:`~mpm_ros.core.errors.UnreadableFileError`: one line that names the file
and the rule. Files pinocchio reads itself (meshes) are checked with the same rules by
:func:`checked_file` and handed to it by their resolved path.

:func:`unsafe_resource` is the stricter rule for resource names inside a URDF that came from the
network (``robot_description``): no absolute path, no URL but ``package://``, no ``..``.
"""

from __future__ import annotations

from collections.abc import Sequence
import os
from pathlib import Path
import stat

from mpm_ros.core.errors import UnreadableFileError

KIB = 1024
MIB = 1024 * KIB
MAX_CONFIG_BYTES = 1 * MIB
# The robot_description message's cap: a URDF file may be as large as the message, no larger.
MAX_URDF_BYTES = 10 * MIB
MAX_SRDF_BYTES = MAX_URDF_BYTES
MAX_MESH_BYTES = 64 * MIB
# Every mesh reference of a robot (collision and visual) is loaded on its own: their sum.
MAX_ROBOT_MESH_BYTES = 256 * MIB
PACKAGE_SCHEME = 'package://'
FILE_SCHEME = 'file://'


def size_text(n_bytes: int) -> str:
    """A byte count for people: ``12.0 MiB`` or ``3.5 KiB``."""
    if n_bytes >= MIB:
        return f'{n_bytes / MIB:.1f} MiB'
    return f'{n_bytes / KIB:.1f} KiB'


def _file_type(mode: int) -> str:
    """What a non-regular file is, as the refusal says it."""
    if stat.S_ISDIR(mode):
        return 'a directory'
    if stat.S_ISCHR(mode):
        return 'a character device'
    if stat.S_ISBLK(mode):
        return 'a block device'
    if stat.S_ISFIFO(mode):
        return 'a FIFO (named pipe)'
    if stat.S_ISSOCK(mode):
        return 'a socket'
    return 'not a regular file'


def _refusal(what: str, path: Path, resolved: Path | None, rule: str) -> UnreadableFileError:
    via = f' (a link to {resolved})' if resolved is not None and resolved != path.absolute() \
        else ''
    return UnreadableFileError(f'{what} {path}{via} refused: {rule}')


def _check_status(what: str, path: Path, resolved: Path, status: os.stat_result,
                  max_bytes: int) -> None:
    if not stat.S_ISREG(status.st_mode):
        raise _refusal(what, path, resolved,
                       f'{_file_type(status.st_mode)}; only regular files are read')
    if status.st_size > max_bytes:
        size, limit = size_text(status.st_size), size_text(max_bytes)
        if size == limit:  # just over: the rounded sizes would read the same
            size, limit = f'{status.st_size} bytes', f'{max_bytes}-byte ({limit})'
        raise _refusal(what, path, resolved, f'{size}, larger than the {limit} limit of a {what}')


def checked_file(path: str | os.PathLike[str], what: str, max_bytes: int) -> tuple[Path, int]:
    """The resolved path and size of a named file that the rules allow to be read.

    Args:
        path: the name given (relative to the working directory, or absolute).
        what: what the file is, for the message ('robot config', 'URDF', 'mesh', ...).
        max_bytes: the cap of its kind.

    Raises:
        UnreadableFileError: missing, unreadable, not a regular file, or over the cap.

    """
    given = Path(path)
    if '\x00' in str(given):
        raise UnreadableFileError(f'{what} {str(given)[:80]!r} refused: a NUL byte in the name')
    try:
        resolved = given.resolve(strict=True)
        status = os.stat(resolved)
    except FileNotFoundError as exc:
        raise UnreadableFileError(f'{what} not found: {given}') from exc
    except (OSError, RuntimeError) as exc:  # RuntimeError: a symlink loop (Python 3.11)
        reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        raise UnreadableFileError(f'cannot read {what} {given}: {reason}') from exc
    _check_status(what, given, resolved, status, max_bytes)
    return resolved, status.st_size


def read_user_file(path: str | os.PathLike[str], what: str, max_bytes: int) -> bytes:
    """The bytes of a named file, read under the rules (module docstring).

    Raises:
        UnreadableFileError: the file is refused (the message names it and the rule).

    """
    given = Path(path)
    resolved, _ = checked_file(given, what, max_bytes)
    flags = os.O_RDONLY | os.O_NONBLOCK | os.O_NOFOLLOW | os.O_CLOEXEC
    try:
        descriptor = os.open(resolved, flags)
    except OSError as exc:
        raise UnreadableFileError(f'cannot read {what} {given}: {exc.strerror}') from exc
    with os.fdopen(descriptor, 'rb') as stream:
        # The file checked may have been replaced since: check the one opened.
        _check_status(what, given, resolved, os.fstat(stream.fileno()), max_bytes)
        try:
            data = stream.read(max_bytes + 1)
        except OSError as exc:
            raise UnreadableFileError(f'cannot read {what} {given}: {exc.strerror}') from exc
    if len(data) > max_bytes:
        raise _refusal(what, given, resolved,
                       f'it grew past the {size_text(max_bytes)} limit of a {what} while read')
    return data


def read_user_text(path: str | os.PathLike[str], what: str, max_bytes: int) -> str:
    """The UTF-8 text of a named file, read under the rules (module docstring).

    Raises:
        UnreadableFileError: the file is refused, or is not UTF-8 text.

    """
    data = read_user_file(path, what, max_bytes)
    try:
        return data.decode('utf-8')
    except UnicodeDecodeError as exc:
        raise UnreadableFileError(
            f'{what} {path} refused: not UTF-8 text (byte {exc.start})') from exc


def unsafe_resource(filename: str) -> str | None:
    """Why a resource name in a URDF from the network may lead outside its package, or None."""
    if '\x00' in filename:
        return 'contains a NUL byte'
    if filename.startswith(PACKAGE_SCHEME):
        path = filename[len(PACKAGE_SCHEME):]
    elif '://' in filename:
        return 'only package:// URIs and relative paths are allowed'
    else:
        path = filename
    if path.startswith(('/', '\\', '~')) or (len(path) > 1 and path[1] == ':'):
        return 'is an absolute path'
    if any(part == '..' for part in path.replace('\\', '/').split('/')):
        return "climbs out of its package with '..'"
    return None


def resource_search_dirs(package_dirs: Sequence[str]) -> list[str]:
    """Where a URDF's ``package://`` and relative names are looked for, in pinocchio's order.

    The given directories, then ``ROS_PACKAGE_PATH`` and each ``AMENT_PREFIX_PATH`` entry's
    ``share`` (pinocchio's ``rosPaths()``).
    """
    found = list(package_dirs)
    found += [p for p in os.environ.get('ROS_PACKAGE_PATH', '').split(os.pathsep) if p]
    found += [f'{p}/share' for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep)
              if p]
    return found


def resource_path(filename: str, search_dirs: Sequence[str]) -> Path | None:
    """The file a URDF resource name stands for, as pinocchio resolves it; None if not found.

    ``package://p/f`` and a relative ``f``: the first of ``<dir>/p/f`` (``<dir>/f``) that exists,
    over ``search_dirs``; ``file:///a/f`` and ``/a/f``: that path.

    Raises:
        UnreadableFileError: a URL scheme pinocchio does not read.

    """
    scheme, separator, rest = filename.partition('://')
    if separator:
        if scheme in ('package', 'model'):
            candidates = [Path(d) / rest for d in search_dirs]
        elif scheme == 'file':
            candidates = [Path(rest)]
        else:
            raise UnreadableFileError(f'mesh {filename[:80]!r} refused: the {scheme}:// scheme '
                                      'is not read (package://, file:// or a path)')
    elif Path(filename).is_absolute():
        candidates = [Path(filename)]
    else:
        candidates = [Path(d) / filename for d in search_dirs]
    return next((c for c in candidates if os.path.exists(c)), None)


__all__ = ['MAX_CONFIG_BYTES', 'MAX_MESH_BYTES', 'MAX_ROBOT_MESH_BYTES', 'MAX_SRDF_BYTES',
           'MAX_URDF_BYTES', 'checked_file', 'read_user_file', 'read_user_text',
           'resource_path', 'resource_search_dirs', 'size_text', 'unsafe_resource']
