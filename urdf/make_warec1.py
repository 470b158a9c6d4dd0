#!/usr/bin/env python3
# Figures (kinematics, masses, centres of mass, joint ranges, sizes of the collision shapes) are
# the numbers of the public Choreonoid simulator model `share/model/WAREC1/WAREC1.body`,
# (c) 2017 Takanishi and Hashimoto labs, Waseda University, licensed CC BY-NC-SA 4.0.
# Only numbers were taken: no file or mesh of that model is copied. The geometry below is our own
# set of boxes and cylinders, and the inertias are computed from it.
"""Generate ``warec1.urdf``, a primitive-shape model of the WAREC-1 four-limbed robot.

Run ``python urdf/make_warec1.py`` to rewrite ``urdf/warec1.urdf`` (stdlib only).

Conventions:

* Root link ``torso``; the floating base is added by the loader. Torso frame: z along the long
  axis (up in the biped stance), x along the hip-roll axes, rear hips at z = 0, front hips at
  z = 0.5458 m. The torso carries the four hip-roll actuator housings, as in the source.
* Four identical 7-DoF limbs ``rl``, ``rr`` (rear) and ``fl``, ``fr`` (front). Each limb is the
  same chain in its own frames: joint axes x, y, z as in the source, straight limb along -z.
  A front limb is that chain mounted with a 180 deg rotation about x, so when straight it
  points up. Front-left is therefore the rear-right chain turned over (the robot is symmetric
  under a half turn about the torso's x axis), which fixes the hip-roll ranges below.
* Hip roll: a positive angle moves the straight rear-left leg towards +y (outwards), so
  ``rl`` and ``fr`` get -51..148 deg and ``rr`` and ``fl`` -148..51 deg: the 148 deg side is
  always abduction. The source writes the front pitch and yaw axes in the torso frame, so its
  front knees read -38..163 deg; in our rotated front frames the knee range is the rear one.
* Hip yaw and ankle yaw are unlimited in the source: bounded to +-pi here (revolute joints).
* The knee axis sits 0.046 m off the hip-ankle line, so the stretched (singular) limb, with
  the hip, knee and ankle pitch axes in one plane, is at knee_pitch = -0.299 rad, not at 0;
  the main flexion direction is negative (range -163..38 deg).
* ``<p>_sole``: fixed frame 0.148 m below the ankle-roll axis, axes of the ankle-roll link, at
  the centre of the bottom face of the foot plate (0.22 x 0.10 m). For a rear foot standing
  flat its z axis points up; the front soles ("hands") are the same frame on the front chains.
* Masses and centres of mass per link are the source's; each inertia is the inertia of the
  link's primitive shapes (mass spread by volume) about their own centroid, placed at the
  source's centre of mass. Static torques depend on masses and centres of mass only.
* Effort and velocity limits are not published: EFFORT_LIMIT and VELOCITY_LIMIT are
  placeholders.
"""

import argparse
from dataclasses import dataclass
import math
from pathlib import Path

EFFORT_LIMIT = 300.0  # N m, placeholder: WAREC-1 actuator torque limits are not published
VELOCITY_LIMIT = 5.0  # rad/s, placeholder: the source model leaves joint speeds unlimited

HIP_Y = 0.1649  # m, lateral offset of the hip-roll axes
FRONT_HIP_Z = 0.5458  # m, front hips along the torso axis
SOLE_DEPTH = 0.148  # m, sole surface below the ankle-roll axis
FOOT_SIZE = (0.22, 0.10, 0.03)  # m, foot plate (its bottom face is the sole)

TORSO_MASS = 47.12
TORSO_COM = (0.023, -0.001, 0.273)
TORSO_BOX = (0.22, 0.283, 0.465)
TORSO_BOX_Z = 0.275

