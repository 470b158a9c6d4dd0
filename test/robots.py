"""Robots the tests build: WAREC-1 with every collision primitive replaced by a mesh.

Convex polytopes (true hulls after loading) put kinks everywhere in the distance functions, so
they exercise the distance pieces where primitives do not.
"""

import math
from pathlib import Path
import xml.etree.ElementTree as ElementTree

import numpy as np

from mpm_ros.core.problem import PostureSpec
from mpm_ros.core.robot import default_config_path

CONFIG = Path(default_config_path())
SIDES = 24


def prism_obj(radius, length):
    """A cylinder as a closed mesh: a 24-gon prism along z, centred."""
    angles = np.linspace(0.0, 2 * math.pi, SIDES, endpoint=False)
    lines = []
    for z in (-length / 2, length / 2):
        lines += [f'v {radius * math.cos(a):.6f} {radius * math.sin(a):.6f} {z:.6f}'
                  for a in angles]
    for i in range(SIDES):
        j = (i + 1) % SIDES
        lines.append(f'f {i + 1} {j + 1} {j + 1 + SIDES} {i + 1 + SIDES}')
    lines.append('f ' + ' '.join(str(i + 1) for i in range(SIDES)))
    lines.append('f ' + ' '.join(str(i + 1 + SIDES) for i in reversed(range(SIDES))))
    return '\n'.join(lines) + '\n'


def box_obj(sx, sy, sz):
    corners = [(x, y, z) for x in (-sx / 2, sx / 2) for y in (-sy / 2, sy / 2)
               for z in (-sz / 2, sz / 2)]
    faces = [(1, 2, 4, 3), (5, 7, 8, 6), (1, 5, 6, 2), (3, 4, 8, 7), (1, 3, 7, 5), (2, 6, 8, 4)]
    return ''.join(f'v {x:.6f} {y:.6f} {z:.6f}\n' for x, y, z in corners) + \
        ''.join('f ' + ' '.join(map(str, face)) + '\n' for face in faces)


def write_mesh_warec1(folder: Path) -> PostureSpec:
    """WAREC-1 with mesh collision geometry (same shapes) written to ``folder``, as a spec."""
    tree = ElementTree.parse(CONFIG.parent / 'warec1.urdf')
    meshes = {}
    for collision in tree.getroot().iter('collision'):
        geometry = collision.find('geometry')
        shape = geometry[0]
        if shape.tag == 'cylinder':
            key = ('cylinder', shape.get('radius'), shape.get('length'))
            text = prism_obj(float(key[1]), float(key[2]))
        elif shape.tag == 'box':
            key = ('box', shape.get('size'))
            text = box_obj(*map(float, key[1].split()))
        else:
            continue
        name = meshes.setdefault(key, f'shape{len(meshes)}.obj')
        (folder / name).write_text(text)
        geometry.remove(shape)
        ElementTree.SubElement(geometry, 'mesh', filename=name)
    tree.write(folder / 'warec1_mesh.urdf')
    config = CONFIG.read_text().replace("urdf = 'warec1.urdf'", "urdf = 'warec1_mesh.urdf'")
    (folder / 'warec1_mesh.toml').write_text(config)
    return PostureSpec(str(folder / 'warec1_mesh.toml'))
