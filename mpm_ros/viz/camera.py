"""The view every gallery panel shares: an orthographic three-quarter camera and its light.

The robot is seen from its front right (:data:`VIEW_AZIMUTH_DEG`, :data:`VIEW_ELEVATION_DEG`),
lit from above the viewer's left shoulder (Lambert shading), with shadows cast by a higher sun
on the same side (:data:`SUN_ELEVATION_DEG`) so that they stay short, on the ground tile.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from mpm_ros.core.types import FloatArray

VIEW_AZIMUTH_DEG = -38.0
VIEW_ELEVATION_DEG = 18.0
SUN_ELEVATION_DEG = 68.0

_UP = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class Camera:
    """Orthographic three-quarter view: screen axes and the direction towards the viewer."""

    right: FloatArray
    up: FloatArray
    toward: FloatArray
    light: FloatArray
    sun: FloatArray

    @staticmethod
    def three_quarter() -> Camera:
        """The gallery's view (module docstring)."""
        azimuth = math.radians(VIEW_AZIMUTH_DEG)
        elevation = math.radians(VIEW_ELEVATION_DEG)
        toward = np.array([math.cos(elevation) * math.cos(azimuth),
                           math.cos(elevation) * math.sin(azimuth), math.sin(elevation)])
        right = np.cross(-toward, _UP)
        right /= np.linalg.norm(right)
        up = np.cross(right, -toward)
        light = toward + 1.4 * _UP - 0.6 * right
        light /= np.linalg.norm(light)
        # Shadows fall from a higher sun on the same side, so they stay short, on the tile.
        sun = np.array([light[0], light[1], 0.0]) / math.hypot(light[0], light[1])
        sun = sun * math.cos(math.radians(SUN_ELEVATION_DEG)) + \
            _UP * math.sin(math.radians(SUN_ELEVATION_DEG))
        return Camera(right, up, toward, light, sun)

    def project(self, points: FloatArray) -> FloatArray:
        """Screen coordinates (metres) of world points (..., 3) → (..., 2)."""
        return np.stack([points @ self.right, points @ self.up], axis=-1)
