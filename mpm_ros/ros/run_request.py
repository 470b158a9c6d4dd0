"""One request's run: the node's inputs → spec → search → suggestions → what is published.

The node snapshots its inputs and parameters (:class:`RequestInputs`) and hands them to
:func:`run_request`, which builds the request's problem (:func:`~mpm_ros.ros.conversions.
request_spec`), runs the search with anytime publication (:mod:`mpm_ros.ros.anytime`), selects
the suggestions (:func:`selection`), publishes the results (:class:`~mpm_ros.ros.outputs.
Outputs`) and returns the service's answer. ``~/status`` follows the run: ``running`` with the
progress, then ``idle`` with the outcome.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
import dataclasses
import threading
from typing import Any

import numpy as np

from mpm_ros.core.errors import MpmError
from mpm_ros.core.obstacles import Obstacle
from mpm_ros.core.options import from_parameters, run_config
from mpm_ros.core.posture import Posture
from mpm_ros.core.problem import PostureProblem, PostureSpec
from mpm_ros.core.robot import RobotModel
from mpm_ros.core.search import RunConfig, RunResult, Search
from mpm_ros.core.selection import Neighbourhood, SelectionRule, Suggestion, select_minima
from mpm_ros.ros.anytime import AnytimePublisher, outcome_line
from mpm_ros.ros.conversions import (
    ObstacleKey,
    obstacle_to_json,
    request_spec,
    run_summary,
    suggestion_summaries,
)
from mpm_ros.ros.outputs import Outputs, stamp_json

# The summary's warnings (the search's and the anytime publication's) are capped at this many.
WARNINGS_KEPT = 20


@dataclasses.dataclass(frozen=True)
class RequestInputs:
    """What a request runs on: the node's inputs and parameters when it was called."""

    run: int  # the request's number, from 1
    values: Mapping[str, Any]  # parameter values by name
    nominal: Mapping[str, float]  # joint values received on nominal_joint_states
    obstacles: Mapping[ObstacleKey, Obstacle]
    explore_from: Mapping[str, float]  # the sampling's centre (empty: the nominal)
    robot_description: str | None  # the URDF received on robot_description
    robot: RobotModel
    input_warnings: tuple[str, ...]  # the inputs' warnings since the last request
    received: Mapping[str, int]  # messages delivered per input topic


def selection(values: Mapping[str, Any], nominal: Posture, problem: PostureProblem,
              config: RunConfig) -> tuple[SelectionRule, Neighbourhood | None]:
    """The suggestions' rule, and the chosen posture of a run looking for its neighbours.

    A run around the nominal suggests postures cheaper than the nominal by a factor; a local
    run (``explore_mode`` 'local') suggests the neighbours of its centre within the problem's
    cost resolution.
    """
    k, factor = int(values['suggestions']), float(values['suggestion_cost_factor'])
    if not config.local:
        return SelectionRule.for_nominal(nominal.cost, k=k, cost_factor=factor), None
    centre = problem.with_joints(dict(config.explore_from))
    return (SelectionRule.for_neighbours(problem.cost_resolution, k=k, cost_factor=factor),
            Neighbourhood(problem.coordinates(centre), problem.cost(centre)))


def scene_of(problem: PostureProblem, spec: PostureSpec, nominal: Posture) -> dict[str, Any]:
    """What a display draws around the postures: nominal, soles, support polygon, obstacles."""
    return {'joint_names': list(problem.joint_names), 'nominal': nominal.to_json(),
            'soles': [{'frame': f.frame, 'sole_x': list(f.sole_x), 'sole_y': list(f.sole_y)}
                      for f in problem.robot.config.feet],
            'support_polygon': np.asarray(problem.support_hull).round(5).tolist(),
            'obstacle_shapes': [obstacle_to_json(o) for o in spec.obstacles]}


def suggestion_rule_json(rule: SelectionRule, result: RunResult,
                         postures: Sequence[Posture]) -> dict[str, Any]:
    """The summary's ``suggestion_rule``: k, the cost factor and floor, the limit they gave."""
    chosen = result.neighbourhood
    reference = chosen.cost if chosen is not None else postures[0].cost if postures else None
    return {
        'k': rule.k, 'cost_factor': rule.cost_factor, 'cost_floor': round(rule.cost_floor, 3),
        'cost_limit': round(rule.cost_limit(reference), 3) if reference is not None else None,
        'neighbours_of_cost': round(chosen.cost, 3) if chosen is not None else None}


