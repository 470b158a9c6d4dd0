"""mpm-suggest: the default run, the JSON document, and every bad input of the issue."""

import json
from pathlib import Path
import shutil
import subprocess
import sys
import threading

from hostile_files import CASES, hostile_files
import pytest

from mpm_ros.core.robot import default_config_path, urdf_dir
from mpm_ros.tools.cli import run

P_KEYS = {'cost', 'joint_names', 'positions', 'base_position', 'base_orientation_xyzw',
          'torques', 'min_distance', 'com_margin', 'foot_errors'}


def test_json_document_has_the_documented_fields(tmp_path, capsys):
    out = tmp_path / 'run.json'
    code = run(['--budget', '120', '--max-solves', '6', '--seed', '1', '--workers', '1',
                '--json', str(out), '--quiet'])
    assert code == 0
    doc = json.loads(out.read_text())
    for key in ('robot', 'urdf', 'config', 'strategy', 'budget_s', 'seed', 'cost_mode',
                'com_margin_required', 'stats', 'nominal', 'local_maximum', 'postures'):
        assert key in doc
    for key in ('local_solves', 'converged', 'stalled', 'feasible', 'certified', 'distinct',
                'elapsed_s', 'time_to_first_s', 'maximization_s'):
        assert key in doc['stats']
    # Every returned posture carries its certificate, and passes it.
    assert all(p['kkt_residual'] <= 1e-4 and p['feasible'] for p in doc['postures'])
    assert doc['local_maximum']['certified'] in (True, False)
    assert doc['robot'] == 'WAREC-1' and doc['strategy'] == 'mpm'
    assert doc['stats']['local_solves'] == 6
    assert P_KEYS <= set(doc['nominal']) and P_KEYS <= set(doc['local_maximum'])
    assert doc['postures'] and all(P_KEYS <= set(p) for p in doc['postures'])
    assert len(doc['postures'][0]['positions']) == 28
    costs = [p['cost'] for p in doc['postures']]
    assert costs == sorted(costs)
    printed = capsys.readouterr().out
    assert 'distinct certified minima' in printed
    # The suggestions: ranks of returned postures, the cheapest first, marked in the table.
    ranks = [s['rank'] for s in doc['suggestions']]
    assert ranks and ranks[0] == 1 and len(set(ranks)) == len(ranks)
    assert all(1 <= r <= len(doc['postures']) for r in ranks)
    assert sum(s['cell_size'] for s in doc['suggestions']) <= len(doc['postures'])
    assert '*   1 ' in printed and 'suggested: ' in printed


def test_one_suggestion_is_the_cheapest(tmp_path, capsys):
    out = tmp_path / 'run.json'
    code = run(['--strategy', 'nominal', '--budget', '120', '--max-solves', '4', '--seed', '3',
                '--workers', '1', '--suggestions', '1', '--json', str(out), '--quiet'])
    assert code == 0
    doc = json.loads(out.read_text())
    assert [s['rank'] for s in doc['suggestions']] == [1]
    assert doc['suggestions'][0]['nearest_rad'] is None


def test_obstacle_option_and_gravity_mode(capsys):
    code = run(['--strategy', 'nominal', '--budget', '120', '--max-solves', '3', '--seed', '2',
                '--cost', 'gravity', '--workers', '1', '--quiet',
                '--obstacle', 'box:0.5,0.6,0.9,0.1,0.1,1.0',
                '--obstacle', 'sphere:0.6,-0.6,0.9,0.1',
                '--obstacle', 'cylinder:-0.6,0.0,0.9,0.05,1.0'])
    assert code in (0, 1)
    assert 'nominal:' in capsys.readouterr().out


def write(path: Path, text: str) -> str:
    path.write_text(text)
    return str(path)


@pytest.fixture
def robot_copy(tmp_path):
    for name in ('warec1.urdf', 'warec1.toml'):
        shutil.copy(urdf_dir() / name, tmp_path / name)
    return tmp_path


