"""The kinematics of one configuration q, computed from q alone, for the problem's terms.

A :class:`Kinematics` holds copies, not views into a pinocchio ``Data``: a term that reads it
gets the values of *its* q whatever ran in between, so no term relies on an earlier call having
updated shared data. :class:`KinematicsModel` computes them (it owns its scratch ``Data``).

What one :meth:`KinematicsModel.at` computes, in this order:

* the placements (world frame) and LOCAL 6 × nv Jacobians of the tracked frames (the feet);
  the Jacobians always, since the contact cost's *value* needs them (the feet wrenches);
* the placements of every geometry of the collision model (robot and obstacles);
* the centre of mass (world, metres);
* with ``derivatives``: the world-frame joint Jacobians (6 × nv, rows linear then angular,
  velocity of the point at the world origin, as pinocchio's ``Data.J``) and the COM Jacobian.

Without ``derivatives`` the COM comes from ``centerOfMass``, with them from
``jacobianCenterOfMass``: the two round differently in the last bits, and each is used where it
always was (values of a trial step, and linearizations), so that results stay bit for bit.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from mpm_ros.core.types import FloatArray

LOCAL = pin.ReferenceFrame.LOCAL


@dataclass(frozen=True)
class Kinematics:
    """Frames, Jacobians, COM and geometry placements of one configuration ``q``.

    Attributes:
        q: the configuration (nq), a copy.
        frame_placements: world placement of each tracked frame, by frame id.
        frame_jacobians: LOCAL Jacobian (6 × nv) of each tracked frame, by frame id.
        geometry_placements: world placement of each geometry of the collision model, by index
            (a pinocchio ``StdVec_SE3``, copied in one call; not to be modified).
        com: centre of mass, world frame, metres (3).
        joint_jacobians: world-frame joint Jacobians (6 × nv); None without derivatives.
        com_jacobian: ∂com/∂v (3 × nv); None without derivatives.

    """

    q: FloatArray
    frame_placements: Mapping[int, pin.SE3]
    frame_jacobians: Mapping[int, FloatArray]
    geometry_placements: Sequence[pin.SE3]
    com: FloatArray
    joint_jacobians: FloatArray | None = None
    com_jacobian: FloatArray | None = None

    @property
    def derivatives(self) -> bool:
        """The joint and COM Jacobians were computed."""
        return self.joint_jacobians is not None and self.com_jacobian is not None

    def world_jacobians(self) -> FloatArray:
        """The joint Jacobians; ValueError when built without derivatives."""
        if self.joint_jacobians is None:
            raise ValueError('these kinematics were computed without derivatives')
        return self.joint_jacobians

    def com_derivative(self) -> FloatArray:
        """The COM Jacobian; ValueError when built without derivatives."""
        if self.com_jacobian is None:
            raise ValueError('these kinematics were computed without derivatives')
        return self.com_jacobian


class KinematicsModel:
    """Computes :class:`Kinematics` of a robot model for given frames and a collision model."""

    def __init__(self, model: pin.Model, geom_model: pin.GeometryModel,
                 frames: Sequence[int]) -> None:
        """Track ``frames`` (frame ids) and every geometry of ``geom_model``."""
        self.model = model
        self.geom_model = geom_model
        self.frames = tuple(frames)
        self._data = model.createData()
        self._geom_data = pin.GeometryData(geom_model)

    def at(self, q: FloatArray, derivatives: bool = False) -> Kinematics:
        """The kinematics of ``q`` (module docstring); Jacobians of joints and COM if asked."""
        model, data = self.model, self._data
        q = np.array(q, dtype=float)
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        pin.updateGeometryPlacements(model, data, self.geom_model, self._geom_data)
        placements = {f: data.oMf[f].copy() for f in self.frames}
        jacobians = {f: np.asarray(pin.getFrameJacobian(model, data, f, LOCAL))
                     for f in self.frames}
        geometries = pin.StdVec_SE3(self._geom_data.oMg)
        if not derivatives:
            com = np.array(pin.centerOfMass(model, data, q, False), dtype=float)
            return Kinematics(q, placements, jacobians, geometries, com)
        joint_jacobians = np.array(data.J, dtype=float)
        com_jacobian = np.array(pin.jacobianCenterOfMass(model, data, q), dtype=float)
        com = np.array(data.com[0], dtype=float)
        return Kinematics(q, placements, jacobians, geometries, com, joint_jacobians,
                          com_jacobian)
