"""Anytime results: the minima found so far, republished while a request runs.

After every solve that finds a new minimum the search calls :meth:`AnytimePublisher.on_solve`,
which republishes ``~/postures`` and ``~/status`` (with the suggestions so far, for a page to
show before the end), throttled by :data:`REPUBLISH_INTERVAL_S`, and the ghost robots less
often (:data:`MARKER_REPUBLISH_INTERVAL_S`). A failure here is logged and reported in the
summary's warnings, never raised into the search.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
import time
from typing import Any

from mpm_ros.core.minima import Minimum
from mpm_ros.core.posture import Posture
from mpm_ros.core.problem import PostureProblem
from mpm_ros.core.search import RunResult
from mpm_ros.core.selection import Suggestion
from mpm_ros.core.strategies import LocalSolve
from mpm_ros.ros.conversions import suggestion_summaries
from mpm_ros.ros.outputs import Outputs, stamp_json

# Anytime republishing recomputes the whole message; at most this often keeps a long request
# with many minima from spending its budget on messages.
REPUBLISH_INTERVAL_S = 0.2
# The ghost robots cost about 6 ms per posture to build: republished less often.
MARKER_REPUBLISH_INTERVAL_S = 1.0


def outcome_line(postures: Sequence[Posture], result: RunResult) -> str:
    """A finished run in a line: what it found, how long, how many solves, why it stopped."""
    stats = result.stats
    found = f'{len(postures)} postures' if postures else 'no feasible posture'
    return (f'{found} in {stats.elapsed_s:.1f} s ({stats.local_solves} local solves, '
            f'stopped by {result.stop_reason})')


class AnytimePublisher:
    """Publishes the minima found so far while a request runs, and once at its end."""

    def __init__(self, outputs: Outputs, problem: PostureProblem, frame_id: str,
                 budget_s: float, status: Mapping[str, Any],
                 select: Callable[[Sequence[Minimum]], tuple[Suggestion, ...]],
                 nominal: Posture, scene: Mapping[str, Any],
                 log_error: Callable[[str], None], context_ok: Callable[[], bool]) -> None:
        """Start a request's anytime publication.

        Args:
            outputs: where the results go.
            problem: the request's problem (describes a minimum as a posture).
            frame_id: the frame of the published poses.
            budget_s: the run's time budget, for the time left in ``~/status``.
            status: the fields every ``~/status`` of the run carries (state, run, budget, …).
            select: the run's suggestion rule, applied to the minima so far.
            nominal: the request's nominal posture (the suggestions' changes are from it).
            scene: what a page draws around the anytime suggestions (``~/status.anytime``).
            log_error: logs a failure's sentence (the node's error log).
            context_ok: whether the node still runs (a failure of the anytime publication
                while it shuts down is not one to report).

        """
        self._outputs = outputs
        self._problem = problem
        self._select = select
        self._nominal = nominal
        self._scene = dict(scene)
        self._frame_id = frame_id
        self._start = time.monotonic()
        self._deadline = self._start + budget_s
        self._status = dict(status)
        self._log_error = log_error
        self._context_ok = context_ok
        # Minimum.solve_index is unique within a run, and a minimum's x never changes.
        self._postures: dict[int, Posture] = {}
        self._last_publish: float | None = None
        self._last_markers: float | None = None
        self.published = 0
        self.error: str | None = None

    def postures(self, minima: Sequence[Minimum]) -> list[Posture]:
        """Describe the minima as postures, computing each once."""
        out = []
        for minimum in minima:
            posture = self._postures.get(minimum.solve_index)
            if posture is None:
                posture = self._problem.posture(minimum.x)
                self._postures[minimum.solve_index] = posture
            out.append(posture)
        return out

    def _fail(self, text: str) -> None:
        """Keep and log the first failure's sentence."""
        if self.error is None:
            self.error = text
            self._log_error(text)

    def on_solve(self, solve: LocalSolve, minima: tuple[Minimum, ...], is_new: bool) -> None:
        """Search callback: republish on a new minimum (throttled); never raises."""
        if not is_new:
            return
        try:
            postures = self.postures(minima)
            now = time.monotonic()
            if self._last_publish is not None and \
                    now - self._last_publish < REPUBLISH_INTERVAL_S:
                return
            self._last_publish = now
            robot = self._problem.robot
            stamp = self._outputs.postures(postures, self._frame_id, robot)
            self.published += 1
            left = max(0.0, self._deadline - now)
            progress = (f'searching: {len(postures)} postures, best {postures[0].cost:.0f} '
                        f'(N·m)², {left:.1f} s left')
            # The suggestions so far, as entries of the ~/postures just published: a page can
            # show them while the run goes on (~/suggestions comes at the end).
            anytime = dict(self._scene, stamp=stamp_json(stamp), suggestions=suggestion_summaries(
                postures, self._select(minima), self._nominal, minima=minima))
            self._outputs.status(dict(
                self._status, postures=len(postures), best_cost=round(postures[0].cost, 3),
                elapsed_s=round(now - self._start, 3), left_s=round(left, 3),
                text=progress, anytime=anytime))
            if self._last_markers is None or \
                    now - self._last_markers >= MARKER_REPUBLISH_INTERVAL_S:
                self._last_markers = now
                self._outputs.markers(postures, self._frame_id, robot, progress)
        except Exception as exc:  # noqa: BLE001 - an exception here would end the search
            if self._context_ok():
                self._fail(f'anytime publication failed: {type(exc).__name__}: {exc}')

    def finish(self, minima: Sequence[Minimum], result: RunResult) -> list[Posture]:
        """Publish the final result; returns its postures."""
        postures = self.postures(minima)
        robot = self._problem.robot
        self._outputs.postures(postures, self._frame_id, robot)
        self.published += 1
        try:
            self._outputs.markers(postures, self._frame_id, robot, outcome_line(postures, result))
        except Exception as exc:  # noqa: BLE001 - the pictures must not cost the answer
            self._fail(f'marker publication failed: {type(exc).__name__}: {exc}')
        return postures
