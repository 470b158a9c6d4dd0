"""The compiled SQP loop against the Python one: the same steps, minima and verdicts.

On the native engine a local solve runs in C++ (``mpm_ros/core/native/sqp.hpp``, one call per
solve); ``SqpSettings(compiled_loop=False)`` runs :class:`~mpm_ros.core.sqp.SqpSolver`'s own
loop, the reference, on the very same problem (the same compiled evaluations), so every
difference is the loop's or its QP's (the kernel's dual active-set method against DAQP, both
exact, but each stopping once the rows hold to its own tolerance: steps agree to ~1e-6 in
the iterations near a minimum, ~1e-10 in the first). On WAREC-1 (S1) and on a generated robot
(the project's ``mpm-config`` on a URDF it writes), from nominal-σ starts: the first
iterations agree, whole solves end with the same status and cost. Elsewhere the two loops
part at discrete events of the feet projection, not of the loop: from uniform samples (far
from the feet's targets) the first trial point's projection is chaotic — a change of 1e-10 in
the step moves it by 0.1–0.4 rad, measured —, and around the local maximum the first steps
take joints to their limits, where the projection holds a joint exactly at its limit and
moves it when it is 1e-15 inside (DAQP's step stops there, the kernel's QP puts an active
bound exactly on it); from those starts each loop's minima must certify. The
independent Python certificate (on the reference engine) certifies what the compiled loop
returns. Deadlines and cancels cut a compiled solve like the reference's.
"""

from dataclasses import replace

from generated_robots import make_robot
import numpy as np
import pytest
from robots import CONFIG

from mpm_ros.core import native
from mpm_ros.core.certificate import certify
from mpm_ros.core.problem import PostureSpec
from mpm_ros.core.qp import DaqpSolver, QpProblem
from mpm_ros.core.sqp import SqpSettings, SqpSolver
from mpm_ros.tools import config_tool

if not native.available():  # the Makefile builds it: a missing kernel is a failed install
    pytest.fail(f'the compiled kernel is not built: {native.IMPORT_ERROR}', pytrace=False)

from mpm_ros.core import _native  # noqa: E402  (after the check above names the problem)

REFERENCE = SqpSettings(compiled_loop=False)
FIRST_STEPS = 1e-6  # rad/m: the first iterates of both loops (QP tolerances apart)
COST = 1e-4  # relative: the same minimum (round-off moves a point along flat valleys)


@pytest.fixture(scope='module')
def warec1():
    """S1 on the native engine and on the Python reference."""
    spec = PostureSpec(str(CONFIG))
    return (replace(spec, settings=replace(spec.settings, engine='native')).build(),
            replace(spec, settings=replace(spec.settings, engine='python')).build())


@pytest.fixture(scope='module')
def generated(tmp_path_factory):
    """A generated 6-link-per-limb robot, configured by mpm-config, on both engines."""
    folder = tmp_path_factory.mktemp('generated')
    robot = make_robot(folder, 6, 'spheres')
    config = folder / 'generated.toml'
    assert config_tool.run(['init', str(robot.urdf), '--out', str(config), '--no-png']) == 0
    spec = PostureSpec(str(config))
    return (replace(spec, settings=replace(spec.settings, engine='native')).build(),
            replace(spec, settings=replace(spec.settings, engine='python')).build())


def starts(problem, count, seed, kind='nominal'):
    """Nominal ± 20° starts, uniform samples or starts around the local maximum (± 5°)."""
    rngs = [np.random.default_rng([seed, i]) for i in range(count)]
    if kind == 'uniform':
        return [problem.sample_uniform(rng) for rng in rngs]
    if kind == 'maximum':
        maximum = SqpSolver(problem, REFERENCE).solve(problem.nominal_x, 'maximize').x
        return [problem.perturb(maximum, np.radians(5), rng) for rng in rngs]
    return [problem.perturb(problem.nominal_x, np.radians(20), rng) for rng in rngs]


