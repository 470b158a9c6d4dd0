"""The feet stay where the nominal posture put them: log6(T_f⁻¹ · oMf(q)) = 0 for each foot f.

Six rows per foot, in the foot's LOCAL frame: position error (m), then rotation error (rad).
The targets are the nominal feet laid flat on the ground (z = 0, roll = pitch = 0), keeping
their x, y and yaw (:func:`flat_targets`). :class:`FeetProjection` moves a configuration onto
them (chord method near the feet, else Levenberg–Marquardt), joints within their bounds.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
import math

import numpy as np
import numpy.typing as npt
import pinocchio as pin

from mpm_ros.core.kinematics import Kinematics
from mpm_ros.core.types import BASE_NQ, BASE_NV, SPATIAL_DIM, FloatArray

PROJECTION_TOLERANCE = 1e-10  # ‖h‖∞ of a projection onto the feet (m, rad)
PROJECTION_ITERATIONS = 30
PROJECTION_STEP = 0.5  # rad: the longest step of the projection's damped Gauss–Newton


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

    def kernel_config(self) -> dict[str, object]:
        """What the compiled kernel (:mod:`mpm_ros.core.native`) needs: frames and targets."""
        return {'foot_frames': list(self.frames), 'foot_targets': list(self.targets)}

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


class FeetProjection:
    """Configurations moved onto the feet's targets (the rows of :class:`FeetPoses` = 0).

    What :meth:`mpm_ros.core.problem.PostureProblem.project` does for the SQP (its start and
    line-search trials), the strategies and the certificate: the base moves freely, the
    joints within their bounds.
    """

    def __init__(self, model: pin.Model, feet: FeetPoses,
                 bounds: Callable[[], tuple[FloatArray, FloatArray]],
                 integrate: Callable[[FloatArray, FloatArray], FloatArray]) -> None:
        """The robot model, the feet term, the joint bounds (read at each call) and x ⊕ dx.

        ``integrate`` keeps the joints within the same bounds.
        """
        self.model = model
        self.feet = feet
        self._bounds = bounds
        self._integrate = integrate
        self._scratch: pin.Data | None = None
        self._chord_jacobian: FloatArray | None = None
        self._chord_inverses: dict[bytes, FloatArray | None] = {}

    @property
    def _data(self) -> pin.Data:
        """Scratch data, made on first use (about 2 MB; the compiled kernel projects itself)."""
        if self._scratch is None:
            self._scratch = self.model.createData()
        return self._scratch

    def project(self, x: FloatArray,
                near: FloatArray | None = None) -> FloatArray | None:
        """X moved onto both feet's targets; None when they cannot be reached.

        Near the feet (the trials of a line search) a chord method: ``near``, the feet rows'
        Jacobian at a nearby point (a linearization's), serves every iteration, one
        factorization for all, while it converges fast. Otherwise Levenberg–Marquardt: damped
        min-norm steps of at most ``PROJECTION_STEP`` rad, a joint at a bound held only when
        the step pushes it out, each step kept only if it reduces the error (else more damping).
        """
        q = np.array(x, dtype=float)
        error = self._feet_error(q)
        worst = float(np.abs(error).max())
        if near is not None and math.isfinite(worst):
            # The trials of one line search share ``near``: so do their factorizations.
            if self._chord_jacobian is not near:
                self._chord_jacobian, self._chord_inverses = near, {}
            chord = self._feet_step(near, q, 0.0, self._chord_inverses)
            for _ in range(PROJECTION_ITERATIONS):
                if worst <= PROJECTION_TOLERANCE or chord is None:
                    break
                moved = self._integrate(q, chord(error))
                moved_error = self._feet_error(moved)
                moved_worst = float(np.abs(moved_error).max())
                if not moved_worst <= 0.5 * worst:
                    break
                q, error, worst = moved, moved_error, moved_worst
        damping = 1e-9
        for _ in range(PROJECTION_ITERATIONS):
            if not math.isfinite(worst):
                return None
            if worst <= PROJECTION_TOLERANCE:
                return q
            pin.computeJointJacobians(self.model, self._data, q)
            jacobian = self.feet.linearize_at(self.model, self._data)
            while damping < 1e3:
                step = self._feet_step(jacobian, q, damping)
                if step is None:
                    return None
                move = step(error)
                longest = float(np.abs(move).max())
                if longest > PROJECTION_STEP:
                    move *= PROJECTION_STEP / longest
                moved = self._integrate(q, move)
                moved_error = self._feet_error(moved)
                moved_worst = float(np.abs(moved_error).max())
                if moved_worst < worst:
                    q, error, worst = moved, moved_error, moved_worst
                    damping = max(1e-9, 0.1 * damping)
                    break
                damping *= 10.0
            else:
                return None
        return q if worst <= PROJECTION_TOLERANCE else None

    def _feet_error(self, q: FloatArray) -> FloatArray:
        """The feet rows h(q): both feet's log6 errors (forward kinematics of the feet only)."""
        model, data = self.model, self._data
        pin.forwardKinematics(model, data, q)
        return np.concatenate([
            np.asarray(pin.log6(target.actInv(pin.updateFramePlacement(model, data, frame)))
                       .vector) for frame, target in zip(self.feet.frames, self.feet.targets)])

    def _feet_step(self, jacobian: FloatArray, q: FloatArray, damping: float,
                   inverses: dict[bytes, FloatArray | None] | None = None,
                   ) -> Callable[[FloatArray], FloatArray] | None:
        """The map h ↦ −Jᵀ(JJᵀ + δI)⁻¹h (δ = ``damping``), None when JJᵀ + δI is singular.

        A joint at a bound is held when the step would push it beyond (the step is then
        formed again without it). ``inverses`` keeps the damped pseudo-inverses of this
        Jacobian by the set of free coordinates, for reuse.
        """
        joints = q[BASE_NQ:]
        lower, upper = self._bounds()
        base = np.zeros(BASE_NV, dtype=bool)
        at_lower = np.concatenate([base, joints <= lower])
        at_upper = np.concatenate([base, joints >= upper])
        known = {} if inverses is None else inverses

        def inverse(free: npt.NDArray[np.bool_]) -> FloatArray | None:
            key = free.tobytes()
            if key not in known:
                rows = jacobian[:, free]
                try:
                    known[key] = np.asarray(rows.T @ np.linalg.inv(
                        rows @ rows.T + damping * np.eye(rows.shape[0])))
                except np.linalg.LinAlgError:
                    known[key] = None
            return known[key]

        full = inverse(np.ones(self.model.nv, dtype=bool))
        if full is None:
            return None
        full_inverse: FloatArray = full

        def step(error: FloatArray) -> FloatArray:
            move = -full_inverse @ error
            pushed = (at_lower & (move < 0.0)) | (at_upper & (move > 0.0))
            if not pushed.any():
                return np.asarray(move)
            free = ~pushed
            reduced = inverse(free)
            held = np.zeros(self.model.nv)
            if reduced is not None:
                held[free] = -reduced @ error
            return held
        return step
