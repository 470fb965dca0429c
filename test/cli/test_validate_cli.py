"""
``qeelgs validate``: exit codes, the human and JSON output, the report files.

Small runs (a few thousand paths, a subset of the checks) keep each test short.
"""

import json
import os
import subprocess
import sys

import pytest
from qeelgs_ros.cli.main import main
from qeelgs_ros.cli.validate import EXIT_CODES, format_report
from qeelgs_ros.engine import Solver
from qeelgs_ros.params import load_model
from qeelgs_ros.validation import check_halfspace, prepare, run_validation, ValidationReport
from support.paths import ROOT

DRONE = os.path.join(ROOT, 'config', 'drone_altitude.yaml')
SMALL = ['--paths', '20000', '--seed', '1']


def run(capsys, *args):
    code = main(['validate', '--params', DRONE, *args])
    out, err = capsys.readouterr()
    return code, out, err


def test_all_pass_exit_0_and_one_line_per_check(capsys):
    code, out, err = run(capsys, '--p1', '0.9', '--p0', '0.7', '--checks', '1,3,7', *SMALL)
    assert code == 0, out
    lines = out.splitlines()
    assert lines[0].startswith('Validation of')
    rows = [line for line in lines if line.rstrip().endswith(('PASS', 'FAIL'))]
    names = [row.split()[1] for row in rows]
    assert names == ['halfspace_plan', 'halfspace_discrete_plan', 'halfspace_no_control',
                     'halfspace_quantile_gap', 'kl_continuous', 'kl_sampled_chain',
                     'kl_discrete_plan', 'sampling_zoh', 'sampling_discrete']
    assert all(row.rstrip().endswith('PASS') for row in rows)
    assert lines[-1].startswith('PASSED')
    assert err == ''  # no progress bar when stderr is not a terminal


def test_json_output(capsys):
    code, out, _ = run(capsys, '--q1', '0.1', '--p0', '0.7', '--checks', '1,2', '--json', *SMALL)
    assert code == 0
    record = json.loads(out)
    assert record['passed'] is True and record['status'] == 'passed'
    assert record['paths_needed'] is None
    assert record['p1'] == pytest.approx(0.9)
    assert record['paths'] == 20000 and record['seed'] == 1
    assert len(record['checks']) == 5
    for check in record['checks']:
        assert {'name', 'passed', 'value', 'expected', 'se', 'number', 'detail'} <= set(check)
        assert check['se'] is not None  # checks 1 and 2 are statistical
        assert check['status'] == 'pass' and check['paths_needed'] is None


def test_a_tail_target_with_too_few_paths_is_inconclusive_exit_3(capsys):
    """A target in the far tail cannot be decided with 2000 paths: inconclusive, not FAIL."""
    code, out, _ = run(capsys, '--q1', '1e-7', '--checks', '1', '--paths', '2000')
    assert code == 3
    assert 'INCONCLUSIVE' in out and 'too few paths' in out and 'FAIL' not in out
    last = out.splitlines()[-1]
    assert last.startswith('INCONCLUSIVE') and '--paths 100000000' in last


def test_a_failing_check_exits_1(capsys):
    """A deliberately wrong plan fails check 1: the run is FAILED and its exit code 1."""
    setup = prepare(Solver(load_model(DRONE)), p1=0.9, p0=0.7)
    plan = setup.solver.plan(**setup.probabilities)
    checks = tuple(check_halfspace(setup, 20_000, seed=0, inputs=0.8 * plan.u))
    report = ValidationReport(passed=False, checks=checks, paths=20_000, seed=0, setup=setup)
    assert EXIT_CODES[report.status] == 1
    lines = format_report(report, DRONE)
    assert any(line.rstrip().endswith('FAIL') for line in lines)
    assert lines[-1].startswith('FAILED')
    assert EXIT_CODES[run_validation(setup.solver, p1=0.9, paths=2000, checks=(7,)).status] == 0


@pytest.mark.parametrize('args, needle', [
    (['--p1', '1.5'], 'p1'),
    (['--p1', '0.9', '--p0', '0'], None),  # p0 = 0 means "not given": valid
])
def test_bad_probability_exits_2(capsys, args, needle):
    code, _, err = run(capsys, *args, '--checks', '7', '--paths', '100')
    if needle is None:
        assert code == 0
    else:
        assert code == 2 and needle in err


def test_bad_file_exits_2(capsys, tmp_path):
    code = main(['validate', '--params', str(tmp_path / 'missing.yaml'), '--p1', '0.9'])
    assert code == 2
    assert 'cannot read' in capsys.readouterr().err


@pytest.mark.parametrize('args', [
    ['--p1', '0.9', '--checks', '9'],
    ['--p1', '0.9', '--checks', 'x'],
    ['--p1', '0.9', '--paths', '0'],
    ['--p1', '0.9', '--paths', '2.5'],
    ['--p1', '0.9', '--seed', '-1'],
    ['--p1', '0.9', '--q1', '0.1'],
    [],
])
def test_bad_options_exit_2(capsys, args):
    with pytest.raises(SystemExit) as info:
        main(['validate', '--params', DRONE, *args])
    assert info.value.code == 2
    capsys.readouterr()


def test_report_files(capsys, tmp_path):
    directory = tmp_path / 'report'
    code, out, _ = run(capsys, '--p1', '0.9', '--p0', '0.7', '--checks', '1,7',
                       '--paths', '5000', '--report', str(directory))
    assert code == 0
    assert 'report written to' in out
    text = (directory / 'report.md').read_text(encoding='utf-8')
    assert text.startswith('# Validation report')
    assert '| 1 | halfspace_plan |' in text
    for name in ('tradeoff', 'horizon', 'sampling', 'histogram'):
        path = directory / f'drone_altitude_{name}.png'
        assert path.stat().st_size > 10_000, name
        assert path.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
        assert f'](drone_altitude_{name}.png)' in text


def test_report_without_check_1_still_has_the_histogram(capsys, tmp_path):
    code, _, _ = run(capsys, '--p1', '0.8', '--checks', '4', '--paths', '3000',
                     '--report', str(tmp_path), '--json')
    assert code == 0
    assert (tmp_path / 'drone_altitude_histogram.png').stat().st_size > 10_000


def test_console_entry_point():
    """The module runs as ``python -m qeelgs_ros.cli.main``; the exit code is passed on."""
    proc = subprocess.run(
        [sys.executable, '-m', 'qeelgs_ros.cli.main', 'validate', '--params', DRONE,
         '--p1', '0.9', '--p0', '0.7', '--checks', '1', '--paths', '5000', '--json'],
        cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)['passed'] is True
    assert proc.stderr == ''