def assert_same_first_steps(problem, x0):
    """The first iterations of both loops: same counts, same points."""
    for steps in (1, 2, 4):
        early = SqpSettings(max_iterations=steps)
        ours = SqpSolver(problem, early).solve(x0)
        theirs = SqpSolver(problem, replace(early, compiled_loop=False)).solve(x0)
        assert (ours.iterations, ours.evaluations, ours.status) == \
            (theirs.iterations, theirs.evaluations, theirs.status), steps
        np.testing.assert_allclose(ours.x, theirs.x, rtol=0.0, atol=FIRST_STEPS)


@pytest.mark.parametrize('robot', ['warec1', 'generated'])
def test_compiled_loop_takes_the_reference_steps(robot, request):
    compiled, _ = request.getfixturevalue(robot)
    for x0 in starts(compiled, 3, 3):
        assert_same_first_steps(compiled, x0)


@pytest.mark.parametrize('robot', ['warec1', 'generated'])
def test_compiled_loop_finds_the_reference_minima_and_they_certify(robot, request):
    """Whole solves: the same status and cost; the reference certificate passes their points.

    Round-off apart the loops are the same, but a solve's end can still part them: a QP
    stopping within its tolerance elsewhere decides whether the last step is taken (measured:
    one of five S1 starts ended 'converged' in one loop and 'stalled' in the other).
    """
    compiled, reference = request.getfixturevalue(robot)
    converged = parted = 0
    for x0 in starts(compiled, 5, 5):
        ours = SqpSolver(compiled).solve(x0)
        theirs = SqpSolver(compiled, REFERENCE).solve(x0)
        if ours.status != theirs.status:
            parted += 1
            continue
        if not theirs.converged:
            continue
        converged += 1
        assert abs(ours.cost - theirs.cost) <= COST * max(abs(theirs.cost), 1e-3)
        assert ours.linearization is not None and ours.hessian is not None
        np.testing.assert_array_equal(ours.linearization.x, ours.x)
        mine = certify(compiled, ours.x, hint=ours.linearization)
        truth = certify(reference, ours.x, hint=ours.linearization)
        assert truth.certified == mine.certified
        assert truth.certified == certify(reference, theirs.x,
                                          hint=theirs.linearization).certified
    assert parted <= 1 and converged >= 3


@pytest.mark.parametrize('robot', ['warec1', 'generated'])
@pytest.mark.parametrize('kind', ['uniform', 'maximum'])
@pytest.mark.parametrize('compiled_elastic', [False, True])
def test_compiled_minima_from_far_starts_certify(robot, kind, compiled_elastic, request):
    """From uniform samples and around the maximum: as many certified minima as the reference.

    Certified by the reference certificate on the Python engine; on the generated robot some
    converged points are not minima for either loop (from uniform samples none of 4, measured:
    saddles of its flat valleys). With ``compiled_elastic`` the compiled loop solves the
    inconsistent QPs of these starts itself; without, it hands them to the reference.
    """
    compiled, reference = request.getfixturevalue(robot)
    certified = {True: 0, False: 0}
    for x0 in starts(compiled, 4, 7, kind):
        for compiled_loop in (True, False):
            settings = SqpSettings(compiled_loop=compiled_loop, compiled_elastic=compiled_elastic)
            result = SqpSolver(compiled, settings).solve(x0)
            assert result.status in ('converged', 'stalled', 'iteration_limit')
            if result.converged:
                certified[compiled_loop] += certify(reference, result.x,
                                                    hint=result.linearization).certified
    assert certified[True] >= certified[False] - 1
    if robot == 'warec1':  # measured: 4 of 4 from either loop, both kinds of start
        assert certified[True] >= 3


