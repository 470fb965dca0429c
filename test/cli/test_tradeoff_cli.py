"""``qeelgs tradeoff``: both curves from one call, the text table, the figure, errors."""

import math

import numpy as np
from offline_runs import DRONE, run, run_json
import pytest

from qeelgs_ros.cli.main import main
from qeelgs_ros.engine import Solver
from qeelgs_ros.params import load_model

TARGETS = '0.6,0.8,0.9,0.99'


def tradeoff_json(capsys, *argv):
    return run_json(capsys, 'tradeoff', *argv)


def test_json_is_the_solvers_curve(capsys):
    record = tradeoff_json(capsys, '--params', DRONE, '--p0', '0.7', '--p1', TARGETS)
    solver = Solver(load_model(DRONE))
    curve = solver.tradeoff(p1=[0.6, 0.8, 0.9, 0.99], p0=0.7)
    for key in ('p1', 'q1', 'e_open', 'e_feedback', 'kl'):
        assert record[key] == getattr(curve, key).tolist(), key
    assert record['kl_floor'] == record['kl']
    assert record['method'] == 'hjb' and record['kappa_max'] is None
    # The open loop is the equality; feedback lies between the floor and it.
    for p1, e_open, e_fb, floor in zip(record['p1'], record['e_open'], record['e_feedback'],
                                       record['kl_floor']):
        assert e_open == pytest.approx(solver.min_energy(p1=p1, p0=0.7).e_min, rel=1e-12)
        assert floor < e_fb < e_open


def test_with_an_explicit_effort_weight_the_floor_is_kappa_min_kl(capsys, tmp_path):
    # B = I with R = 2.5 Sigma^-1: kappa = 2.5 everywhere, the closed form.
    path = tmp_path / 'weighted.yaml'
    path.write_text('qeelgs:\n  ros__parameters:\n    system:\n'
                    '      A: [-0.5, 1.0, 0.0, -1.0]\n      B: [1.0, 0.0, 0.0, 1.0]\n'
                    '      Sigma: [0.5, 0.1, 0.1, 0.3]\n'
                    '      R: [5.357142857142858, -1.7857142857142858, -1.7857142857142858, '
                    '8.928571428571429]\n'
                    '    event:\n      w: [1.0, 0.5]\n    horizon: 1.0\n')
    record = tradeoff_json(capsys, '--params', str(path), '--p0', '0.7', '--p1', '0.2,0.9')
    assert record['method'] == 'closed_form'
    assert record['kappa_min'] == pytest.approx(2.5, rel=1e-9)
    np.testing.assert_allclose(record['kl_floor'], 2.5 * np.asarray(record['kl']), rtol=1e-9)
    np.testing.assert_allclose(record['e_feedback'], record['kl_floor'], rtol=1e-12)


def test_budgets_give_the_probabilities_each_control_reaches(capsys):
    record = tradeoff_json(capsys, '--params', DRONE, '--p0', '0.7', '--energy', '0,0.5,1')
    assert record['energy'] == [0.0, 0.5, 1.0]
    assert record['p1_feedback'][0] == pytest.approx(0.7, rel=1e-12)
    assert all(fb > ol for fb, ol in zip(record['p1_feedback'][1:], record['p1_open'][1:]))
    for p, q in zip(record['p1_open'], record['q1_open']):
        assert p + q == pytest.approx(1.0, abs=1e-15)
    assert 'e_open' not in record


def test_text_table_and_figure(capsys, tmp_path):
    figure = tmp_path / 'tradeoff.png'
    code, out, err = run(capsys, 'tradeoff', '--params', DRONE, '--p0', '0.7', '--p1', TARGETS,
                         '--png', str(figure))
    assert code == 0, err
    lines = out.splitlines()
    assert lines[0].startswith('Energy-probability trade-off')
    header = next(line for line in lines if 'e_feedback' in line).split()
    assert header == ['p1', 'q1', 'e_open', 'e_feedback', 'kl_floor']
    rows = [line.split() for line in lines[lines.index(next(
        line for line in lines if 'e_feedback' in line)) + 1:]]
    record = tradeoff_json(capsys, '--params', DRONE, '--p0', '0.7', '--p1', TARGETS)
    assert [float(row[3]) for row in rows] == pytest.approx(record['e_feedback'], rel=1e-14)
    assert f'wrote {figure}' in err
    from matplotlib.image import imread
    image = imread(str(figure))
    assert image.ndim == 3 and image.shape[0] > 200 and image.shape[1] > 300
    # A figure of budgets as well.
    budgets = tmp_path / 'budgets.png'
    assert run(capsys, 'tradeoff', '--params', DRONE, '--energy', '0.2,0.1',
               '--png', str(budgets))[0] == 0
    assert budgets.stat().st_size > 1000


@pytest.mark.parametrize('arguments, field', [
    (('--p1', '0.9,1.2'), 'p1'), (('--q1', '0,0.1'), 'q1'), (('--energy', '-1'), 'energy'),
    (('--p1', '0.9', '--p0', '1.5'), 'p0'), (('--p1', '0.9', '--w', '1,2,3'), 'w'),
    (('--p1', '0.9', '--png', '/nonexistent/dir/figure.png'), 'png')])
def test_bad_input_exits_2_naming_the_field(capsys, arguments, field):
    code, out, err = run(capsys, 'tradeoff', '--params', DRONE, *arguments)
    assert code == 2 and out == ''
    assert err.startswith(f'qeelgs tradeoff: error: {field}: ') and err.count('\n') == 1


@pytest.mark.parametrize('arguments', [('--p1', '0.9', '--energy', '1'), ('--p1', 'a,b'), ()])
def test_malformed_options_are_refused_by_the_parser(capsys, arguments):
    with pytest.raises(SystemExit) as raised:
        main(['tradeoff', '--params', DRONE, *arguments])
    assert raised.value.code == 2
    assert capsys.readouterr().err.count('error:') == 1


def test_a_tail_target(capsys):
    record = tradeoff_json(capsys, '--params', DRONE, '--p0', '0.7', '--q1', '1e-6,1e-3')
    assert record['q1'] == [1e-6, 1e-3]
    assert all(math.isfinite(value) for value in record['e_feedback'])
    assert record['e_feedback'][0] > record['e_feedback'][1]