# Limb joints, torso outwards: (name, axis, offset from the previous joint, range in degrees).
# The hip-roll offset is the hip mount and its range depends on the side (LIMBS).
LIMB_JOINTS = (
    ('hip_roll', (1, 0, 0), None, None),
    ('hip_pitch', (0, 1, 0), (0.0, 0.0, -0.169), (-107.0, 107.0)),
    ('hip_yaw', (0, 0, 1), (0.0, 0.0, -0.241), (-180.0, 180.0)),
    ('knee_pitch', (0, 1, 0), (0.046, 0.0, -0.078), (-163.0, 38.0)),
    ('ankle_yaw', (0, 0, 1), (-0.046, 0.0, -0.213), (-180.0, 180.0)),
    ('ankle_pitch', (0, 1, 0), (0.0, 0.0, -0.080), (-93.0, 93.0)),
    ('ankle_roll', (1, 0, 0), (0.0, 0.0, -0.154), (-106.0, 106.0)),
)

# Link after each joint: (mass in kg, centre of mass in the joint frame in m). The ankle-roll
# link carries the ankle-roll body, the force sensor and the hook/sole: 0.82 + 0.78 + 0.72 kg.
LINK_MASS = {
    'hip_roll': (2.40, (-0.008, 0.0, -0.097)),
    'hip_pitch': (8.64, (0.0, 0.0, -0.070)),
    'hip_yaw': (1.72, (0.020, 0.0, -0.029)),
    'knee_pitch': (5.72, (-0.021, 0.0, -0.065)),
    'ankle_yaw': (1.16, (0.0, 0.0, -0.029)),
    'ankle_pitch': (5.06, (0.002, 0.0, -0.077)),
    'ankle_roll': (0.82 + 0.78 + 0.72, (-0.008, 0.0, -0.090)),
}

# Limb prefix: (hip mount position in the torso frame, mount rpy, hip-roll range in degrees).
LIMBS = {
    'rl': ((0.0, HIP_Y, 0.0), (0.0, 0.0, 0.0), (-51.0, 148.0)),
    'rr': ((0.0, -HIP_Y, 0.0), (0.0, 0.0, 0.0), (-148.0, 51.0)),
    'fl': ((0.0, HIP_Y, FRONT_HIP_Z), (math.pi, 0.0, 0.0), (-148.0, 51.0)),
    'fr': ((0.0, -HIP_Y, FRONT_HIP_Z), (math.pi, 0.0, 0.0), (-51.0, 148.0)),
}

MATERIALS = {
    'torso_grey': (0.35, 0.35, 0.38, 1.0),
    'actuator_red': (0.75, 0.12, 0.10, 1.0),
    'frame_white': (0.85, 0.85, 0.85, 1.0),
    'sole_black': (0.10, 0.10, 0.10, 1.0),
}

ROT_X = (math.pi / 2, 0.0, 0.0)  # turns a URDF cylinder (along z) to lie along y
ROT_Y = (0.0, math.pi / 2, 0.0)  # turns a URDF cylinder (along z) to lie along x


@dataclass(frozen=True)
class Shape:
    """A primitive in a link frame: ``box`` (size x, y, z) or ``cylinder`` (radius, length)."""

    kind: str
    size: tuple[float, ...]
    xyz: tuple[float, float, float]
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    material: str = 'frame_white'
    collision: bool = True

    def volume(self) -> float:
        """Volume in m^3."""
        if self.kind == 'box':
            return self.size[0] * self.size[1] * self.size[2]
        radius, length = self.size
        return math.pi * radius ** 2 * length


def box(size, xyz, material='frame_white', collision=True):
    """Axis-aligned box."""
    return Shape('box', tuple(size), tuple(xyz), material=material, collision=collision)


def cylinder(axis, radius, length, xyz, material='actuator_red', collision=True):
    """Cylinder whose axis is the link's ``x``, ``y`` or ``z`` axis."""
    rpy = {'x': ROT_Y, 'y': ROT_X, 'z': (0.0, 0.0, 0.0)}[axis]
    return Shape('cylinder', (radius, length), tuple(xyz), rpy, material, collision)