class CountingSolver(SqpSolver):
    """An SqpSolver counting what its own loop did and what the compiled loop asked of it."""

    def __post_init__(self) -> None:
        super().__post_init__()
        self.relaxed_here = self.own_iterations = self.relaxations = self.compiled_runs = 0
        self.asked = False

    def _solve_qp(self, qp, penalty):
        solution, relaxed = super()._solve_qp(qp, penalty)
        self.relaxed_here += relaxed and not self.asked
        return solution, relaxed

    def _update_box(self, *args):
        self.own_iterations += 1  # once per iteration of this loop
        return super()._update_box(*args)

    def _relax_for_compiled(self, *qp_and_penalty):
        self.asked = True
        try:
            step = super()._relax_for_compiled(*qp_and_penalty)
        finally:
            self.asked = False
        self.relaxations += step is not None and step[4]
        return step

    def _compiled(self, *args):
        self.compiled_runs += 1
        return super()._compiled(*args)


def test_inconsistent_qps_stay_in_the_compiled_loop(warec1):
    """Inconsistent QPs go to DAQP through the callback; the solve stays in C++.

    From uniform samples the first QPs are inconsistent: DAQP solves their elastic form and
    the solve goes on in C++, its first step the reference's. An iteration handed back (an
    enrichment) is the only one the Python loop takes: the compiled loop goes on after it. A
    relaxation that fails hands its iteration back instead.
    """
    compiled, _ = warec1
    relaxed_solves = 0
    limit = SqpSettings().max_enrichments + 1  # the handed-back iteration and its enrichments
    for x0 in starts(compiled, 4, 7, 'uniform'):
        solver = CountingSolver(compiled)
        result = solver.solve(x0)
        assert result.status in ('converged', 'stalled', 'iteration_limit')
        assert solver.relaxed_here == 0
        assert solver.own_iterations <= limit * (solver.compiled_runs - 1) + limit
        relaxed_solves += solver.relaxations > 0
        if solver.relaxations:
            early = SqpSettings(max_iterations=1)
            ours = SqpSolver(compiled, early).solve(x0)
            theirs = SqpSolver(compiled, replace(early, compiled_loop=False)).solve(x0)
            np.testing.assert_allclose(ours.x, theirs.x, rtol=0.0, atol=FIRST_STEPS)
    assert relaxed_solves >= 2  # measured: 2 of these 4 starts (10 and 3 relaxations)

    class Failing(CountingSolver):
        def _relax_for_compiled(self, *qp_and_penalty):
            self.relaxations += 1
            return None

    for x0 in starts(compiled, 4, 7, 'uniform'):
        failing = Failing(compiled)
        handed = failing.solve(x0)
        assert handed.status in ('converged', 'stalled', 'iteration_limit')
        # Each failed relaxation: the iteration repeated here, elastic (DAQP or OSQP).
        assert failing.relaxed_here >= failing.relaxations


def test_compiled_maximization_matches_the_reference(warec1):
    compiled, _ = warec1
    ours = SqpSolver(compiled).solve(compiled.nominal_x, 'maximize')
    theirs = SqpSolver(compiled, REFERENCE).solve(compiled.nominal_x, 'maximize')
    assert ours.status == theirs.status == 'converged'
    assert abs(ours.cost - theirs.cost) <= COST * abs(theirs.cost)
    assert_same_first_steps(compiled, compiled.nominal_x)


def test_a_warm_hessian_and_other_settings_reach_the_compiled_loop(warec1):
    """A warm-started BFGS matrix and a smaller box change the steps of both loops alike."""
    compiled, _ = warec1
    x0 = compiled.perturb(compiled.nominal_x, np.radians(20), np.random.default_rng(9))
    warm = SqpSolver(compiled, REFERENCE).solve(x0).hessian
    settings = SqpSettings(max_iterations=3, max_step=0.2, refine='always')
    ours = SqpSolver(compiled, settings).solve(x0, hessian=warm)
    theirs = SqpSolver(compiled, replace(settings, compiled_loop=False)).solve(x0, hessian=warm)
    assert ours.refined and theirs.refined
    np.testing.assert_allclose(ours.x, theirs.x, rtol=0.0, atol=FIRST_STEPS)
    cold = SqpSolver(compiled, settings).solve(x0)
    assert np.abs(cold.x - ours.x).max() > 1e-6


