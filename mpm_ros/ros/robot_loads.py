"""Robot loads while the node runs: checked first in a child process that a cancel can stop.

pinocchio holds the interpreter while it parses a URDF, and nothing interrupts a parse, so a
robot named while the node runs (``robot_config``, ``urdf_path``, ``robot_description``) is
loaded first in a child process (:func:`mpm_ros.core.isolation.call_in_child`), which
``~/cancel``, a shutdown or :data:`LOAD_TIMEOUT_S` kills; only a robot that loaded there is
loaded in the node. :class:`RobotLoads` keeps the loads in progress, so that a cancel stops
them and a request can say that a new robot is coming.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
import threading
from typing import Any

from mpm_ros.core.errors import CancelledError
from mpm_ros.core.isolation import call_in_child
from mpm_ros.core.options import from_parameters
from mpm_ros.core.problem import PostureSpec
from mpm_ros.core.robot import RobotModel, check_robot, checked_urdf, load_robot_config
from mpm_ros.ros.parameters import robot_changed

# A robot whose load takes longer (in the child process) is refused: the node loads an accepted
# robot itself afterwards, and pinocchio holds the interpreter while it does (real robots load
# in 0.03–0.2 s here; a URDF of 1000 links took 2.4 s, one of 3000 links 49 s).
LOAD_TIMEOUT_S = 5.0


class RobotLoads:
    """The robot loads of one node: each checked in a child, cancellable, stopped at close."""

    def __init__(self, log: Callable[[str], None]) -> None:
        """Start with no load in progress.

        Args:
            log: where a load's verdict goes (the node's info log).

        """
        self._log = log
        self._lock = threading.Lock()
        # Each load in progress: its cancel event and what it loads.
        self._loads: dict[threading.Event, str] = {}
        self._closed = False

    def load(self, values: Mapping[str, Any], urdf_xml: str | None = None,
             isolated: bool = True) -> RobotModel:
        """The robot of ``values`` (and ``urdf_xml``), loaded; with ``isolated``, checked first.

        The files' rules are checked at once here (:func:`~mpm_ros.core.robot.checked_urdf`:
        nothing that could block or grow is read; the meshes are checked, not loaded), then the
        load itself runs in a child process, which :meth:`cancel`, :meth:`close` or
        :data:`LOAD_TIMEOUT_S` kills; only a robot that loaded there is loaded here.

        Args:
            values: parameter values by name (``robot_config``, ``urdf_path``).
            urdf_xml: the URDF received on robot_description, or None (``urdf_path``).
            isolated: check in a child first (False: the operator's start-up parameters).

        Raises:
            MpmError: the robot cannot be used, or its load was stopped (the reason).

        """
        options = from_parameters(dict(values))
        spec = PostureSpec(config_path=options['robot_config'], urdf_path=options['urdf_path'],
                           urdf_xml=urdf_xml)
        if isolated:
            config = load_robot_config(spec.config_path, urdf_override=spec.urdf_path)
            checked_urdf(config, urdf_xml)
            self._check_in_child(spec, 'robot_description' if urdf_xml is not None else
                                 f'URDF {config.urdf_path} of robot config {spec.config_path}')
        robot = spec.robot()
        robot.nominal_configuration()  # the config's nominal names joints of this URDF
        return robot

    def after_change(self, before: Mapping[str, Any], after: Mapping[str, Any],
                     description: str | None, current: RobotModel | None) -> RobotModel | None:
        """The robot once the parameters go from ``before`` to ``after``.

        ``current`` unless they name another robot, which is then loaded (:meth:`load`).
        With ``use_robot_description`` the new robot config is checked, and the robot is
        loaded only once a robot_description (``description``) has come.

        Raises:
            MpmError: the robot the new parameters name cannot be used (the reason).

        """
        if not robot_changed(before, after):
            return current
        if not after['use_robot_description']:
            return self.load(after)
        load_robot_config(after['robot_config'])
        return self.load(after, description) if description is not None else current

    def _check_in_child(self, spec: PostureSpec, what: str) -> None:
        """Load the robot of ``spec`` in a child process (:meth:`load`), as a check."""
        cancel = threading.Event()
        with self._lock:
            if self._closed:
                raise CancelledError('the node is shutting down')
            self._loads[cancel] = what
        try:
            verdict = call_in_child(check_robot, (spec.config_path, spec.urdf_path,
                                                  spec.urdf_xml),
                                    f'loading the {what}', LOAD_TIMEOUT_S, cancel)
        finally:
            with self._lock:
                del self._loads[cancel]
        self._log(f'robot checked in a child process: {verdict}')

    def loading(self) -> str | None:
        """What robot is being loaded (checked in a child process), or None."""
        with self._lock:
            return '; '.join(self._loads.values()) or None

    def cancel(self) -> bool:
        """Stop the loads in progress (the robot in use stays); whether there were any."""
        with self._lock:
            loads = list(self._loads)
        for load in loads:
            load.set()
        return bool(loads)

    def close(self) -> None:
        """Stop the loads in progress and refuse any later one."""
        with self._lock:
            self._closed = True
        self.cancel()
