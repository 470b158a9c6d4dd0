"""Files no reader should read: devices, a FIFO, a directory, links, files over the caps.

Shared by the CLI, node and node-process tests: :func:`hostile_files` makes them in a folder,
and :data:`CASES` says, for each, which option names it and what the refusal must say.
Oversized files are sparse (``truncate``): they take no disk space.
"""

from __future__ import annotations

import os
from pathlib import Path
from xml.etree import ElementTree

from mpm_ros.core.files import MAX_CONFIG_BYTES, MAX_MESH_BYTES, MAX_URDF_BYTES
from mpm_ros.core.robot import default_config_path

WARECI_URDF = default_config_path().parent / 'warec1.urdf'
CHARACTER_DEVICE = 'a character device; only regular files are read'

# (option, file key, what the refusal says). The option is a node parameter and a CLI dest.
CASES: list[tuple[str, str, str]] = [
    ('robot_config', '/dev/zero', f'robot config /dev/zero refused: {CHARACTER_DEVICE}'),
    ('urdf_path', '/dev/urandom', f'URDF /dev/urandom refused: {CHARACTER_DEVICE}'),
    ('robot_config', 'fifo', 'refused: a FIFO (named pipe); only regular files are read'),
    ('urdf_path', 'fifo', 'refused: a FIFO (named pipe)'),
    ('robot_config', 'directory', 'refused: a directory; only regular files are read'),
    ('urdf_path', 'directory', 'refused: a directory'),
    ('robot_config', 'link_to_zero', f'(a link to /dev/zero) refused: {CHARACTER_DEVICE}'),
    ('urdf_path', 'link_to_zero', f'(a link to /dev/zero) refused: {CHARACTER_DEVICE}'),
    ('robot_config', 'over_config_cap', f'refused: {MAX_CONFIG_BYTES + 1} bytes, larger than '
     f'the {MAX_CONFIG_BYTES}-byte (1.0 MiB) limit of a robot config'),
    ('urdf_path', 'over_urdf_cap', f'refused: {MAX_URDF_BYTES + 1} bytes, larger than the '
     f'{MAX_URDF_BYTES}-byte (10.0 MiB) limit of a URDF'),
    ('urdf_path', 'mesh_zero', f'mesh /dev/zero refused: {CHARACTER_DEVICE}'),
    ('urdf_path', 'mesh_urandom', f'mesh /dev/urandom refused: {CHARACTER_DEVICE}'),
    ('urdf_path', 'mesh_fifo', 'fifo refused: a FIFO (named pipe)'),
    ('urdf_path', 'mesh_directory', 'directory refused: a directory'),
    ('urdf_path', 'mesh_link_to_zero', f'(a link to /dev/zero) refused: {CHARACTER_DEVICE}'),
    ('urdf_path', 'mesh_over_cap', f'refused: {MAX_MESH_BYTES + 1} bytes, larger than the '
     f'{MAX_MESH_BYTES}-byte (64.0 MiB) limit of a mesh'),
]


def sparse_file(path: Path, size: int) -> Path:
    """A file of ``size`` bytes that takes no disk space."""
    with open(path, 'wb') as stream:
        stream.truncate(size)
    return path


def mesh_urdf(path: Path, mesh_filename: str) -> Path:
    """WAREC-1's URDF with a visual mesh ``mesh_filename`` on its first link."""
    root = ElementTree.parse(WARECI_URDF).getroot()
    visual = ElementTree.SubElement(root.find('link'), 'visual')
    ElementTree.SubElement(ElementTree.SubElement(visual, 'geometry'), 'mesh',
                           filename=mesh_filename)
    ElementTree.ElementTree(root).write(path)
    return path


def slow_urdf(path: Path, extra_links: int = 3000) -> Path:
    """WAREC-1 with many small boxes fixed to its torso: valid, and minutes for pinocchio.

    Measured: 1000 extra links load in 6 s, so 3000 take far longer than any test waits.
    """
    root = ElementTree.parse(WARECI_URDF).getroot()
    base = root.find('link').get('name')
    for i in range(extra_links):
        link = ElementTree.SubElement(root, 'link', name=f'extra_{i}')
        geometry = ElementTree.SubElement(ElementTree.SubElement(link, 'collision'), 'geometry')
        ElementTree.SubElement(geometry, 'box', size='0.01 0.01 0.01')
        joint = ElementTree.SubElement(root, 'joint', name=f'extra_joint_{i}', type='fixed')
        ElementTree.SubElement(joint, 'parent', link=base)
        ElementTree.SubElement(joint, 'child', link=f'extra_{i}')
    ElementTree.ElementTree(root).write(path)
    return path


def hostile_files(folder: Path) -> dict[str, str]:
    """Every file of :data:`CASES`, made in ``folder``, by key."""
    fifo = folder / 'fifo'
    os.mkfifo(fifo)
    directory = folder / 'directory'
    directory.mkdir()
    link = folder / 'link_to_zero'
    link.symlink_to('/dev/zero')
    files = {'/dev/zero': '/dev/zero', '/dev/urandom': '/dev/urandom', 'fifo': str(fifo),
             'directory': str(directory), 'link_to_zero': str(link),
             'over_config_cap': str(sparse_file(folder / 'big.toml', MAX_CONFIG_BYTES + 1)),
             'over_urdf_cap': str(sparse_file(folder / 'big.urdf', MAX_URDF_BYTES + 1))}
    huge = sparse_file(folder / 'huge.stl', MAX_MESH_BYTES + 1)
    for key, mesh in [('mesh_zero', '/dev/zero'), ('mesh_urandom', 'file:///dev/urandom'),
                      ('mesh_fifo', 'fifo'), ('mesh_directory', 'directory'),
                      ('mesh_link_to_zero', 'link_to_zero'), ('mesh_over_cap', huge.name)]:
        files[key] = str(mesh_urdf(folder / f'{key}.urdf', mesh))
    return files