def test_deadlines_and_cancels_cut_a_compiled_solve(warec1):
    compiled, _ = warec1
    x0 = compiled.perturb(compiled.nominal_x, np.radians(20), np.random.default_rng(4))
    past = SqpSolver(compiled).solve(x0, deadline=0.0)
    assert (past.status, past.iterations) == ('deadline', 0)
    calls = []

    def stop_after_three() -> bool:
        calls.append(1)
        return len(calls) > 3

    cut = SqpSolver(compiled).solve(x0, should_stop=stop_after_three)
    assert (cut.status, cut.iterations) == ('deadline', 3)

    def broken() -> bool:
        raise KeyError('cancel flag gone')

    with pytest.raises(KeyError, match='cancel flag gone'):
        SqpSolver(compiled).solve(x0, should_stop=broken)


def test_the_reference_settings_keep_the_python_loop(warec1):
    """Gauss–Newton, OSQP and the Python engine run the reference loop (no compiled one)."""
    compiled, reference = warec1
    x0 = compiled.perturb(compiled.nominal_x, np.radians(20), np.random.default_rng(6))
    assert reference.compiled_sqp(x0, 1.0, {}, 1.0, None, None) is None
    for settings in (SqpSettings(max_iterations=2, hessian='gauss-newton'),
                     SqpSettings(max_iterations=2, qp_solver='osqp')):
        solver = SqpSolver(compiled, settings)
        assert solver._compiled(x0, 1.0, settings.hessian == 'gauss-newton', None, None,
                                None) is None


def test_bounded_qp_matches_daqp_with_and_without_a_warm_start():
    """The loop's QP (bounds as rows) against DAQP; warm starts change nothing but the work."""
    rng = np.random.default_rng(21)
    solved = 0
    for trial in range(200):
        n, me, mi = 34, 12, 20
        M = rng.normal(size=(n, n))
        H = M @ M.T + 1e-2 * np.eye(n)
        c = rng.normal(scale=10.0, size=n)
        A_eq, b_eq = rng.normal(size=(me, n)), rng.normal(scale=0.1, size=me)
        A_in = rng.normal(size=(mi, n))
        feasible = np.linalg.lstsq(A_eq, b_eq, rcond=None)[0]
        b_in = A_in @ feasible + np.abs(rng.normal(scale=0.5, size=mi))
        box = 0.2 + np.abs(feasible).max() if trial % 2 else np.inf
        lower, upper = np.full(n, -box), np.full(n, box)
        ref = DaqpSolver().solve(QpProblem(H, c, A_eq, b_eq, A_in, b_in, lower, upper))
        x_ref, w_ref = ref.x, ref.bound_multipliers
        cold = _native.bounded_qp(H, c, A_eq, b_eq, A_in, b_in, lower, upper, [], [], [])
        assert cold[0] == ref.solved
        if not ref.solved:
            continue
        solved += 1
        scale = max(1.0, float(np.abs(x_ref).max()))
        np.testing.assert_allclose(cold[1], x_ref, rtol=0.0, atol=1e-6 * scale)
        np.testing.assert_allclose(cold[4], w_ref, rtol=0.0,
                                   atol=1e-5 * max(1.0, float(np.abs(w_ref).max())))
        rows = [int(i) for i in np.flatnonzero(cold[3] > 0)]
        at_upper = [int(j) for j in np.flatnonzero(cold[4] > 0)]
        at_lower = [int(j) for j in np.flatnonzero(cold[4] < 0)]
        # Warm from the solution's own active set, and from a wrong guess (every row).
        for guess in ((rows, at_upper, at_lower), (list(range(mi)), [], list(range(n)))):
            warm = _native.bounded_qp(H, c, A_eq, b_eq, A_in, b_in, lower, upper, *guess)
            assert warm[0]
            np.testing.assert_allclose(warm[1], cold[1], rtol=0.0, atol=1e-6 * scale)
        exact = _native.bounded_qp(H, c, A_eq, b_eq, A_in, b_in, lower, upper, rows, at_upper,
                                   at_lower)
        assert exact[5] <= 1
    assert solved >= 150
