"""URDFs of random two-legged robots for the config tests: limb chains and four kinds of feet.

Each robot: a box torso, two mirrored legs of random length and joint order (hip yaw / roll /
pitch in any order, knee pitch, ankle pitch and roll in either order), two arms whose shoulder
is a continuous joint, and one kind of foot on the last leg link: ``box``, ``cylinder`` (a
vertical disc), ``spheres`` (four 5-mm spheres 3 cm under the ankle, the G1's kind) or ``mesh``
(an OBJ file of a chamfered block, written beside the URDF). No sole frame: the config finds
the soles.
"""

from __future__ import annotations

from dataclasses import dataclass
import itertools
from pathlib import Path

import numpy as np

FOOT_KINDS = ('box', 'cylinder', 'spheres', 'mesh')
# The hip joints before the knee and the ankle joints after it, by axis: six joints a leg in
# a random order (a leg with fewer cannot keep its foot flat where the body moves).
HIP_ORDERS = tuple(itertools.permutations(('x', 'y', 'z')))
ANKLE_ORDERS = (('y', 'x'), ('x', 'y'))
AXES = {'x': '1 0 0', 'y': '0 1 0', 'z': '0 0 1'}
LIMITS = {'x': (-0.6, 0.6), 'y': (-1.6, 1.6), 'z': (-0.8, 0.8)}


def inertial(mass: float, z: float = 0.0) -> str:
    i = max(1e-3, 0.02 * mass)
    return (f'<inertial><origin xyz="0 0 {z}"/><mass value="{mass}"/>'
            f'<inertia ixx="{i}" iyy="{i}" izz="{i}" ixy="0" ixz="0" iyz="0"/></inertial>')


def chamfered_block_obj(half: tuple[float, float, float], chamfer: float) -> str:
    """An OBJ of a block with its top edges chamfered (a convex mesh foot; bottom face flat)."""
    hx, hy, hz = half
    c = chamfer
    bottom = [(-hx, -hy, -hz), (hx, -hy, -hz), (hx, hy, -hz), (-hx, hy, -hz)]
    top = [(-hx + c, -hy + c, hz), (hx - c, -hy + c, hz), (hx - c, hy - c, hz),
           (-hx + c, hy - c, hz)]
    vertices = bottom + top
    faces = [(1, 3, 2), (1, 4, 3), (5, 6, 7), (5, 7, 8), (1, 2, 6), (1, 6, 5), (2, 3, 7),
             (2, 7, 6), (3, 4, 8), (3, 8, 7), (4, 1, 5), (4, 5, 8)]
    return '\n'.join([f'v {x} {y} {z}' for x, y, z in vertices] +
                     [f'f {a} {b} {c}' for a, b, c in faces]) + '\n'


@dataclass(frozen=True)
class Robot:
    """A generated robot: its URDF, the foot links and what the soles should be."""

    urdf: Path
    feet: tuple[str, str]
    sole_size: tuple[float, float]  # expected length and width, metres
    sole_below_ankle: float  # the sole's depth under the foot link's origin, metres
    joints: tuple[str, ...]


def foot_geometry(kind: str, folder: Path) -> tuple[str, tuple[float, float], float]:
    """Collision XML of a foot, its sole's length x width and depth under the link (m)."""
    if kind == 'box':
        return ('<collision><origin xyz="0.03 0 -0.03"/><geometry><box size="0.2 0.1 0.04"/>'
                '</geometry></collision>'), (0.2, 0.1), 0.05
    if kind == 'cylinder':
        return ('<collision><origin xyz="0.0 0 -0.035"/><geometry>'
                '<cylinder radius="0.07" length="0.03"/></geometry></collision>'), \
            (0.14, 0.14), 0.05
    if kind == 'spheres':
        spheres = ''.join(
            f'<collision><origin xyz="{x} {y} -0.03"/><geometry><sphere radius="0.005"/>'
            '</geometry></collision>'
            for x in (-0.05, 0.12) for y in (-0.03, 0.03))
        return spheres, (0.17, 0.06), 0.035
    if kind == 'mesh':
        (folder / 'foot.obj').write_text(chamfered_block_obj((0.1, 0.05, 0.02), 0.01))
        return ('<collision><origin xyz="0.03 0 -0.03"/><geometry><mesh filename="foot.obj"/>'
                '</geometry></collision>'), (0.2, 0.1), 0.05
    raise ValueError(kind)


