"""The cost: f(q) = Σ_i τ_i(q)², the static torques of the actuated joints, (N·m)².

Modes:
    * ``contact`` (default): τ = S (g(q) − J_c(q)ᵀ λ*) where the feet wrenches λ* ∈ R¹² minimize
      Σ τ² subject to the floating-base equilibrium B (g − J_cᵀ λ) = 0. With w = [ν; 2τ] (ν the
      multipliers of the equilibrium), the envelope theorem gives the exact gradient
      ∇f = (∂r/∂q)ᵀ w, r(q, λ) = g(q) − J_c(q)ᵀ λ at fixed λ = λ* (pinocchio's static-torque
      derivatives).
    * ``gravity``: τ = S g(q), contacts ignored (TrajOpt's humanoid ``static_torque`` term).

The Gauss–Newton residual is τ itself: its Jacobian ∂τ/∂q (λ fixed) models the curvature.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np
import pinocchio as pin

from mpm_ros.core.kinematics import Kinematics
from mpm_ros.core.robot import FootSpec
from mpm_ros.core.terms import CostLinearization
from mpm_ros.core.types import BASE_NV, SPATIAL_DIM, FloatArray

CostMode = Literal['contact', 'gravity']
COST_MODES = ('contact', 'gravity')


def min_torque_wrenches(gravity: FloatArray,
                        foot_jacobians: Sequence[FloatArray]) -> tuple[FloatArray, FloatArray]:
    """Feet wrenches λ (LOCAL frames) minimizing Σ τ² under the base equilibrium, and ν.

    KKT of  min ‖g_a − J_aᵀ λ‖²  s.t.  J_bᵀ λ = g_b :
        [2 J_a J_aᵀ   −J_b] [λ]   [2 J_a g_a]
        [J_bᵀ          0  ] [ν] = [g_b      ]
    """
    jc = np.vstack(foot_jacobians)
    jb, ja = jc[:, :BASE_NV], jc[:, BASE_NV:]
    n_l = jc.shape[0]
    kkt = np.zeros((n_l + BASE_NV, n_l + BASE_NV))
    kkt[:n_l, :n_l] = 2.0 * ja @ ja.T
    kkt[:n_l, n_l:] = -jb
    kkt[n_l:, :n_l] = jb.T
    rhs = np.concatenate([2.0 * ja @ gravity[BASE_NV:], gravity[:BASE_NV]])
    try:
        sol = np.linalg.solve(kkt, rhs)
    except np.linalg.LinAlgError:
        sol = np.linalg.lstsq(kkt, rhs, rcond=None)[0]
    return sol[:n_l], sol[n_l:]


class StaticTorque:
    """The static-torque cost of a robot standing on its feet (module docstring)."""

    def __init__(self, model: pin.Model, foot_frames: Sequence[int], mode: CostMode) -> None:
        """The cost in ``mode`` with the feet at the frames ``foot_frames`` (frame ids)."""
        self.model = model
        self.mode = mode
        self.foot_frames = tuple(foot_frames)
        self._data = model.createData()
        self._foot_parent_joints = [model.frames[f].parentJoint for f in self.foot_frames]
        self._foot_in_joint = [model.frames[f].placement for f in self.foot_frames]

    def gravity(self, kin: Kinematics) -> FloatArray:
        """Generalized gravity g(q) (nv): base wrench, then joint torques, N and N·m."""
        return np.asarray(pin.computeGeneralizedGravity(self.model, self._data, kin.q))

    def _foot_jacobians(self, kin: Kinematics) -> list[FloatArray]:
        return [kin.frame_jacobians[f] for f in self.foot_frames]

    def wrenches(self, kin: Kinematics) -> FloatArray:
        """The torque-minimizing feet wrenches (force, moment per foot, LOCAL frames)."""
        return min_torque_wrenches(self.gravity(kin), self._foot_jacobians(kin))[0]

    def torques(self, kin: Kinematics) -> FloatArray:
        """Static actuated-joint torques τ (N·m) in this mode."""
        gravity = self.gravity(kin)
        if self.mode == 'gravity':
            return gravity[BASE_NV:]
        jacobians = self._foot_jacobians(kin)
        wrenches, _ = min_torque_wrenches(gravity, jacobians)
        return (gravity - np.vstack(jacobians).T @ wrenches)[BASE_NV:]

    def value(self, kin: Kinematics) -> float:
        """Σ τ², (N·m)²."""
        tau = self.torques(kin)
        return float(tau @ tau)

    def linearize(self, kin: Kinematics) -> CostLinearization:
        """Value, exact gradient (envelope theorem in contact mode) and ∂τ/∂q (λ fixed)."""
        model, data, q = self.model, self._data, kin.q
        gravity = self.gravity(kin)
        if self.mode == 'gravity':
            tau = gravity[BASE_NV:]
            dg = np.asarray(pin.computeGeneralizedGravityDerivatives(model, data, q))
            tau_jac = dg[BASE_NV:]
            return CostLinearization(float(tau @ tau), 2.0 * tau_jac.T @ tau, tau_jac)
        jacobians = self._foot_jacobians(kin)
        wrenches, multipliers = min_torque_wrenches(gravity, jacobians)
        residual = gravity - np.vstack(jacobians).T @ wrenches
        tau = residual[BASE_NV:]
        dr = np.asarray(pin.computeStaticTorqueDerivatives(model, data, q,
                                                           self._joint_forces(wrenches)))
        weights = np.concatenate([multipliers, 2.0 * tau])
        return CostLinearization(float(tau @ tau), dr.T @ weights, dr[BASE_NV:])

    def _joint_forces(self, wrenches: FloatArray) -> list[pin.Force]:
        """The feet wrenches as external forces on their parent joints (joint frames)."""
        fext = [pin.Force.Zero() for _ in range(self.model.njoints)]
        for k, (joint, placement) in enumerate(zip(self._foot_parent_joints,
                                                   self._foot_in_joint)):
            start = SPATIAL_DIM * k
            wrench = pin.Force(wrenches[start:start + 3], wrenches[start + 3:start + SPATIAL_DIM])
            fext[joint] = fext[joint] + placement.act(wrench)
        return fext

    def feet_loads(self, kin: Kinematics,
                   feet: Sequence[FootSpec]) -> tuple[tuple[float | None, ...],
                                                      tuple[float | None, ...]]:
        """Normal force (N) and centre-of-pressure margin (m) of each foot's wrench.

        The margin is how far the centre of pressure lies inside the sole rectangle (negative
        outside), None when the foot would pull on the ground.
        """
        wrenches = self.wrenches(kin)
        forces: list[float | None] = []
        margins: list[float | None] = []
        for k, foot in enumerate(feet):
            start = SPATIAL_DIM * k
            force, moment = wrenches[start:start + 3], wrenches[start + 3:start + SPATIAL_DIM]
            forces.append(float(force[2]))
            if force[2] <= 0.0:
                margins.append(None)
                continue
            # Sole frames have their origin on the sole surface, z up: p_cop = (−m_y, m_x)/f_z.
            cop_x, cop_y = -moment[1] / force[2], moment[0] / force[2]
            margins.append(float(min(cop_x - foot.sole_x[0], foot.sole_x[1] - cop_x,
                                     cop_y - foot.sole_y[0], foot.sole_y[1] - cop_y)))
        return tuple(forces), tuple(margins)
