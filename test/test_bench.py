"""The benchmark sweep (``mpm-bench``): a tiny sweep on a one-process LocalCluster.

Checks the CSV rows, that an interrupted sweep resumes with only the missing tasks, that the
plots are written and decode as PNG images, the speed experiment's rows, and the summaries.
No timing is asserted.
"""

from collections.abc import Iterator
import io
import math
from pathlib import Path

from distributed import Client, LocalCluster
from matplotlib import image
import numpy as np
import pytest

from mpm_ros.tools import bench, plots

TINY = ['--scenarios', 'S1', '--strategies', 'mpm,nominal', '--solvers', 'sqp', '--budgets',
        '0.5', '--seeds', '2', '--speed-repeats', '0', '--no-progress']
PNG_SIGNATURE = b'\x89PNG\r\n\x1a\n'


@pytest.fixture(scope='module')
def client() -> Iterator[Client]:
    """One worker process, one thread, as the sweep's LocalCluster would start."""
    cluster = LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                           dashboard_address=None)
    dask_client = Client(cluster)
    try:
        yield dask_client
    finally:
        dask_client.close()
        cluster.close()


def _rows(out: Path) -> list[dict[str, str]]:
    return bench.read_rows(out / 'runs.csv')


def test_tiny_sweep_rows_resume_and_plots(client: Client, tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    address = client.scheduler.address
    argv = ['--scheduler', address, '--out', str(tmp_path)] + TINY
    assert bench.main(argv) == 0
    rows = _rows(tmp_path)
    assert len(rows) == 4
    keys = {(r['scenario'], r['strategy'], r['solver'], r['budget_s'], r['seed']) for r in rows}
    assert keys == {('S1', s, 'sqp', '0.5', str(k)) for s in ('mpm', 'nominal') for k in (0, 1)}
    for row in rows:
        assert row['error'] == ''
        assert int(row['local_solves']) >= 1
        distinct, isolated = int(row['distinct']), int(row['isolated'])
        assert 0 <= isolated <= distinct <= int(row['certified']) <= int(row['local_solves'])
        assert int(row['flat']) == distinct - isolated
        assert row['success'] == str(int(distinct > 0))
        groups = [int(row[name]) for name in bench.GROUP_FIELDS]
        assert distinct >= groups[0] >= groups[1] >= groups[2]
        if distinct:
            assert float(row['best_cost']) <= float(row['mean_cost'])
            assert math.isfinite(float(row['nominal_distance']))
            # No closeness term: the best cost is its torques' Σ τ².
            assert float(row['best_torque_cost']) == pytest.approx(float(row['best_cost']))
            assert 0 < float(row['best_max_deviation']) <= float(row['best_nominal_distance'])
            # The cheapest posture is always suggested: the farthest suggestion is no closer.
            assert float(row['suggestions_nominal_distance']) >= \
                float(row['best_nominal_distance']) - 1e-12
            assert 1 <= float(row['mean_hits']) <= int(row['max_hits'])
        else:
            assert math.isnan(float(row['best_cost']))
        assert row['arm_solves'] == '' and float(row['nominal_weight']) == 0.0
        assert (row['strategy'] == 'mpm') == math.isfinite(float(row['maximization_s']))
        assert row['engine'] == bench.engine_version()

    # An interruption: the last row never written, the one before cut mid-line.
    lines = (tmp_path / 'runs.csv').read_text().splitlines(keepends=True)
    (tmp_path / 'runs.csv').write_text(''.join(lines[:-2]) + lines[-2][:15])
    missing = {tuple(r[f] for f in bench.TASK_FIELDS) for r in rows} - {
        tuple(r[f] for f in bench.TASK_FIELDS) for r in _rows(tmp_path)}
    assert len(missing) == 2
    capsys.readouterr()
    assert bench.main(argv) == 0
    assert '2 already done, 2 to run' in capsys.readouterr().out
    resumed = _rows(tmp_path)
    assert len(resumed) == 4
    assert {tuple(r[f] for f in bench.TASK_FIELDS) for r in resumed} == {
        tuple(r[f] for f in bench.TASK_FIELDS) for r in rows}

    # Everything done: nothing runs, nothing is appended.
    before = (tmp_path / 'runs.csv').read_text()
    assert bench.main(argv) == 0
    assert '4 already done, 0 to run' in capsys.readouterr().out
    assert (tmp_path / 'runs.csv').read_text() == before

    for name in ('cost_success_S1.png', 'diversity.png'):
        data = (tmp_path / name).read_bytes()
        assert data.startswith(PNG_SIGNATURE)
        pixels = image.imread(tmp_path / name)
        assert pixels.ndim == 3 and pixels.shape[0] > 100 and pixels.shape[1] > 100
    tables = (tmp_path / 'tables.md').read_text()
    assert '| S1 | mpm | sqp | 0.5 | 2 |' in tables
    summary = bench.read_rows(tmp_path / 'summary.csv', bench.SUMMARY_FIELDS)
    assert [(r['strategy'], r['runs']) for r in summary] == [('mpm', '2'), ('nominal', '2')]
    # Another closeness weight into the same directory is refused, not mixed.
    assert bench.main(argv + ['--nominal-weight', '1000']) == 2


def test_speed_experiment_one_and_two_workers(tmp_path: Path) -> None:
    path = tmp_path / 'speed.csv'
    assert bench.run_speed(path, ['nominal'], budget_s=0.3, repeats=1) == 2
    rows = bench.read_rows(path, bench.SPEED_FIELDS)
    assert [r['workers'] for r in rows] == ['1', '2']
    assert all(int(r['local_solves']) >= 1 for r in rows)
    assert bench.run_speed(path, ['nominal'], budget_s=0.3, repeats=1) == 0
    summary = bench.summarize_speed(rows)
    assert [s['workers'] for s in summary] == [1, 2]
    assert summary[0]['solves_scaling'] == pytest.approx(1.0)
    plots.speed(summary, tmp_path / 'speed.png')
    assert (tmp_path / 'speed.png').read_bytes().startswith(PNG_SIGNATURE)


def test_failing_task_is_a_row_with_its_error() -> None:
    row = bench.run_task(bench.Task('S9', 'mpm', 0.5, 0))
    assert row['error'].startswith('ValueError: unknown scenario')
    assert set(row) == set(bench.FIELDS)


def test_scenario_s2_bar_is_clear_of_the_nominal_and_in_the_left_arms_way() -> None:
    problem = bench.scenario_spec('S2').build()
    robot_geoms = len(problem.robot.collision_model.geometryObjects)
    assert problem.distances(problem.nominal_q)[-robot_geoms:].min() > \
        problem.settings.collision_margin
    # Turning the left arm's hip yaw by 1 rad swings the bent forearm into the bar.
    q = problem.nominal_q.copy()
    q[7 + problem.robot.joint_index['fl_hip_yaw']] += 1.0
    assert problem.distances(q)[-robot_geoms:].min() < 0.0


def test_diversity_and_summary() -> None:
    points = [np.array([0.0, 0.0]), np.array([3.0, 4.0]), np.array([0.0, 4.0])]
    pairwise, nominal = bench.diversity(points, np.zeros(2))
    assert pairwise == pytest.approx((5.0 + 3.0 + 4.0) / 3)
    assert nominal == pytest.approx(3.0)
    assert math.isnan(bench.diversity(points[:1], np.zeros(2))[0])
    assert all(math.isnan(v) for v in bench.diversity([], np.zeros(2)))

    def row(seed: int, best: float, success: int) -> dict[str, str]:
        values = dict.fromkeys(bench.FIELDS, '1')
        values.update(scenario='S1', strategy='mpm', budget_s='1', seed=str(seed),
                      best_cost=repr(best), success=str(success), error='')
        return values

    summary = bench.summarize([row(0, 10.0, 1), row(1, 30.0, 1), row(2, math.nan, 0)])
    assert summary[0]['runs'] == 3
    assert summary[0]['success_rate'] == pytest.approx(2 / 3)
    assert summary[0]['mean_best_cost'] == pytest.approx(20.0)  # over successful runs


def test_presets_and_progress() -> None:
    quick = bench.tasks_of(bench.PRESETS['quick'])
    assert bench.estimate_s(quick, n_workers=2) < 4 * 60
    full = bench.PRESETS['full']
    seeds = max(n for _, n in full.budgets)
    tasks = bench.tasks_of(full)
    assert len({t.key for t in tasks}) == len(tasks)
    assert tasks[0].seed == 0 and tasks[-1].seed == seeds - 1
    # The SLSQP reference solves the paper's three strategies' starts, not auto's.
    assert set(bench.configurations(full)) == {
        (s, 'sqp') for s in ('mpm', 'nominal', 'uniform', 'auto')} | {
        (s, 'slsqp') for s in ('mpm', 'nominal', 'uniform')}
    closeness = bench.tasks_of(bench.PRESETS['closeness'])
    assert {t.nominal_weight for t in closeness} == {bench.CLOSENESS_WEIGHT}
    assert {t.solver for t in closeness} == {'sqp'} and {t.scenario for t in closeness} == {'S1'}
    stream = io.StringIO()
    bar = bench.Progress(3, enabled=True, stream=stream)
    bar.update()
    bar.close()
    assert '1/3 tasks' in stream.getvalue()
    silent = io.StringIO()
    quiet = bench.Progress(3, enabled=False, stream=silent)
    quiet.update()
    quiet.close()
    assert silent.getvalue() == ''


def test_superiority_is_the_mann_whitney_fraction() -> None:
    assert bench.superiority([1.0, 2.0], [3.0, math.nan]) == 1.0
    assert bench.superiority([1.0, 3.0], [2.0, 3.0]) == pytest.approx((1 + 1 + 0 + 0.5) / 4)
    assert math.isnan(bench.superiority([math.nan], [1.0]))


def test_cost_plot_when_nothing_was_found(tmp_path: Path) -> None:
    summary = [{'scenario': 'S1', 'strategy': 'mpm', 'budget_s': 0.25, 'runs': 2,
                'mean_best_cost': math.nan, 'success_rate': 0.0, 'mean_solves': 1.0}]
    path = plots.cost_success(summary, 'S1', tmp_path / 'empty.png')
    assert path.read_bytes().startswith(PNG_SIGNATURE)


def test_contact_report_judges_every_returned_posture(tmp_path: Path) -> None:
    from mpm_ros.tools import contact
    out = tmp_path / 'contact.json'
    contact.main(['--postures', '2', '--repeats', '1', '--budget', '1.5', '--seed', '2',
                  '--cheapest', '3', '--json', str(out)])
    import json
    doc = json.loads(out.read_text())
    assert set(doc['evaluation']) == {'contact', 'unconstrained-wrench', 'gravity'}
    assert all(v['evaluate_us'] > 0 and v['linearize_us'] > 0 for v in doc['evaluation'].values())
    held = doc['runs']['contact']['all']
    # Postures found with the contact cost never need a pulling foot, a CoP outside a sole or
    # sliding, and the contact model holds them all.
    assert held['postures'] == doc['runs']['contact']['certified_minima']
    assert held['pulls'] == held['cop_outside'] == held['slides'] == held['not_holdable'] == 0
    old = doc['runs']['unconstrained-wrench']
    assert old['cheapest_3']['postures'] == min(3, old['certified_minima'])


def test_speed_compares_the_solvers_on_the_same_starts(tmp_path: Path, capsys) -> None:
    from mpm_ros.tools import speed
    out = tmp_path / 'speed.json'
    speed.main(['--strategies', 'nominal', '--solvers', 'sqp,slsqp', '--budget', '1.5',
                '--seeds', '1', '--json', str(out)])
    import json
    doc = json.loads(out.read_text())
    runs = doc['runs']
    assert [r['solver'] for r in runs] == ['sqp', 'slsqp'] and {r['seed'] for r in runs} == {0}
    assert len(doc['probe_s']) == 2 and all(p > 0 for p in doc['probe_s'])
    table = capsys.readouterr().out
    assert '| nominal | current | sqp |' in table and '| nominal | current | slsqp |' in table
    # The reference's own ratio is 1; a reference that certified nothing in the budget (a
    # loaded machine) gives no ratio at all rather than a division by zero.
    assert ('| 1.0× |' in table) == (runs[1]['certified'] > 0)
    with pytest.raises(SystemExit):
        speed.main(['--solvers', 'sqp,cplex'])
    assert "unknown solver 'cplex'; valid: sqp, slsqp, sqp-osqp" in capsys.readouterr().err


def test_speed_against_a_baseline_tree_alternates_the_engines(tmp_path: Path, capsys) -> None:
    """--baseline DIR: each run on both trees (here this checkout twice), in child processes."""
    from mpm_ros.tools import speed
    here = Path(speed.__file__).resolve().parents[2]
    out = tmp_path / 'speed.json'
    speed.main(['--strategies', 'nominal,uniform', '--solvers', 'sqp', '--budget', '0.5',
                '--seeds', '2', '--baseline', str(here), '--json', str(out)])
    import json
    runs = json.loads(out.read_text())['runs']
    assert [(r['engine'], r['strategy'], r['seed']) for r in runs] == [
        ('baseline', 'nominal', 0), ('current', 'nominal', 0),
        ('current', 'uniform', 0), ('baseline', 'uniform', 0),
        ('current', 'nominal', 1), ('baseline', 'nominal', 1),
        ('baseline', 'uniform', 1), ('current', 'uniform', 1)]
    table = capsys.readouterr().out
    assert '| nominal | baseline | sqp |' in table and '| uniform | current | sqp |' in table
    with pytest.raises(SystemExit):
        speed.main(['--baseline', str(tmp_path)])
    assert 'not a source tree of mpm_ros' in capsys.readouterr().err


def test_speed_parts_table_names_every_part(capsys) -> None:
    from mpm_ros.tools import speed
    speed.main(['--parts', '1'])
    table = capsys.readouterr().out
    for part in ('kinematics', 'torques + wrench QP', 'distances', 'feet projection',
                 'QP (DAQP', "the compiled loop's own", 'the SQP in Python',
                 '**one iteration**', 'iterations per solve'):
        assert part in table
    for variant in ('loop', 'kernel', 'reference'):
        assert f'{variant} / nominal' in table


def test_groups_at_coarser_radii_and_arm_solves() -> None:
    points = [np.array([0.0, 0.0]), np.array([0.3, 0.0]), np.array([1.5, 0.0]),
              np.array([3.0, 0.0])]
    assert [bench.groups(points, r) for r in (0.2, 0.5, 2.0)] == [4, 3, 2]
    assert bench.groups([], 1.0) == 0
    text = bench.format_arm_solves((('nominal', 2), ('mpm', 5), ('uniform', 0)))
    assert text == 'nominal:2 mpm:5 uniform:0'
    assert bench.parse_arm_solves(text) == {'nominal': 2, 'mpm': 5, 'uniform': 0}
    assert bench.parse_arm_solves('') == {}


def test_auto_goal_compares_auto_with_the_best_of_the_three_at_each_budget() -> None:
    def row(strategy: str, seed: int, best: float, solver: str = 'sqp') -> dict[str, str]:
        values = dict.fromkeys(bench.FIELDS, '1')
        values.update(scenario='S1', strategy=strategy, solver=solver, budget_s='4',
                      seed=str(seed), best_cost=repr(best), success=str(int(best == best)),
                      error='', arm_solves='nominal:1 mpm:3 uniform:0' if strategy == 'auto'
                      else '')
        return values

    rows = [row('mpm', k, c) for k, c in enumerate((100.0, 120.0))] + \
        [row('nominal', k, c) for k, c in enumerate((300.0, 200.0))] + \
        [row('uniform', k, c) for k, c in enumerate((400.0, math.nan))] + \
        [row('auto', k, c) for k, c in enumerate((104.0, 125.0))] + \
        [row('mpm', k, 50.0, 'slsqp') for k in range(2)]  # not a contender: another solver
    summary = bench.summarize(rows)
    auto = next(s for s in summary if s['strategy'] == 'auto')
    assert auto['share_mpm'] == pytest.approx(0.75) and auto['share_uniform'] == 0.0
    (goal,) = bench.auto_goal(summary, rows)
    assert goal['leader'] == 'mpm' and goal['leader_cost'] == pytest.approx(110.0)
    assert goal['ratio'] == pytest.approx(114.5 / 110.0) and goal['cost_ok']
    assert goal['ratio_low'] <= goal['ratio'] <= goal['ratio_high']
    assert goal['top_success'] == 1.0 and goal['success_ok']
    worse = [dict(r, best_cost='200.0') if r['strategy'] == 'auto' else r for r in rows]
    (missed,) = bench.auto_goal(bench.summarize(worse), worse)
    assert not missed['cost_ok']
    tables = bench.markdown_tables(summary, [], 4.0, rows)
    assert '| S1 | 4 | mpm | 110.0 | 114.5 | 1.04' in tables and '| met |' in tables
