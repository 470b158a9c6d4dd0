"""The feet stay where the nominal posture put them: log6(T_f⁻¹ · oMf(q)) = 0 for each foot f.

Six rows per foot, in the foot's LOCAL frame: position error (m), then rotation error (rad).
The targets are the nominal feet laid flat on the ground (z = 0, roll = pitch = 0), keeping
their x, y and yaw (:func:`flat_targets`).
"""

from __future__ import annotations

from collections.abc import Sequence
import math

import numpy as np
import pinocchio as pin

from mpm_ros.core.kinematics import Kinematics
from mpm_ros.core.types import SPATIAL_DIM, FloatArray


def flat_targets(placements: Sequence[pin.SE3]) -> list[pin.SE3]:
    """Each placement moved onto z = 0 and turned flat, its x, y and yaw kept."""
    targets = []
    for placement in placements:
        x_axis = placement.rotation[:, 0]
        yaw = math.atan2(x_axis[1], x_axis[0])
        position = np.array([placement.translation[0], placement.translation[1], 0.0])
        targets.append(pin.SE3(pin.utils.rpyToMatrix(0.0, 0.0, yaw), position))
    return targets


class FeetPoses:
    """The 6D pose equalities of the feet (module docstring)."""

    def __init__(self, frames: Sequence[int], targets: Sequence[pin.SE3]) -> None:
        """Foot frames (frame ids) and their world targets, in the same order."""
        self.frames = tuple(frames)
        self.targets = tuple(targets)

    @property
    def dim(self) -> int:
        """Six rows per foot."""
        return SPATIAL_DIM * len(self.frames)

    def _local(self, kin: Kinematics) -> list[pin.SE3]:
        """T_f⁻¹ · oMf per foot."""
        return [target.actInv(kin.frame_placements[f])
                for f, target in zip(self.frames, self.targets)]

    def values(self, kin: Kinematics) -> FloatArray:
        """log6 of each foot's pose error, stacked (m, rad)."""
        return np.concatenate([np.asarray(pin.log6(m).vector) for m in self._local(kin)])

    def linearize(self, kin: Kinematics) -> tuple[FloatArray, FloatArray]:
        """The rows and their Jacobian Jlog6 · J_f (LOCAL)."""
        local = self._local(kin)
        values = np.concatenate([np.asarray(pin.log6(m).vector) for m in local])
        jacobian = np.vstack([pin.Jlog6(m) @ kin.frame_jacobians[f]
                              for m, f in zip(local, self.frames)])
        return values, jacobian

    def linearize_at(self, model: pin.Model, data: pin.Data) -> FloatArray:
        """The rows' Jacobian from ``data`` after ``computeJointJacobians`` (projection)."""
        pin.updateFramePlacements(model, data)
        return np.vstack([
            pin.Jlog6(target.actInv(data.oMf[f])) @ pin.getFrameJacobian(
                model, data, f, pin.ReferenceFrame.LOCAL)
            for f, target in zip(self.frames, self.targets)])

    def pose_errors(self, kin: Kinematics) -> tuple[list[float], list[float]]:
        """Each foot's distance to its target (m) and rotation angle from it (rad)."""
        positions, rotations = [], []
        for f, target in zip(self.frames, self.targets):
            placement = kin.frame_placements[f]
            positions.append(float(np.linalg.norm(placement.translation - target.translation)))
            rotations.append(float(np.linalg.norm(
                pin.log3(target.rotation.T @ placement.rotation))))
        return positions, rotations