@pytest.mark.parametrize('args_of, message', [
    (lambda d: ['--urdf', str(d / 'missing.urdf')], 'URDF not found'),
    (lambda d: ['--urdf', write(d / 'broken.urdf', '<robot name="x"><link')],
     'not well-formed XML'),
    (lambda d: ['--urdf', write(d / 'notrobot.urdf', '<html/>')], 'not <robot>'),
    (lambda d: ['--config', str(d / 'none.toml')], 'robot config not found'),
    (lambda d: ['--config', write(d / 'bad.toml', '[robot\nname=')], 'not valid TOML'),
    (lambda d: ['--config', write(d / 'feet.toml', (d / 'warec1.toml').read_text().replace(
        "frame = 'rl_sole'", "frame = 'left_foot'"))], "unknown foot frame 'left_foot'; valid"),
    (lambda d: ['--budget', '0'], 'budget must be'),
    (lambda d: ['--budget', '-3'], 'budget must be'),
    (lambda d: ['--suggestions', '0'], 'suggestions must be an integer in [1, 50]'),
    (lambda d: ['--suggestion-cost-factor', '0.5'], 'cost_factor must be finite and >= 1'),
    (lambda d: ['--obstacle', 'box:0,0,nan,1,1,1'], '3 finite numbers'),
    (lambda d: ['--obstacle', 'cone:0,0,0,1'], 'SHAPE one of'),
    (lambda d: ['--obstacle', 'box:0.0,0.0,1.2,0.3,0.3,0.3'], 'in collision'),
])
def test_bad_input_is_one_clear_line_and_nonzero_exit(robot_copy, capsys, args_of, message):
    code = run(args_of(robot_copy) + ['--quiet', '--budget', '1'] if '--budget' not in
               args_of(robot_copy) else args_of(robot_copy) + ['--quiet'])
    err = capsys.readouterr().err
    assert code == 2
    assert message in err
    assert 'Traceback' not in err


@pytest.fixture(scope='module')
def hostile(tmp_path_factory):
    return hostile_files(tmp_path_factory.mktemp('hostile'))


@pytest.mark.parametrize('option, key, reason', CASES)
def test_files_that_cannot_be_read_safely_are_refused_in_one_line(hostile, capsys, option, key,
                                                                  reason):
    flag = {'robot_config': '--config', 'urdf_path': '--urdf'}[option]
    codes = []
    # In a thread: a reader that blocked (a FIFO) or never ended (/dev/zero) fails the test.
    call = threading.Thread(target=lambda: codes.append(
        run([flag, hostile[key], '--budget', '1', '--workers', '1', '--quiet'])), daemon=True)
    call.start()
    call.join(timeout=30.0)
    assert codes == [2], 'no answer in 30 s' if not codes else codes
    captured = capsys.readouterr()
    assert captured.out == ''
    [line] = captured.err.splitlines()
    assert line.startswith('mpm-suggest: error: ') and reason in line, line


def test_help_lists_every_option(capsys):
    with pytest.raises(SystemExit) as exit_info:
        run(['--help'])
    assert exit_info.value.code == 0
    printed = capsys.readouterr().out
    for flag in ('--strategy', '--local-solver', '--nominal-weight', '--suggestions',
                 '--suggestion-cost-factor', '--obstacle'):
        assert flag in printed
    assert '5 % of the nominal cost' in ' '.join(printed.split())


def test_nan_budget_is_refused_by_the_parser(capsys):
    with pytest.raises(SystemExit) as exit_info:
        run(['--budget', 'nan'])
    assert exit_info.value.code == 2
    assert 'not finite' in capsys.readouterr().err


def test_console_script_runs_as_a_process_without_traceback():
    proc = subprocess.run(
        [sys.executable, '-m', 'mpm_ros.tools.cli', '--config', str(default_config_path()),
         '--urdf', '/nonexistent.urdf'], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip().startswith('mpm-suggest: error: URDF not found')
    assert 'Traceback' not in proc.stderr


def test_png_without_matplotlib_says_which_extra(tmp_path):
    # A core install has no [viz] extra: --png is refused before the run, in one line.
    script = ('import sys, importlib.abc\n'
              'class Blocker(importlib.abc.MetaPathFinder):\n'
              '    def find_spec(self, name, path=None, target=None):\n'
              "        if name.split('.')[0] == 'matplotlib':\n"
              "            raise ImportError('No module named matplotlib')\n"
              'sys.meta_path.insert(0, Blocker())\n'
              'from mpm_ros.tools.cli import main\n'
              'main(sys.argv[1:])\n')
    proc = subprocess.run([sys.executable, '-c', script, '--png', str(tmp_path / 'g.png')],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "needs matplotlib: pip install 'mpm_ros[viz]'" in proc.stderr
    assert 'Traceback' not in proc.stderr and not (tmp_path / 'g.png').exists()


def test_entry_points_exit_with_the_status_and_130_on_ctrl_c():
    from mpm_ros.tools.entry import exit_with

    def interrupted(argv):
        raise KeyboardInterrupt

    for command, status in ((lambda argv: 2, 2), (lambda argv: 0, 0), (interrupted, 130)):
        with pytest.raises(SystemExit) as done:
            exit_with(command, [])
        assert done.value.code == status