def run_request(inputs: RequestInputs, search: Search, outputs: Outputs,
                cancel: threading.Event, log_error: Callable[[str], None],
                context_ok: Callable[[], bool]) -> tuple[bool, dict[str, Any]]:
    """Run one request and publish its results; whether it found postures, and its summary.

    Args:
        inputs: the node's inputs and parameters when the request came.
        search: the engine.
        outputs: where the results go.
        cancel: set to end the run early (it returns what it has found).
        log_error: the node's error log (a failed anytime publication).
        context_ok: whether the node still runs.

    Raises:
        ConfigError: a parameter the core refuses (checked when set, so not expected).

    """
    values, robot, run = inputs.values, inputs.robot, inputs.run
    explore = dict(inputs.explore_from)
    input_warnings = list(inputs.input_warnings)
    frame_id = values['world_frame']
    options = from_parameters(dict(values))
    spec, names = request_spec(options, inputs.nominal, inputs.obstacles,
                               inputs.robot_description, robot.joint_names)
    config = dataclasses.replace(run_config(options), explore_from=tuple(explore.items()))
    status: dict[str, Any] = {'state': 'running', 'run': run, 'budget_s': config.budget_s,
                              'strategy': 'local' if config.local else config.strategy,
                              'explore_from': bool(explore)}
    outputs.status(dict(status, postures=0, best_cost=None, elapsed_s=0.0,
                        left_s=config.budget_s, text=f'searching ({config.budget_s:g} s budget)'))
    scene: dict[str, Any] = {'run': run, 'frame_id': frame_id, 'robot': robot.config.name}
    try:
        problem, _ = search.problem(spec, config.local_solver, config.sqp)
        nominal_posture = problem.posture(problem.nominal_x)
        outputs.nominal(nominal_posture, frame_id)
        outputs.robot_description(robot, inputs.robot_description if values[
            'use_robot_description'] else None)
        rule, around = selection(values, nominal_posture, problem, config)
        anytime = AnytimePublisher(
            outputs, problem, frame_id, config.budget_s, status,
            lambda minima: select_minima(minima, rule, around), nominal_posture,
            dict(scene_of(problem, spec, nominal_posture), frame_id=frame_id,
                 explore_from=explore or None, nominal_weight=spec.settings.nominal_weight,
                 suggestion_rule={'k': rule.k}),
            log_error, context_ok)
        result = search.run(spec, config, on_solve=anytime.on_solve, cancel=cancel)
    except MpmError as exc:
        # Suggestions made before this input may collide with it: withdraw them.
        stamp = outputs.withdraw(frame_id, robot)
        document: dict[str, Any] = {
            'error': f'unusable input: {exc}', 'run': run, 'obstacles': names,
            'explore_from': explore or None, 'input_warnings': input_warnings}
        outputs.summary(document, dict(scene, stamp=stamp_json(stamp)))
        outputs.status({'state': 'idle', 'run': run, 'text': document['error']})
        return False, document
    postures = anytime.finish(result.minima, result)
    maximum = result.local_maximum
    if maximum is not None and np.all(np.isfinite(maximum.x)):
        outputs.local_maximum(problem.posture(maximum.x), frame_id)
    suggestions = select_minima(result.minima, rule, result.neighbourhood)
    stamp = outputs.suggestions(postures, suggestions, frame_id, robot)
    document = _summary(inputs, result, postures, suggestions, nominal_posture, names, spec,
                        input_warnings, config, explore)
    document['suggestion_rule'] = suggestion_rule_json(rule, result, postures)
    if anytime.error is not None:
        document['warnings'].append(anytime.error)
    document['warnings'] = document['warnings'][:WARNINGS_KEPT]
    stats = result.stats
    if not postures:
        document = {'error': f'no feasible posture found in {stats.elapsed_s:.2f} s '
                    f'({stats.local_solves} local solves, stopped by '
                    f'{result.stop_reason})', **document}
    outputs.summary(document, dict(
        scene, stamp=stamp_json(stamp), **scene_of(problem, spec, nominal_posture),
        suggestions=suggestion_summaries(postures, suggestions, nominal_posture,
                                         detailed=True, minima=result.minima)))
    outputs.status({'state': 'idle', 'run': run, 'postures': len(postures),
                    'suggestions': len(suggestions),
                    'text': f'{outcome_line(postures, result)}; {len(suggestions)} suggestions'})
    return bool(postures), document


def _summary(inputs: RequestInputs, result: RunResult, postures: Sequence[Posture],
             suggestions: Sequence[Suggestion], nominal: Posture, names: Sequence[str],
             spec: PostureSpec, input_warnings: Sequence[str], config: RunConfig,
             explore: Mapping[str, float]) -> dict[str, Any]:
    """The service's answer for a run that ended (before the rule and the warnings' cap)."""
    document = run_summary(result, postures, nominal, names, len(spec.nominal_joints),
                           input_warnings, config.budget_s)
    document['run'] = inputs.run
    document['inputs_received'] = dict(inputs.received)
    document['explore_from'] = dict(result.explore_from) or None
    document['suggestions'] = suggestion_summaries(postures, suggestions, nominal,
                                                   minima=result.minima)
    document['explore_mode'] = config.explore_mode if explore else None
    document['nominal_weight'] = spec.settings.nominal_weight
    return document
