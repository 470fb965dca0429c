"""
Section: parameter files, the parse and the command line's start-up.

Parse: a dense random plant of n = 200 and 1000 states (``A``, ``Sigma`` n x n,
``B`` n x 3, row-major lists of 17-digit numbers, ten to a line) written as a
ROS 2 parameter file, read by :func:`read_document` (libyaml's parser with
rcl's number rules) and by the same rules on PyYAML's pure-Python loader,
interleaved in the same run.  Start-up: ``qeelgs energy --open-loop`` (the
closed-loop optimum is a computation of its own, measured in the feedback
section) on the n = 2 drone file against ``python -c "import numpy, scipy.linalg"``, interleaved
subprocesses, as a per-repetition ratio.  Large file: ``qeelgs energy --open-loop`` on the
n = 1000 file (a subprocess: start-up, parse, Gramians, answer) against the
floor of one ``scipy.linalg.expm`` of the plant's 2n x 2n Van Loan block plus
the parse, both in the same run (full mode only).
"""

import os
import shutil
import subprocess
import sys
import tempfile

import numpy as np
from qeelgs_ros.params.parameter_file import rcl_loader, read_document, USES_LIBYAML
import scipy.linalg
import yaml

from . import common
from .paper_method import van_loan_block

NAME = 'params'
TITLE = 'Parameter files: parse time and command-line start-up'
SIZES = (200, 1000)
INPUTS = 3
#: Goal of the start-up ratio ``qeelgs energy`` (n = 2) / ``import numpy, scipy.linalg``.
STARTUP_RATIO = 1.3
#: Goal of the parse speed-up of the libyaml loader over the pure-Python one.
PARSE_SPEEDUP = 3.0
#: Goal of ``qeelgs energy`` on the n = LARGE_N file / (one 2n x 2n expm + the parse).
LARGE_RATIO = 3.0
LARGE_N = 1000
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DRONE = os.path.join(ROOT, 'config', 'drone_altitude.yaml')


def _numbers(matrix, indent):
    """Return a flow list of ``matrix`` row-major, ten numbers to a line."""
    values = [repr(float(x)) for x in np.asarray(matrix).ravel()]
    lines = [', '.join(values[start:start + 10]) for start in range(0, len(values), 10)]
    return '[' + (',\n' + ' ' * indent).join(lines) + ']'


def write_plant_file(path, n, seed=0):
    """Write a parameter file of a random stable plant with ``n`` states to ``path``."""
    A, B, Sigma = common.stable_system(n, min(INPUTS, n), seed=seed)
    w = np.zeros(n)
    w[0] = 1.0
    with open(path, 'w', encoding='utf-8') as stream:
        stream.write('qeelgs:\n  ros__parameters:\n    system:\n')
        stream.write(f'      state_dim: {n}\n')
        for name, matrix in (('A', A), ('B', B), ('Sigma', Sigma)):
            stream.write(f'      {name}: {_numbers(matrix, 9)}\n')
        stream.write(f'    event:\n      w: {_numbers(w, 9)}\n      threshold: 0.0\n')
        stream.write('    horizon: 1.0\n')


def _pure_python_reader():
    loader = rcl_loader(yaml.SafeLoader)

    def read(path):
        with open(path, encoding='utf-8') as stream:
            return yaml.load(stream, Loader=loader)
    return read


def _parse_row(path, n, reps, budget):
    size = os.path.getsize(path)
    pure = _pure_python_reader()
    fast = read_document(path)
    slow = pure(path)
    assert fast == slow, 'the two loaders disagree'
    timing = common.interleaved({'libyaml': lambda: read_document(path),
                                 'pure_python': lambda: pure(path)},
                                reps, numbers={'libyaml': 1, 'pure_python': 1},
                                warmup=False, budget=budget, min_reps=1)
    return {'n': n, 'bytes': size, 'numbers': n * n * 2 + n * min(INPUTS, n) + n,
            'time_s': timing, 'speedup': common.ratio(timing['pure_python'], timing['libyaml']),
            'reps': timing['libyaml']['reps']}


def _command():
    script = shutil.which('qeelgs')
    return [script] if script else [sys.executable, '-m', 'qeelgs_ros.cli.main']


def _run(command):
    def call():
        subprocess.run(command, check=True, stdout=subprocess.DEVNULL, cwd=ROOT)
    return call


def _startup(reps):
    energy = _command() + ['energy', '--params', DRONE, '--p0', '0.7', '--p1', '0.9',
                           '--open-loop']
    imports = [sys.executable, '-c', 'import numpy, scipy.linalg']
    timing = common.interleaved({'qeelgs_energy': _run(energy), 'imports': _run(imports)},
                                reps, numbers={'qeelgs_energy': 1, 'imports': 1})
    return {'time_s': timing, 'ratio': common.ratio(timing['qeelgs_energy'], timing['imports']),
            'command': ' '.join(['qeelgs'] + energy[len(_command()):]).replace(ROOT + os.sep, ''),
            # Without bytecode caching the package's own modules are compiled on every start.
            'no_bytecode_cache': bool(os.environ.get('PYTHONDONTWRITEBYTECODE'))}