def z_cylinder(radius, z_top, z_bottom, x=0.0, material='frame_white'):
    """Collision cylinder along the link's z axis between two heights."""
    return cylinder('z', radius, z_top - z_bottom, (x, 0.0, (z_top + z_bottom) / 2), material)


# Shapes per limb link, in the link's joint frame (the limb extends along -z). Collision
# proxies, about 7 per limb: hip actuator and thigh, knee actuator and shin, ankle column,
# force sensor and foot plate. The hip-roll and yaw links are brackets nested between their
# neighbours' actuators: visual only (they still define those links' inertias). The hip-roll
# actuators are part of the torso (TORSO_SHAPES).
FOOT_Z = -SOLE_DEPTH + FOOT_SIZE[2] / 2
LIMB_SHAPES = {
    'hip_roll': (
        box((0.14, 0.125, 0.012), (0.0, 0.0, -0.077), collision=False),
        box((0.06, 0.008, 0.10), (0.0, 0.079, -0.12), collision=False),
        box((0.06, 0.008, 0.10), (0.0, -0.079, -0.12), collision=False),
    ),
    'hip_pitch': (
        cylinder('y', 0.078, 0.15, (0.0, 0.0, 0.0)),
        z_cylinder(0.062, -0.070, -0.225),
    ),
    'hip_yaw': (
        box((0.09, 0.15, 0.012), (0.02, 0.0, -0.008), collision=False),
        box((0.08, 0.008, 0.08), (0.035, 0.078, -0.05), collision=False),
        box((0.08, 0.008, 0.08), (0.035, -0.078, -0.05), collision=False),
    ),
    'knee_pitch': (
        cylinder('y', 0.065, 0.15, (0.0, 0.0, 0.0)),
        z_cylinder(0.055, -0.075, -0.195, x=-0.046),
    ),
    'ankle_yaw': (
        box((0.09, 0.13, 0.008), (0.0, 0.0, -0.009), collision=False),
        box((0.05, 0.008, 0.08), (0.0, 0.07, -0.05), collision=False),
        box((0.05, 0.008, 0.08), (0.0, -0.07, -0.05), collision=False),
    ),
    'ankle_pitch': (
        cylinder('y', 0.061, 0.13, (0.0, 0.0, 0.0), collision=False),
        cylinder('x', 0.061, 0.12, (0.0, 0.0, -0.154), collision=False),
        z_cylinder(0.06, 0.04, -0.184),
    ),
    'ankle_roll': (
        z_cylinder(0.05, -0.04, -0.118, material='actuator_red'),
        box(FOOT_SIZE, (0.0, 0.0, FOOT_Z), material='sole_black'),
    ),
}

TORSO_SHAPES = (box(TORSO_BOX, (0.0, 0.0, TORSO_BOX_Z), material='torso_grey'),) + tuple(
    cylinder('x', 0.057, 0.126, xyz) for xyz, _, _ in LIMBS.values())  # hip-roll actuators


def rpy_matrix(rpy):
    """Rotation matrix (rows) of URDF roll-pitch-yaw angles: Rz(yaw) Ry(pitch) Rx(roll)."""
    (cr, sr), (cp, sp), (cy, sy) = ((math.cos(a), math.sin(a)) for a in rpy)
    return (
        (cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr),
        (sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr),
        (-sp, cp * sr, cp * cr),
    )


def own_inertia(shape, mass):
    """Inertia tensor of a solid primitive about its centre, in the link frame."""
    if shape.kind == 'box':
        x, y, z = shape.size
        diag = (y * y + z * z, x * x + z * z, x * x + y * y)
        local = [[mass * d / 12 if i == j else 0.0 for j in range(3)] for i, d in enumerate(diag)]
    else:
        radius, length = shape.size
        side = mass * (3 * radius ** 2 + length ** 2) / 12
        local = [[side, 0.0, 0.0], [0.0, side, 0.0], [0.0, 0.0, mass * radius ** 2 / 2]]
    rot = rpy_matrix(shape.rpy)
    return [[sum(rot[i][k] * local[k][m] * rot[j][m] for k in range(3) for m in range(3))
             for j in range(3)] for i in range(3)]