def leg(side: str, y: float, hips: tuple[str, ...], ankles: tuple[str, ...], thigh: float,
        shin: float, foot_xml: str) -> tuple[str, list[str], str]:
    """A leg's XML from the torso, its joint names and its foot link."""
    axes = list(hips) + ['y'] + list(ankles)  # the knee between hip and ankle joints
    names = [f'{side}_hip_{a}' for a in hips] + [f'{side}_knee'] + \
        [f'{side}_ankle_{a}' for a in ankles]
    xml, parent = [], 'torso'
    for k, (axis, name) in enumerate(zip(axes, names)):
        link = f'{name}_link'
        if k == 0:
            origin = f'0 {y} -0.1'
        elif name.endswith('_knee'):
            origin = f'0 0 {-thigh}'
        elif name == f'{side}_ankle_{ankles[0]}':
            origin = f'0 0 {-shin}'
        else:
            origin = '0 0 0'
        low, high = LIMITS[axis]
        if name.endswith('_knee'):
            low, high = 0.0, 2.2  # the knee bends one way
        xml.append(f'<joint name="{name}" type="revolute"><parent link="{parent}"/>'
                   f'<child link="{link}"/><origin xyz="{origin}"/><axis xyz="{AXES[axis]}"/>'
                   f'<limit lower="{low}" upper="{high}" effort="150" velocity="5"/></joint>')
        if name == names[-1]:
            body = foot_xml
        elif name == f'{side}_hip_{hips[-1]}':
            body = (f'<collision><origin xyz="0 0 {-thigh / 2}"/><geometry>'
                    f'<cylinder radius="0.04" length="{thigh - 0.12}"/></geometry></collision>')
        elif name.endswith('_knee'):
            body = (f'<collision><origin xyz="0 0 {-shin / 2}"/><geometry>'
                    f'<cylinder radius="0.035" length="{shin - 0.12}"/></geometry></collision>')
        else:
            body = ''
        mass = 3.0 if name.endswith(('_knee', f'_hip_{hips[-1]}')) else 0.8
        z = -thigh / 2 if name == f'{side}_hip_{hips[-1]}' else \
            (-shin / 2 if name.endswith('_knee') else 0.0)
        xml.append(f'<link name="{link}">{inertial(mass, z)}{body}</link>')
        parent = link
    return '\n'.join(xml), names, parent


def arm(side: str, y: float, continuous_shoulder: bool) -> tuple[str, list[str]]:
    """A two-joint arm hanging at the torso's side; the shoulder pitch may be continuous."""
    shoulder = (f'<joint name="{side}_shoulder" type="continuous"><parent link="torso"/>'
                f'<child link="{side}_upper_arm"/><origin xyz="0 {y} 0.2"/>'
                '<axis xyz="0 1 0"/></joint>') if continuous_shoulder else \
        (f'<joint name="{side}_shoulder" type="revolute"><parent link="torso"/>'
         f'<child link="{side}_upper_arm"/><origin xyz="0 {y} 0.2"/><axis xyz="0 1 0"/>'
         '<limit lower="-3" upper="3" effort="40" velocity="5"/></joint>')
    xml = [shoulder,
           f'<link name="{side}_upper_arm">{inertial(1.0, -0.12)}<collision>'
           '<origin xyz="0 0 -0.12"/><geometry><cylinder radius="0.03" length="0.16"/>'
           '</geometry></collision></link>',
           f'<joint name="{side}_elbow" type="revolute"><parent link="{side}_upper_arm"/>'
           f'<child link="{side}_forearm"/><origin xyz="0 0 -0.25"/><axis xyz="0 1 0"/>'
           '<limit lower="-2" upper="0" effort="20" velocity="5"/></joint>',
           f'<link name="{side}_forearm">{inertial(0.7, -0.1)}<collision>'
           '<origin xyz="0 0 -0.12"/><geometry><cylinder radius="0.025" length="0.14"/>'
           '</geometry></collision></link>']
    return '\n'.join(xml), [f'{side}_shoulder', f'{side}_elbow']


def make_robot(folder: Path, seed: int, foot: str, continuous_shoulders: bool = True,
               one_leg: bool = False) -> Robot:
    """Write a random robot's URDF in ``folder`` (module docstring)."""
    rng = np.random.default_rng(seed)
    hips = HIP_ORDERS[int(rng.integers(len(HIP_ORDERS)))]
    ankles = ANKLE_ORDERS[int(rng.integers(len(ANKLE_ORDERS)))]
    thigh, shin = (float(round(v, 3)) for v in rng.uniform(0.25, 0.42, size=2))
    width = float(round(rng.uniform(0.09, 0.14), 3))
    foot_xml, size, depth = foot_geometry(foot, folder)
    parts, joints, feet = [], [], []
    for side, sign in (('left', 1.0), ('right', -1.0)):
        if one_leg and side == 'right':
            continue
        xml, names, foot_link = leg(side, sign * width, hips, ankles, thigh, shin, foot_xml)
        parts.append(xml)
        joints += names
        feet.append(foot_link)
    for side, sign in (('left', 1.0), ('right', -1.0)):
        xml, names = arm(f'{side}_arm', sign * 0.2, continuous_shoulders)
        parts.append(xml)
        joints += names
    torso = (f'<link name="torso">{inertial(12.0, 0.1)}<collision><origin xyz="0 0 0.12"/>'
             '<geometry><box size="0.18 0.28 0.3"/></geometry></collision></link>')
    urdf = folder / f'gen{seed}_{foot}.urdf'
    urdf.write_text(f'<?xml version="1.0"?>\n<robot name="gen{seed}_{foot}">\n{torso}\n' +
                    '\n'.join(parts) + '\n</robot>\n')
    return Robot(urdf, (feet[0], feet[-1]), size, depth, tuple(joints))
