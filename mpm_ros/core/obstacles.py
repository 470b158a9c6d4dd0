"""World-frame obstacles: boxes, spheres and cylinders."""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Literal

import coal
import numpy as np
import pinocchio as pin

from mpm_ros.core.errors import InvalidInputError, choices_message

Shape = Literal['box', 'sphere', 'cylinder']
SHAPE_SIZES: dict[str, tuple[str, ...]] = {
    'box': ('size_x', 'size_y', 'size_z'),
    'sphere': ('radius',),
    'cylinder': ('radius', 'length'),
}
MAX_DIMENSION_M = 100.0


@dataclass(frozen=True)
class Obstacle:
    """One obstacle in the world frame.

    Attributes:
        name: shown in errors ("obstacle 'bar' overlaps the nominal posture").
        shape: 'box' (full edge lengths x, y, z), 'sphere' (radius) or 'cylinder' (radius,
            length along its local z), all in metres.
        dimensions: as listed for the shape.
        position: centre in the world frame, metres.
        orientation_xyzw: unit quaternion, world frame.

    """

    name: str
    shape: Shape
    dimensions: tuple[float, ...]
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    orientation_xyzw: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)

    def __post_init__(self) -> None:
        """Refuse unknown shapes and non-finite or non-positive sizes, naming the obstacle."""
        if self.shape not in SHAPE_SIZES:
            raise InvalidInputError(choices_message('obstacle shape', self.shape, SHAPE_SIZES))
        expected = SHAPE_SIZES[self.shape]
        if len(self.dimensions) != len(expected):
            raise InvalidInputError(
                f'obstacle {self.name!r}: a {self.shape} takes {len(expected)} dimensions '
                f'({", ".join(expected)}), got {len(self.dimensions)}')
        for label, value in zip(expected, self.dimensions):
            if not (math.isfinite(value) and 0.0 < value <= MAX_DIMENSION_M):
                raise InvalidInputError(
                    f'obstacle {self.name!r}: {label} must be in (0, {MAX_DIMENSION_M}] m, '
                    f'got {value!r}')
        if len(self.position) != 3 or not all(math.isfinite(v) for v in self.position):
            raise InvalidInputError(f'obstacle {self.name!r}: position must be 3 finite numbers')
        quat = np.asarray(self.orientation_xyzw, dtype=float)
        if quat.shape != (4,) or not np.all(np.isfinite(quat)) or \
                abs(np.linalg.norm(quat) - 1.0) > 1e-3:
            raise InvalidInputError(
                f'obstacle {self.name!r}: orientation must be a unit quaternion (x, y, z, w)')

    def geometry(self) -> coal.CollisionGeometry:
        """The coal shape."""
        if self.shape == 'box':
            return coal.Box(*self.dimensions)
        if self.shape == 'sphere':
            return coal.Sphere(self.dimensions[0])
        return coal.Cylinder(self.dimensions[0], self.dimensions[1])

    def placement(self) -> pin.SE3:
        """World placement of the shape's centre."""
        x, y, z, w = self.orientation_xyzw
        rotation = pin.Quaternion(w, x, y, z).normalized().toRotationMatrix()
        return pin.SE3(rotation, np.asarray(self.position, dtype=float))


def parse_obstacle(text: str, name: str | None = None) -> Obstacle:
    """Parse the CLI form ``box:x,y,z,sx,sy,sz``, ``sphere:x,y,z,r``, ``cylinder:x,y,z,r,l``.

    Raises:
        InvalidInputError: unknown shape, wrong number of values, non-numbers.

    """
    shape, sep, values = text.partition(':')
    if not sep or shape not in SHAPE_SIZES:
        raise InvalidInputError(
            f'cannot parse obstacle {text!r}: expected SHAPE:x,y,z,DIMENSIONS with SHAPE one of '
            f'{", ".join(SHAPE_SIZES)}')
    try:
        numbers = [float(v) for v in values.split(',')]
    except ValueError as exc:
        raise InvalidInputError(f'cannot parse obstacle {text!r}: {exc}') from exc
    expected = 3 + len(SHAPE_SIZES[shape])
    if len(numbers) != expected:
        raise InvalidInputError(
            f'obstacle {text!r}: a {shape} takes {expected} numbers '
            f'(x, y, z, {", ".join(SHAPE_SIZES[shape])}), got {len(numbers)}')
    return Obstacle(name=name or text, shape=shape,  # type: ignore[arg-type]
                    dimensions=tuple(numbers[3:]),
                    position=(numbers[0], numbers[1], numbers[2]))