def shapes_inertia(shapes, mass):
    """Inertia of ``mass`` spread by volume over ``shapes``, about the shapes' centroid."""
    volume = sum(s.volume() for s in shapes)
    masses = [mass * s.volume() / volume for s in shapes]
    centroid = [sum(m * s.xyz[i] for m, s in zip(masses, shapes)) / mass for i in range(3)]
    total = [[0.0] * 3 for _ in range(3)]
    for m, s in zip(masses, shapes):
        d = [s.xyz[i] - centroid[i] for i in range(3)]
        d2 = sum(c * c for c in d)
        own = own_inertia(s, m)
        for i in range(3):
            for j in range(3):
                total[i][j] += own[i][j] + m * ((d2 if i == j else 0.0) - d[i] * d[j])
    check_inertia(total)
    return [[round(v, 12) for v in row] for row in total]  # drop rounding noise (1e-20)


def check_inertia(inertia):
    """Refuse a tensor that is not positive definite or breaks the triangle inequality."""
    trace = sum(inertia[i][i] for i in range(3))
    # Second moments S = tr(I)/2 - I must be positive definite too (the triangle inequality).
    second = [[(trace / 2 if i == j else 0.0) - inertia[i][j] for j in range(3)] for i in range(3)]
    for matrix in (inertia, second):
        minors = (
            matrix[0][0],
            matrix[0][0] * matrix[1][1] - matrix[0][1] * matrix[1][0],
            sum(matrix[0][j] * (matrix[1][(j + 1) % 3] * matrix[2][(j + 2) % 3]
                                - matrix[1][(j + 2) % 3] * matrix[2][(j + 1) % 3])
                for j in range(3)),
        )
        if min(minors) <= 0.0:
            raise ValueError(f'physically invalid inertia {inertia}')


def num(value):
    """Format a number compactly and reproducibly (no '-0')."""
    text = f'{value:.12g}'
    return '0' if text in ('-0', '0') else text


def vec(values):
    """Format a vector as a URDF attribute."""
    return ' '.join(num(v) for v in values)


def origin(xyz, rpy=(0.0, 0.0, 0.0)):
    """Return a URDF <origin> element."""
    if any(rpy):
        return f'<origin xyz="{vec(xyz)}" rpy="{vec(rpy)}"/>'
    return f'<origin xyz="{vec(xyz)}"/>'


def geometry_xml(shape):
    """Return the <geometry> element of a shape."""
    if shape.kind == 'box':
        return f'<geometry><box size="{vec(shape.size)}"/></geometry>'
    radius, length = shape.size
    return f'<geometry><cylinder radius="{num(radius)}" length="{num(length)}"/></geometry>'


def link_xml(name, mass, com, shapes, inertia=None):
    """Return a <link>: inertial, visual (all shapes), collision (collision shapes)."""
    inertia = inertia if inertia is not None else shapes_inertia(shapes, mass)
    lines = [
        f'  <link name="{name}">',
        '    <inertial>',
        f'      {origin(com)}',
        f'      <mass value="{num(mass)}"/>',
        '      <inertia ixx="{}" ixy="{}" ixz="{}" iyy="{}" iyz="{}" izz="{}"/>'.format(
            *(num(inertia[i][j]) for i, j in ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)))),
        '    </inertial>',
    ]
    for shape in shapes:
        lines += [
            '    <visual>',
            f'      {origin(shape.xyz, shape.rpy)}',
            f'      {geometry_xml(shape)}',
            f'      <material name="{shape.material}"/>',
            '    </visual>',
        ]
    for shape in shapes:
        if shape.collision:
            lines += [
                '    <collision>',
                f'      {origin(shape.xyz, shape.rpy)}',
                f'      {geometry_xml(shape)}',
                '    </collision>',
            ]
    lines.append('  </link>')
    return lines


