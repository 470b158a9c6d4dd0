"""The solver laboratory (``python -m mpm_ros.tools.solver_lab``): variants, counts, refusals."""

import json
from pathlib import Path

import pytest

from mpm_ros.core.errors import ConfigError
from mpm_ros.core.sqp import SqpSettings
from mpm_ros.tools import solver_lab


def test_a_variant_is_a_name_or_sqp_settings_spelt_out():
    assert solver_lab.variant('legacy') == ('sqp', SqpSettings(refine='adaptive'))
    assert solver_lab.variant('slsqp')[0] == 'slsqp'
    kind, settings = solver_lab.variant('refine=always+max_step=0.5')
    assert kind == 'sqp' and settings == SqpSettings(refine='always', max_step=0.5)
    with pytest.raises(ConfigError, match='valid: gauss-newton, legacy, slsqp, sqp'):
        solver_lab.variant('fast')
    with pytest.raises(ConfigError, match='refine'):
        solver_lab.variant('refine=sometimes')
    with pytest.raises(ConfigError, match="variant 'max_step=wide'"):
        solver_lab.variant('max_step=wide')


@pytest.mark.parametrize('argv', [['--variants', 'fast'], ['--rules', 'grid'],
                                  ['--scenarios', 'S3'], ['--starts', '0']])
def test_bad_arguments_exit_2_with_a_message(argv, capsys):
    with pytest.raises(SystemExit) as exit_info:
        solver_lab.main(argv)
    assert exit_info.value.code == 2
    assert 'solver_lab: error:' in capsys.readouterr().err


def test_one_start_per_variant_counts_the_solvers_calls(tmp_path: Path, capsys):
    out = tmp_path / 'lab.json'
    solver_lab.main(['--starts', '1', '--scenarios', 'S1', '--rules', 'mpm', '--variants',
                     'legacy,slsqp', '--json', str(out)])
    rows = json.loads(out.read_text())['rows']
    assert [r['variant'] for r in rows] == ['legacy', 'slsqp']
    sqp, slsqp = rows
    # The SQP: at least one evaluation per iteration, a linearization at the start, at each
    # accepted point and at each refinement of a rejected one; SLSQP's values come with their
    # derivatives.
    assert sqp['evaluations'] >= sqp['iterations'] >= 1
    assert 1 <= sqp['linearizations'] <= sqp['iterations'] + sqp['refined'] + 1
    assert slsqp['evaluations'] == slsqp['linearizations'] >= 1
    table = capsys.readouterr().out
    assert '| S1 | mpm | legacy |' in table and '| S1 | mpm | slsqp |' in table
