"""The descriptions of a posture for users: pure data, no pinocchio.

:class:`Feasibility` is the result of the nonlinear feasibility check, :class:`FootLoad` one
foot's load, and :class:`Posture` the report of a posture (JSON, ROS messages), as
:class:`~mpm_ros.core.problem.PostureProblem` fills them in.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Feasibility:
    """The nonlinear check of a final posture (what ``feasible`` means)."""

    feasible: bool
    within_limits: bool
    foot_position_errors: tuple[float, float]
    foot_rotation_errors: tuple[float, float]
    com_margin: float
    min_distance: float
    closest_pair: str
    holdable: bool = True
    reason: str = ''


@dataclass(frozen=True)
class FootLoad:
    """One foot's share of the load in a posture (the cost's wrench distribution).

    Attributes:
        wrench: force (N) then moment (N·m) in the sole frame.
        normal_force: f_z, newtons.
        cop_margin: how far the centre of pressure lies inside the sole (m; negative
            outside; None when the foot would pull).
        friction_use: ‖f_t‖ / (μ f_z) (above 1: sliding; None when it pulls).

    """

    wrench: tuple[float, ...]
    normal_force: float
    cop_margin: float | None
    friction_use: float | None

    def to_json(self) -> dict[str, object]:
        """The JSON object of one foot."""
        return {'wrench': list(self.wrench), 'normal_force_n': self.normal_force,
                'cop_margin_m': self.cop_margin, 'friction_use': self.friction_use}


@dataclass(frozen=True)
class Posture:
    """A posture, as reported to users (JSON, ROS messages).

    Attributes:
        cost: f(q), (N·m)².
        joint_names, positions: the joint angles (rad).
        base_position, base_orientation_xyzw: the floating base in the world.
        torques: static torques of the actuated joints, N·m.
        min_distance: smallest signed distance over the checked pairs, m.
        com_margin: how far the COM projection is inside the support polygon, m.
        foot_errors: each foot's (position m, rotation rad) error from its target.
        feasible: the nonlinear check passed (limits, feet, COM, distances, holdable).
        holdable: a wrench distribution within the contact rows exists (contact mode).
        feet: each foot's load (empty in the gravity mode).
        max_torque: the largest |τ_i|, N·m, and ``max_torque_joint`` its joint.
        effort_ratio: max_i |τ_i| / effort_i over joints with an effort limit (URDF), and
            ``effort_ratio_joint`` that joint (the one over its limit, when one is).
        over_effort_limit: some |τ_i| exceeds its URDF effort limit.
        max_deviation: the largest |q_i − q_nom,i|, rad, and ``max_deviation_joint`` its joint.

    """

    cost: float
    joint_names: tuple[str, ...]
    positions: tuple[float, ...]
    base_position: tuple[float, float, float]
    base_orientation_xyzw: tuple[float, float, float, float]
    torques: tuple[float, ...]
    min_distance: float
    com_margin: float
    foot_errors: tuple[tuple[float, float], ...]
    feasible: bool
    holdable: bool = True
    feet: tuple[FootLoad, ...] = ()
    max_torque: float = 0.0
    max_torque_joint: str = ''
    effort_ratio: float | None = None
    effort_ratio_joint: str = ''
    over_effort_limit: bool = False
    max_deviation: float = 0.0
    max_deviation_joint: str = ''

    @property
    def foot_normal_forces(self) -> tuple[float, ...]:
        """Each foot's normal force, N."""
        return tuple(load.normal_force for load in self.feet)

    @property
    def cop_margins(self) -> tuple[float | None, ...]:
        """Each foot's centre-of-pressure margin, m."""
        return tuple(load.cop_margin for load in self.feet)

    @property
    def effort_warning(self) -> str:
        """'OVER THE EFFORT LIMIT of <joint> (<|τ| / limit>)', or '' within every limit."""
        if not self.over_effort_limit or self.effort_ratio is None:
            return ''
        return f'OVER THE EFFORT LIMIT of {self.effort_ratio_joint} ({self.effort_ratio:.0%})'

    def to_json(self) -> dict[str, object]:
        """The JSON object of the CLI output (``P`` in the README)."""
        return {
            'cost': self.cost, 'joint_names': list(self.joint_names),
            'positions': list(self.positions), 'base_position': list(self.base_position),
            'base_orientation_xyzw': list(self.base_orientation_xyzw),
            'torques': list(self.torques), 'min_distance': self.min_distance,
            'com_margin': self.com_margin,
            'foot_errors': [{'position_m': p, 'rotation_rad': r} for p, r in self.foot_errors],
            'feasible': self.feasible, 'holdable': self.holdable,
            'feet': [load.to_json() for load in self.feet],
            'foot_normal_forces_n': list(self.foot_normal_forces),
            'cop_margins_m': list(self.cop_margins),
            'max_torque_nm': self.max_torque, 'max_torque_joint': self.max_torque_joint,
            'effort_ratio': self.effort_ratio, 'effort_ratio_joint': self.effort_ratio_joint,
            'over_effort_limit': self.over_effort_limit,
            'max_deviation_rad': self.max_deviation,
            'max_deviation_joint': self.max_deviation_joint,
        }


__all__ = ['Feasibility', 'FootLoad', 'Posture']
