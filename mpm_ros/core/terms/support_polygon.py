"""The COM's ground projection stays inside the support polygon: A c_xy − (b − margin) <= 0.

The polygon is the convex hull of the soles' corners at the feet targets; its edges give the
outward unit normals A and offsets b (metres), one row per edge.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pinocchio as pin

from mpm_ros.core.kinematics import Kinematics
from mpm_ros.core.robot import FootSpec
from mpm_ros.core.types import FloatArray


def convex_hull_2d(points: FloatArray) -> FloatArray:
    """Counter-clockwise convex hull of 2D points (Andrew's monotone chain)."""
    pts = sorted({(float(x), float(y)) for x, y in points})

    def cross(o: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list[tuple[float, float]] = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    upper: list[tuple[float, float]] = []
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1])


def halfplanes(hull: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Outward unit normals A and offsets b with A p <= b inside a counter-clockwise hull."""
    edges = np.roll(hull, -1, axis=0) - hull
    normals = np.stack([edges[:, 1], -edges[:, 0]], axis=1)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return normals, np.einsum('ij,ij->i', normals, hull)


class SupportPolygon:
    """The support-polygon rows of the COM (module docstring)."""

    def __init__(self, hull: FloatArray, margin: float) -> None:
        """A counter-clockwise hull (k × 2, metres) and the margin kept inside it (m)."""
        self.hull = hull
        self.margin = margin
        self.normals, self.offsets = halfplanes(hull)

    @classmethod
    def under_feet(cls, targets: Sequence[pin.SE3], feet: Sequence[FootSpec],
                   margin: float) -> SupportPolygon:
        """The hull of the soles' corners with each foot at its target."""
        corners = [target.act(c)[:2] for target, foot in zip(targets, feet)
                   for c in foot.corners()]
        return cls(convex_hull_2d(np.array(corners)), margin)

    def kernel_config(self) -> dict[str, object]:
        """What the compiled kernel (:mod:`mpm_ros.core.native`) needs: edges and margin."""
        return {'com_normals': self.normals, 'com_offsets': self.offsets,
                'com_margin': self.margin}

    @property
    def dim(self) -> int:
        """One row per edge."""
        return len(self.offsets)

    def values(self, kin: Kinematics) -> FloatArray:
        """A c_xy − (b − margin), metres (<= 0 inside)."""
        return self.normals @ kin.com[:2] - (self.offsets - self.margin)

    def linearize(self, kin: Kinematics) -> tuple[FloatArray, FloatArray]:
        """The rows and A ∂c_xy/∂v."""
        return self.values(kin), self.normals @ kin.com_derivative()[:2]

    def com_margin(self, kin: Kinematics) -> float:
        """How far the COM projection lies inside the polygon (m; negative outside)."""
        return float(np.min(self.offsets - self.normals @ kin.com[:2]))