def joint_xml(name, parent, child, xyz, rpy=(0.0, 0.0, 0.0), axis=None, limits=None):
    """Return a revolute joint (axis, limits in degrees) or, without an axis, a fixed one."""
    kind = 'fixed' if axis is None else 'revolute'
    lines = [
        f'  <joint name="{name}" type="{kind}">',
        f'    <parent link="{parent}"/>',
        f'    <child link="{child}"/>',
        f'    {origin(xyz, rpy)}',
    ]
    if axis is not None:
        lower, upper = (math.radians(a) for a in limits)
        lines += [
            f'    <axis xyz="{vec(axis)}"/>',
            f'    <limit lower="{num(lower)}" upper="{num(upper)}" effort="{num(EFFORT_LIMIT)}" '
            f'velocity="{num(VELOCITY_LIMIT)}"/>',
        ]
    lines.append('  </joint>')
    return lines


def torso_inertia():
    """Solid-box inertia of the torso about its centre of mass (the hip-roll housings included)."""
    x, y, z = TORSO_BOX
    diag = (y * y + z * z, x * x + z * z, x * x + y * y)
    return [[TORSO_MASS * d / 12 if i == j else 0.0 for j in range(3)]
            for i, d in enumerate(diag)]


def limb_xml(prefix):
    """Links and joints of one limb, hip roll to sole."""
    mount_xyz, mount_rpy, roll_range = LIMBS[prefix]
    lines = []
    parent = 'torso'
    for name, axis, offset, limits in LIMB_JOINTS:
        link = f'{prefix}_{name}_link'
        if offset is None:
            xyz, rpy, limits = mount_xyz, mount_rpy, roll_range
        else:
            xyz, rpy = offset, (0.0, 0.0, 0.0)
        mass, com = LINK_MASS[name]
        lines += joint_xml(f'{prefix}_{name}', parent, link, xyz, rpy, axis, limits)
        lines += link_xml(link, mass, com, LIMB_SHAPES[name])
        parent = link
    lines += joint_xml(f'{prefix}_sole_joint', parent, f'{prefix}_sole', (0.0, 0.0, -SOLE_DEPTH))
    lines.append(f'  <link name="{prefix}_sole"/>')
    return lines


def urdf_text():
    """Return the whole URDF document."""
    lines = [
        '<?xml version="1.0"?>',
        '<!-- Generated by make_warec1.py: edit that script, not this file. Primitive-shape model',
        '     of WAREC-1 from the figures of the Choreonoid model WAREC1.body, (c) 2017 Takanishi',
        '     and Hashimoto labs, Waseda University, CC BY-NC-SA 4.0 (numbers only, no files',
        f'     copied). Effort {num(EFFORT_LIMIT)} N m and velocity {num(VELOCITY_LIMIT)} rad/s '
        'limits are placeholders. -->',
        '<robot name="warec1">',
    ]
    for name, rgba in MATERIALS.items():
        lines.append(f'  <material name="{name}"><color rgba="{vec(rgba)}"/></material>')
    lines += link_xml('torso', TORSO_MASS, TORSO_COM, TORSO_SHAPES, torso_inertia())
    for prefix in LIMBS:
        lines += limb_xml(prefix)
    lines.append('</robot>')
    return '\n'.join(lines) + '\n'


def main():
    """Write the URDF (default: ``warec1.urdf`` beside this script)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('output', nargs='?', type=Path,
                        default=Path(__file__).resolve().with_name('warec1.urdf'))
    args = parser.parse_args()
    args.output.write_text(urdf_text())
    total = TORSO_MASS + len(LIMBS) * sum(m for m, _ in LINK_MASS.values())
    print(f'wrote {args.output} ({total:.2f} kg)')


if __name__ == '__main__':
    main()
