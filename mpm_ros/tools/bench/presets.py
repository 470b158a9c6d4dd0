"""What a sweep runs: the scenarios, the presets and the tasks they expand to.

Scenarios (paper section IV): S1 biped stance, both arms down, no obstacle; S2 the same plus a
bar (a 6 cm square box, 60 cm long, along y) in front of the left arm at elbow height. A preset
may add the closeness term (``ProblemSettings.nominal_weight``) to both. A task is one run: one
(scenario, strategy, local solver, budget, seed).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
import itertools

from mpm_ros.core.obstacles import Obstacle
from mpm_ros.core.problem import PostureSpec, ProblemSettings
from mpm_ros.core.robot import default_config_path
from mpm_ros.core.strategies import LOCAL_SOLVERS, PAPER_STRATEGIES, STRATEGIES
from mpm_ros.tools.bench.results import format_budget

SCENARIOS: tuple[str, ...] = ('S1', 'S2')
# In front of the hanging left arm (x = 0, y = 0.40, z 0.6..1.6) at elbow height, 5 cm clear
# of the nominal posture: arm postures that swing the left arm forward must go around it.
BAR = Obstacle('bar', 'box', (0.06, 0.6, 0.06), position=(0.15, 0.55, 1.0))


def scenario_spec(name: str, nominal_weight: float = 0.0) -> PostureSpec:
    """The posture problem of scenario ``name`` ('S1' or 'S2'), closeness weight (N·m)²/rad²."""
    config = str(default_config_path())
    settings = ProblemSettings(nominal_weight=nominal_weight)
    if name == 'S1':
        return PostureSpec(config, settings=settings)
    if name == 'S2':
        return PostureSpec(config, obstacles=(BAR,), settings=settings)
    raise ValueError(f'unknown scenario {name!r}; choose from {", ".join(SCENARIOS)}')


@dataclass(frozen=True)
class Preset:
    """A sweep: which tasks, and the speed experiment's size.

    Attributes:
        scenarios: scenario names (``SCENARIOS``).
        strategies: strategy names.
        budgets: (budget in seconds, seeds at that budget) pairs.
        fixed_budget: the budget whose rows the counts and diversity tables and bars use.
        speed_budget: seconds per speed repeat.
        speed_repeats: repeats per (strategy, workers) in the speed experiment.
        solvers: local solvers; every one but 'sqp' runs only ``reference_strategies``.
        reference_strategies: the strategies also solved by the reference solvers (auto is
            not: its starts follow its own solves, so they would not be the same starts).
        nominal_weight: the closeness term's weight, (N·m)² per rad² (0: the paper's problem).

    """

    scenarios: tuple[str, ...]
    strategies: tuple[str, ...]
    budgets: tuple[tuple[float, int], ...]
    fixed_budget: float
    speed_budget: float
    speed_repeats: int
    solvers: tuple[str, ...] = ('sqp',)
    reference_strategies: tuple[str, ...] = PAPER_STRATEGIES
    nominal_weight: float = 0.0


# The closeness weight of the 'closeness' preset: in its sweep on S1 the median run's farthest
# of the k = 8 suggestions lay within 0.8 rad (joint-space distance) of the nominal for nominal
# sampling, auto and (from 1 s) uniform sampling; at 1000 it reached 1.95 rad
# (docs/benchmarks.md).
CLOSENESS_WEIGHT = 1500.0
# Budgets: a certified local solve of WAREC-1 takes about 0.2–0.5 s on one core and the
# maximization 0.3–2 s, so 0.25 s barely fits one solve and 20 s holds 40–100.
PRESETS: dict[str, Preset] = {
    'quick': Preset(scenarios=SCENARIOS, strategies=STRATEGIES,
                    budgets=((0.5, 3), (2.0, 2)), fixed_budget=2.0,
                    speed_budget=3.0, speed_repeats=1, solvers=LOCAL_SOLVERS),
    'full': Preset(scenarios=SCENARIOS, strategies=STRATEGIES,
                   budgets=((0.25, 30), (0.5, 30), (1.0, 30), (2.0, 20), (4.0, 15), (8.0, 12),
                            (20.0, 6)),
                   fixed_budget=20.0, speed_budget=5.0, speed_repeats=3, solvers=LOCAL_SOLVERS),
    'closeness': Preset(scenarios=('S1',), strategies=STRATEGIES,
                        budgets=((0.25, 10), (0.5, 10), (1.0, 10), (2.0, 8), (4.0, 6),
                                 (8.0, 4), (20.0, 3)),
                        fixed_budget=20.0, speed_budget=5.0, speed_repeats=0,
                        nominal_weight=CLOSENESS_WEIGHT),
}


@dataclass(frozen=True)
class Task:
    """One run of the sweep (``nominal_weight``: of the closeness term, (N·m)² per rad²)."""

    scenario: str
    strategy: str
    budget_s: float
    seed: int
    solver: str = 'sqp'
    nominal_weight: float = 0.0

    @property
    def key(self) -> tuple[str, str, str, str, str]:
        """The resume key, as the CSV spells it (``TASK_FIELDS``)."""
        return (self.scenario, self.strategy, self.solver, format_budget(self.budget_s),
                str(self.seed))


def configurations(preset: Preset) -> list[tuple[str, str]]:
    """The (strategy, solver) pairs of a preset.

    Every strategy with the SQP, the reference strategies with every other solver too.
    """
    return [(strategy, solver) for strategy in preset.strategies for solver in preset.solvers
            if solver == 'sqp' or strategy in preset.reference_strategies]


def tasks_of(preset: Preset) -> list[Task]:
    """Every task of a preset, seed-major, so an interrupted sweep has every cell partly done."""
    tasks = []
    max_seeds = max(n for _, n in preset.budgets)
    for seed in range(max_seeds):
        for scenario, (strategy, solver), (budget, seeds) in itertools.product(
                preset.scenarios, configurations(preset), preset.budgets):
            if seed < seeds:
                tasks.append(Task(scenario, strategy, budget, seed, solver,
                                  preset.nominal_weight))
    return tasks


# Per-task cost beyond the budget (scheduling, the solve in flight at the deadline), measured.
TASK_OVERHEAD_S = 0.1


def estimate_s(tasks: Sequence[Task], n_workers: int) -> float:
    """Wall-clock estimate of a sweep on ``n_workers`` single-threaded workers."""
    return sum(t.budget_s + TASK_OVERHEAD_S for t in tasks) / max(1, n_workers)