def _large_file(path, n, reps):
    """``qeelgs energy`` on the n-state file against one 2n x 2n expm plus the parse."""
    A, _, Sigma = common.stable_system(n, min(INPUTS, n), seed=n)
    block = van_loan_block(A, Sigma, 1.0)

    def floor():
        read_document(path)
        scipy.linalg.expm(block)
    energy = _command() + ['energy', '--params', path, '--p0', '0.5', '--p1', '0.9',
                           '--open-loop']
    timing = common.interleaved({'qeelgs_energy': _run(energy), 'expm_and_parse': floor},
                                reps, numbers={'qeelgs_energy': 1, 'expm_and_parse': 1},
                                warmup=False, min_reps=1)
    return {'n': n, 'time_s': timing,
            'ratio': common.ratio(timing['qeelgs_energy'], timing['expm_and_parse']),
            'command': f'qeelgs energy --params plant_{n}.yaml --p0 0.5 --p1 0.9 --open-loop'}


def run(quick=False, figures=None):
    """Run the section; return the JSON-able record (``summary``, ``targets``, ``table``)."""
    env = common.environment()
    sizes = SIZES[:1] if quick else SIZES
    reps = 3 if quick else 5
    rows = []
    large = None
    with tempfile.TemporaryDirectory(prefix='qeelgs_bench_params_') as directory:
        for n in sizes:
            path = os.path.join(directory, f'plant_{n}.yaml')
            write_plant_file(path, n, seed=n)
            rows.append(_parse_row(path, n, reps if n <= 200 else 2, 20.0 if quick else 240.0))
            if n == LARGE_N:
                large = _large_file(path, n, 2)
    startup = _startup(3 * reps)
    speedups = [row['speedup']['median'] for row in rows]
    targets = [
        common.target('parse_speedup', 'pure-Python loader / read_document parse time, worst n',
                      min(speedups), PARSE_SPEEDUP, 'x', sense='>=',
                      basis='per-repetition ratio, interleaved in the same run'),
        common.target('startup_ratio', 'qeelgs energy (n = 2) / python -c "import numpy, '
                      'scipy.linalg"', startup['ratio']['median'], STARTUP_RATIO, 'x',
                      basis='per-repetition ratio of interleaved subprocesses'),
        common.target('large_file_ratio', f'qeelgs energy (n = {LARGE_N} file) / (one 2n x 2n '
                      'expm + the parse)', large['ratio']['median'] if large else None,
                      LARGE_RATIO, 'x', basis='per-repetition ratio, interleaved in the same run'),
    ]
    table = [{'n': row['n'], 'bytes': row['bytes'],
              'libyaml': common.fmt_summary(row['time_s']['libyaml']),
              'pure Python': common.fmt_summary(row['time_s']['pure_python']),
              'speed-up': common.fmt_ratio(row['speedup'])} for row in rows]
    parses = ', '.join(f"{common.fmt_time(row['time_s']['libyaml']['median'])} (n = {row['n']})"
                       for row in rows)
    summary = f"read_document parse {parses}; start-up ratio {startup['ratio']['median']:.2f}x"
    if large:
        summary += f"; n = {LARGE_N} file {large['ratio']['median']:.2f}x the expm and the parse"
    reps_note = common.reps_text([row['reps'] for row in rows], reps) + ' (parse, interleaved)'
    return {
        'title': TITLE, 'quick': quick, 'environment': env,
        'config': {'sizes': list(sizes), 'inputs': INPUTS, 'libyaml': USES_LIBYAML,
                   'startup_command': startup['command']},
        'parse': rows, 'startup': startup, 'large_file': large, 'targets': targets,
        'summary': summary, 'table': table,
        'reps_note': reps_note, 'figures': [],
    }


def render(section, docs_dir):
    """Markdown lines of this section."""
    startup = section['startup']
    lines = ['Dense random plants written as parameter files (A and Sigma n x n, B n x 3, '
             '17-digit numbers), read by the reader of `qeelgs --params` (libyaml) and by '
             "the same number rules on PyYAML's pure-Python loader, interleaved in one run.",
             '']
    headers = list(section['table'][0])
    lines += common.md_table(headers, [[row[key] for key in headers] for row in section['table']])
    lines += ['', f"Start-up: `{startup['command']}` "
              f"{common.fmt_summary(startup['time_s']['qeelgs_energy'])} against "
              '`python -c "import numpy, scipy.linalg"` '
              f"{common.fmt_summary(startup['time_s']['imports'])}: "
              f"{common.fmt_ratio(startup['ratio'])} (goal <= {STARTUP_RATIO:g}x)."
              + (' PYTHONDONTWRITEBYTECODE was set in this run: the package compiled its '
                 'modules from source on every start (numpy and scipy load their installed '
                 'bytecode).' if startup.get('no_bytecode_cache') else '')]
    large = section.get('large_file')
    if large:
        lines += ['', f"Large file: `{large['command']}` "
                  f"{common.fmt_summary(large['time_s']['qeelgs_energy'])} against one 2n x 2n "
                  'expm of the Van Loan block plus the parse '
                  f"{common.fmt_summary(large['time_s']['expm_and_parse'])}: "
                  f"{common.fmt_ratio(large['ratio'])} (goal <= {LARGE_RATIO:g}x)."]
    return lines


if __name__ == '__main__':
    import json
    record = run(quick='--quick' in sys.argv)
    print(json.dumps(common.clean({key: record[key] for key in ('summary', 'targets', 'table')}),
                     indent=1))
