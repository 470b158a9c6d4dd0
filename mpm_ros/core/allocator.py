"""``auto``'s allocation of starts among the paper's three strategies (its *arms*).

``auto`` (beyond the paper) is not a start rule of its own: its run loop
(:mod:`mpm_ros.core.search`) asks an :class:`Allocator` which of the three strategies
(:mod:`mpm_ros.core.strategies`) draws each next start, from what the run's solves have shown so
far; start i is then that arm's start i. The rule is in :class:`Allocator`'s docstring: the
first start is Max-σ-Min's if the horizon holds its maximization, then Thompson sampling on
each arm's value, the expected improvement of the run's best transformed cost, with work
counted in SQP iterations.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
import statistics

import numpy as np

from mpm_ros.core.strategies import MaxSigmaMin

# auto's arms, in the order of its reports. Max-σ-Min is also its first start: the maximization
# is a fixed cost whose worth grows with the starts left after it (paid at all, the sooner the
# better), and it is capped, as in Max-σ-Min itself, at a share of the time left.
ARMS: tuple[str, ...] = ('mpm', 'nominal', 'uniform')
# Pseudo-observations that pull an arm's estimates towards the pooled ones (all arms).
PRIOR_WEIGHT = 1.0
# The maximization's work before it ran, in mean local solves (measured in the sweep on
# WAREC-1: the maximization took a median 0.17 s in S1 and 0.31 s in S2, a local solve
# 0.16-0.23 s).
MAXIMIZATION_PRIOR_SOLVES = 1.5
# Max-σ-Min is tried first only if the horizon holds its maximization and this many solves
# (one certifies: Max-σ-Min's minima were the cheapest of the three from the first one on).
MIN_SOLVES_AFTER_MAXIMIZATION = 1.0
# Seconds per local solve assumed before the run's first solve has set the pace (the run
# loop's horizon; measured on WAREC-1: 0.10 s on an idle core, 0.16-0.23 s in the sweep).
# With it a 0.25-s run starts with a sampling arm, whose first minimum comes in 0.13-0.25 s,
# rather than a maximization that would leave no time to certify anything.
PRIOR_SOLVE_S = 0.15
# Spread of transformed costs assumed while fewer than two certified minima are known (1: a
# factor e in cost), and the floor of any arm's spread.
PRIOR_SPREAD = 1.0
MIN_SPREAD = 0.05
# Worth of one expected new distinct minimum, in transformed-cost units: a tie-break (an
# improvement of the best cost by 0.01 % is worth as much; a horizon of 100 starts makes it
# at most 0.01, below the expected improvement of any arm that can still improve the best).
DISTINCT_VALUE = 1e-4
# The horizon never counts more solves than this (an unbounded budget stays finite).
MAX_HORIZON_SOLVES = 1e4
_GRID = 257  # points of the expected-improvement quadrature


@dataclass
class ArmRecord:
    """What one arm of ``auto`` has shown so far in a run.

    Attributes:
        name: the strategy ('nominal', 'uniform' or 'mpm').
        started: starts handed out (in flight included).
        pulls: starts finished (solved, failed or dropped).
        certified: those that ended at a certified minimum.
        new_minima: those certified minima that were new distinct ones.
        work: SQP iterations of its finished solves.
        values: transformed costs (:meth:`Allocator.transformed`) of its certified minima.

    """

    name: str
    started: int = 0
    pulls: int = 0
    certified: int = 0
    new_minima: int = 0
    work: float = 0.0
    values: list[float] = field(default_factory=list)


class Allocator:
    """The rule of ``auto``: which strategy (arm) draws the next start of a run.

    Work is counted in SQP iterations (on WAREC-1 one costs 5–7 ms whichever arm, within
    ±20 %), not seconds, so that a one-worker run with a solve limit decides the same way every
    time. The run loop passes the *horizon*: the work the run can still do (every process, the
    budget's seconds at the pace measured so far in the run, capped by the solves left).

    1. **The first start is Max-σ-Min's** (its maximization runs then, at most
       ``RunConfig.maximization_share`` of the time left), if the horizon holds the
       maximization (estimated at :data:`MAXIMIZATION_PRIOR_SOLVES` mean solves until it ran)
       plus :data:`MIN_SOLVES_AFTER_MAXIMIZATION` solves (before the first solve, the run
       loop counts the horizon at :data:`PRIOR_SOLVE_S` per solve). No other arm is forced:
       an arm not tried yet has the pooled estimates of the arms that were, and the draws
       below try it when it could pay.
    2. **Then, Thompson sampling on each arm's value.** Each arm a has, from its own finished
       starts, shrunk towards the pooled figures of all arms by :data:`PRIOR_WEIGHT`
       pseudo-observations (the mean of every arm's transformed costs; the spread *within*
       arms, each cost about its own arm's mean, so that the gap between two arms does not
       widen the tails of both): the chance p_a that a start ends at a certified minimum (a draw
       from Beta(certified + 1, failed + 1)), the mean work w_a of a start, and a normal model
       N(μ_a, s_a²) of the transformed cost y = asinh(f / ε_f) of its certified minima (≈ log f
       for costs far above the cost resolution ε_f: improvements count as ratios), μ_a drawn
       from N(mean, s_a² / (n_a + PRIOR_WEIGHT)) — the draws keep an arm with few or unlucky
       starts in play. With the horizon H, the arm could still make m_a = (H − overhead_a) /
       w_a starts, where overhead_a is the maximization's estimate while Max-σ-Min has not yet
       maximized (0 once it has: that work is spent). Its value is the expected improvement of
       the run's best transformed cost y_b if all those starts were its own,

           ∫_{−∞}^{y_b} 1 − (1 − p_a Φ((t − μ_a) / s_a))^{m_a} dt,

       plus :data:`DISTINCT_VALUE` per expected new distinct minimum (m_a p_a times the share
       of its certified minima that were new). Before any certified minimum the value is the
       chance of one, 1 − (1 − p_a)^{m_a}. The next start goes to the arm of largest value
       (ties: the cheaper start).

    Value grows with a good cost distribution and with the horizon: a long budget can afford
    the maximization and favours the arm with the best lower tail; a short one the arm that
    certifies soonest. The draws come from the generator the caller passes (the run loop
    seeds it with the run's seed and the start's index), so the choice depends only on the
    seed, the solves' outcomes and iteration counts, and the horizon: it is reproducible
    whenever the horizon is (one worker, a solve limit that ends the run before the budget).
    """

    def __init__(self, cost_resolution: float, arms: tuple[str, ...] = ARMS) -> None:
        """Start with no observation; ``cost_resolution`` is the problem's ε_f."""
        self.scale = max(float(cost_resolution), 1e-12)
        self.arms: dict[str, ArmRecord] = {name: ArmRecord(name) for name in arms}
        self.best = math.inf
        self.maximized = False

    def transformed(self, cost: float) -> float:
        """Y = asinh(f / ε_f): ≈ log(2 f / ε_f) for f ≫ ε_f, linear near 0, any sign."""
        return math.asinh(cost / self.scale)

    def choose(self, horizon: float, rng: np.random.Generator | None = None) -> str:
        """The arm of the next start (class docstring); ``horizon`` in SQP iterations.

        ``rng`` gives the Thompson draws; None uses the estimates themselves (no draw).
        """
        first = self.arms.get(MaxSigmaMin.name)
        if first is not None and first.started == 0 and horizon >= self.mean_work() * (
                MAXIMIZATION_PRIOR_SOLVES + MIN_SOLVES_AFTER_MAXIMIZATION):
            return first.name
        prior = self._prior() if math.isfinite(self.best) else None
        values = {name: self.value(name, horizon, rng, prior) for name in self.arms}
        return max(self.arms, key=lambda name: (values[name], -self._mean_work(name)))

    def value(self, name: str, horizon: float, rng: np.random.Generator | None = None,
              prior: tuple[float, float] | None = None) -> float:
        """The value of arm ``name`` with ``horizon`` SQP iterations left (class docstring).

        With ``rng``, p_a and μ_a are drawn (Thompson sampling); without, their estimates.
        ``prior``: :meth:`_prior` when the caller has it (it is the same for every arm).
        """
        record = self.arms[name]
        pooled_work = self.mean_work()
        work = self._mean_work(name)
        overhead = MAXIMIZATION_PRIOR_SOLVES * pooled_work \
            if name == MaxSigmaMin.name and not self.maximized else 0.0
        starts = min(max(0.0, (horizon - overhead) / work), MAX_HORIZON_SOLVES)
        failed = record.pulls - record.certified
        chance = (record.certified + 1.0) / (record.pulls + 2.0) if rng is None else \
            float(rng.beta(record.certified + 1.0, failed + 1.0))
        if not math.isfinite(self.best):
            return 1.0 - (1.0 - chance) ** starts
        mean0, spread0 = prior if prior is not None else self._prior()
        count = len(record.values)
        mean = (sum(record.values) + PRIOR_WEIGHT * mean0) / (count + PRIOR_WEIGHT)
        variance = (sum((v - mean) ** 2 for v in record.values) + PRIOR_WEIGHT * spread0 ** 2) \
            / (count + PRIOR_WEIGHT)
        spread = max(math.sqrt(variance), MIN_SPREAD)
        if rng is not None:
            mean += spread / math.sqrt(count + PRIOR_WEIGHT) * float(rng.standard_normal())
        improvement = _expected_improvement(self.best, mean, spread, chance, starts)
        new_share = (record.new_minima + 1.0) / (record.certified + 2.0)
        return improvement + DISTINCT_VALUE * starts * chance * new_share

    def _prior(self) -> tuple[float, float]:
        """The pooled mean of every arm's transformed costs and the spread within arms.

        The spread is of each value about its own arm's mean: the gaps between arms are what
        the means model, and counting them in every arm's spread would make a weak arm's lower
        tail look like a strong one's. Needs one certified minimum.
        """
        mean0 = statistics.fmean([v for r in self.arms.values() for v in r.values])
        deviations: list[float] = []
        for record in self.arms.values():
            if len(record.values) >= 2:
                own = statistics.fmean(record.values)
                deviations.extend(v - own for v in record.values)
        spread0 = math.sqrt(statistics.fmean(d * d for d in deviations)) if deviations \
            else PRIOR_SPREAD
        return mean0, max(spread0, MIN_SPREAD)

    def started(self, name: str) -> None:
        """A start of arm ``name`` was handed out."""
        self.arms[name].started += 1

    def record(self, name: str, iterations: int, cost: float | None, new: bool) -> None:
        """A start of arm ``name`` finished: its work, its certified cost (None: none), new."""
        record = self.arms[name]
        record.pulls += 1
        record.work += iterations
        if cost is None or not math.isfinite(cost):
            return
        record.certified += 1
        record.new_minima += int(new)
        value = self.transformed(cost)
        record.values.append(value)
        self.best = min(self.best, value)

    def dropped(self, name: str) -> None:
        """A start of arm ``name`` raised: a failed start of the pooled mean work."""
        self.record(name, int(round(self.mean_work())), None, False)

    def maximization_done(self) -> None:
        """Max-σ-Min's maximization ran (its work is spent: no longer an overhead)."""
        self.maximized = True

    def solves(self) -> tuple[tuple[str, int], ...]:
        """Starts handed out per arm, in :data:`ARMS` order."""
        return tuple((name, record.started) for name, record in self.arms.items())

    def mean_work(self) -> float:
        """SQP iterations of a finished start, over every arm (1 before any)."""
        pulls = sum(r.pulls for r in self.arms.values())
        work = sum(r.work for r in self.arms.values())
        return max(1.0, work / pulls) if pulls else 1.0

    def _mean_work(self, name: str) -> float:
        record = self.arms[name]
        return max(1.0, (record.work + PRIOR_WEIGHT * self.mean_work())
                   / (record.pulls + PRIOR_WEIGHT))


def _expected_improvement(best: float, mean: float, spread: float, chance: float,
                          starts: float) -> float:
    """E[max(0, best − min of the certified outcomes of ``starts`` starts)] (Allocator)."""
    low = mean - 8.0 * spread
    if best <= low or starts <= 0.0:
        return 0.0
    grid = np.linspace(low, best, _GRID)
    below = np.array([0.5 * math.erfc(-(t - mean) / (spread * math.sqrt(2.0))) for t in grid])
    improved = 1.0 - (1.0 - chance * below) ** starts
    return float(np.trapezoid(improved, grid))


__all__ = ['ARMS', 'PRIOR_SOLVE_S', 'Allocator', 'ArmRecord']
