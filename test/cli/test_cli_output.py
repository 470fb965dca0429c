"""
Command-line output edges: CSV to standard output, a closed pipe, absent sampled figures.

No ROS here: these are the offline subcommands, which share the output code
with ``qeelgs query``.
"""

import csv
import io
import json
import subprocess
import sys

from offline_runs import DRONE, PLANAR, run

from qeelgs_ros.engine import Solver
from qeelgs_ros.params import load_model


def test_csv_dash_writes_the_rows_to_stdout_and_the_summary_to_stderr(capsys):
    code, out, err = run(capsys, 'plan', '--params', PLANAR, '--p1', '0.9', '--csv', '-')
    assert code == 0, err
    rows = list(csv.reader(io.StringIO(out)))
    plan = Solver(load_model(PLANAR)).plan(p1=0.9)
    assert rows[0] == ['t_start', 'u0', 'u1'] and len(rows) == plan.steps + 1
    assert [[float(x) for x in row[1:]] for row in rows[1:]] == plan.u.tolist()
    assert err.startswith('Optimal ZOH command sequence\n')


def test_csv_file_says_where_it_wrote(capsys, tmp_path):
    path = tmp_path / 'plan.csv'
    code, out, err = run(capsys, 'plan', '--params', PLANAR, '--p1', '0.9', '--csv', str(path))
    assert code == 0
    assert err == f'wrote 40 rows to {path}\n'
    assert len(path.read_text().splitlines()) == 41
    assert out.startswith('Optimal ZOH command sequence\n')


def test_a_closed_pipe_ends_quietly():
    reader = 'import sys; sys.stdin.readline()'
    writer = subprocess.Popen([sys.executable, '-m', 'qeelgs_ros.cli.main', 'plan', '--params',
                               PLANAR, '--p1', '0.9', '--sample-time', '0.0001', '--csv', '-'],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    head = subprocess.run([sys.executable, '-c', reader], stdin=writer.stdout, timeout=120)
    writer.stdout.close()
    _, err = writer.communicate(timeout=120)
    assert head.returncode == 0
    assert writer.returncode == 0, err
    assert b'Traceback' not in err and b'BrokenPipe' not in err


def test_absent_sampled_figures_get_a_note_and_a_reason(capsys):
    # T = 0.75 s is not a multiple of dt = 0.1 s: the sampled-data figures have no value.
    code, out, err = run(capsys, 'energy', '--params', DRONE, '--p1', '0.9', '--horizon', '0.75',
                         '--json')
    assert code == 0, err
    record = json.loads(out)
    assert 'e_min_zoh' not in record
    assert record['reason'].startswith('sampled-data figures absent (sample_time, steps, '
                                       'e_min_zoh, e_min_discrete)')
    assert '0.75' in record['reason']
    code, out, err = run(capsys, 'energy', '--params', DRONE, '--p1', '0.9', '--horizon', '0.75')
    assert code == 0
    assert out.splitlines()[-1] == f"  note: {record['reason']}"
    code, out, _ = run(capsys, 'energy', '--params', DRONE, '--p1', '0.9', '--json')
    assert 'reason' not in json.loads(out)
