"""Gallery pictures of a run: postures drawn from the robot's geometry, one labelled panel each.

:func:`render_result` puts the nominal posture and the local maximum (tinted reference panels)
before the minima, labelled ``#rank  cost (N·m)²``; :func:`configuration` rebuilds a full q
from joint values (e.g. ROS messages) for :func:`~mpm_ros.viz.grid.render_postures`. The view
is :mod:`mpm_ros.viz.camera`, the shapes :mod:`mpm_ros.viz.meshing`, a panel's scene
:mod:`mpm_ros.viz.scene`, the figure :mod:`mpm_ros.viz.grid`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
import math
from pathlib import Path

import numpy as np
import pinocchio as pin

from mpm_ros.core.posture import Posture
from mpm_ros.core.problem import PostureProblem
from mpm_ros.core.search import RunResult
from mpm_ros.core.types import BASE_NQ, BASE_ORIENTATION, BASE_POSITION, FloatArray
from mpm_ros.viz.grid import render_postures


def _format_cost(cost: float) -> str:
    if not math.isfinite(cost):
        return str(cost)
    if abs(cost) >= 100.0:
        return f'{cost:.0f}'
    if abs(cost) >= 1.0:
        return f'{cost:.1f}'
    return f'{cost:.3g}'


def cost_label(title: str, cost: float, nominal_cost: float | None = None,
               note: str = '') -> str:
    """A panel label: ``title  cost (N·m)²``, then ``note`` and the cost against the nominal's."""
    label = f'{title}  {_format_cost(cost)} (N·m)²'
    parts = [note] if note else []
    if nominal_cost is not None and nominal_cost > 0.0 and math.isfinite(cost):
        ratio = cost / nominal_cost
        parts.append(f'{ratio:.0%} of the nominal cost' if ratio < 2.0 else
                     f'{ratio:.1f}× the nominal cost')
    return '\n'.join([label, ', '.join(parts)]) if parts else label


def load_note(posture: Posture) -> str:
    """What holding a posture takes, two lines (three over an effort limit).

    The largest torque, its share of the effort limits and the feet's shares of the load; then
    the smallest centre-of-pressure margin inside a sole (mm), the largest friction use
    (‖f_t‖ / μ f_z) and the largest joint change from the nominal (rad); first, over a limit,
    which joint and by how much.
    """
    torque = f'max |τ| {posture.max_torque:.0f} N·m'
    if posture.effort_ratio is not None:
        torque += f' (≤ {posture.effort_ratio:.0%} of limits)'
    if posture.effort_warning:
        torque = f'{posture.effort_warning}\n{torque}'
    forces = posture.foot_normal_forces
    total = sum(forces)
    if len(forces) >= 2 and total > 0.0:
        torque += ', feet ' + '/'.join(f'{force / total:.0%}' for force in forces)
    holding = []
    margins = posture.cop_margins
    if margins and all(m is not None for m in margins):
        holding.append(f'CoP ≥ {1000 * min(m for m in margins if m is not None):.0f} mm in')
    uses = [f.friction_use for f in posture.feet]
    if uses and all(u is not None for u in uses):
        holding.append(f'friction ≤ {max(u for u in uses if u is not None):.0%}')
    holding.append(f'Δq ≤ {posture.max_deviation:.2f} rad')
    return torque + '\n' + ', '.join(holding)


def render_result(problem: PostureProblem, result: RunResult, path: str | Path,
                  max_postures: int = 12) -> Path:
    """Draw a run: the nominal, the local maximum (if any), then the cheapest minima.

    Args:
        problem: the run's problem (robot, obstacles, support polygon, cost).
        result: the run; its minima are sorted by cost.
        path: the PNG written.
        max_postures: minima drawn at most (the cheapest).

    Returns:
        ``path`` (see :func:`render_postures` for the size).

    """
    nominal_cost = problem.cost(result.nominal_x)
    panels: list[tuple[str, FloatArray]] = [
        (cost_label('nominal', nominal_cost, note='reference: the posture asked for'),
         result.nominal_x)]
    if result.local_maximum is not None:
        maximum = result.local_maximum.x
        panels.append((cost_label('local maximum', problem.cost(maximum), nominal_cost,
                                  note='reference'), maximum))
    references = len(panels)
    for rank, minimum in enumerate(result.minima[:max(0, max_postures)], start=1):
        label = cost_label(f'#{rank}', minimum.cost, nominal_cost)
        panels.append((label + '\n' + load_note(problem.posture(minimum.x)), minimum.x))
    return render_postures(problem, panels, path, reference_panels=references)


def configuration(problem: PostureProblem, joints: Mapping[str, float],
                  base_position: Sequence[float] | None = None,
                  base_orientation_xyzw: Sequence[float] | None = None) -> FloatArray:
    """A full configuration from joint values by name (others nominal) and a base pose.

    Without a base pose the base is placed so that the first foot sits where it does in the
    nominal posture (the feet do not move between suggestions), e.g. for a ``JointState``.

    Raises:
        ValueError: a joint name the robot does not have.

    """
    q = np.array(problem.nominal_q, dtype=float)
    index = problem.robot.joint_index
    for name, value in joints.items():
        if name not in index:
            raise ValueError(f'configuration: the robot has no joint {name!r}')
        q[BASE_NQ + index[name]] = float(value)
    if base_position is not None and base_orientation_xyzw is not None:
        q[BASE_POSITION] = base_position
        quaternion = np.asarray(base_orientation_xyzw, dtype=float)
        q[BASE_ORIENTATION] = quaternion / np.linalg.norm(quaternion)
        return q
    model = problem.robot.model
    data = model.createData()
    foot = problem.robot.foot_frame_ids[0]
    pin.framesForwardKinematics(model, data, problem.nominal_q)
    target = data.oMf[foot].copy()
    q[BASE_POSITION] = 0.0
    q[BASE_ORIENTATION] = [0.0, 0.0, 0.0, 1.0]
    pin.framesForwardKinematics(model, data, q)
    base = target * data.oMf[foot].inverse()
    q[BASE_POSITION] = base.translation
    q[BASE_ORIENTATION] = pin.Quaternion(base.rotation).coeffs()  # x, y, z, w
    return q

