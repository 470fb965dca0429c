"""
Start-up of ``qeelgs``: one subcommand module per command line, complete help, one BLAS thread.

The parser of a named subcommand registers only that subcommand's module; these
tests hold it to the parser of every subcommand (same choices, same help text
for every subcommand and every kind of ``qeelgs query``) and check what an
``energy`` query leaves unimported.
"""

import json
import os
import subprocess
import sys

from offline_runs import DRONE
import pytest

from qeelgs_ros.cli.main import build_parser, COMMAND_MODULES, main

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
#: Modules an open-loop ``qeelgs energy`` has no use for.
UNUSED_BY_ENERGY = ('qeelgs_ros.cli.validate', 'qeelgs_ros.cli.query', 'qeelgs_ros.cli.actions',
                    'qeelgs_ros.cli.closed_loop', 'qeelgs_ros.simulation',
                    'qeelgs_ros.validation.continuous', 'scipy.stats', 'rclpy', 'matplotlib')


def _subparsers(parser):
    """Return the name -> parser map of a parser's subcommands."""
    action = next(action for action in parser._actions if action.dest in ('command', 'kind'))
    return action.choices


def _helps(parser, prefix=()):
    """Return the help text of a parser and of every subcommand below it, by command path."""
    helps = {prefix: parser.format_help()}
    try:
        children = _subparsers(parser)
    except StopIteration:
        return helps
    for name, child in children.items():
        helps.update(_helps(child, prefix + (name,)))
    return helps


def test_the_command_table_names_every_subcommand():
    assert set(_subparsers(build_parser())) == set(COMMAND_MODULES)


@pytest.mark.parametrize('command', sorted(COMMAND_MODULES))
def test_a_named_command_gets_the_help_of_the_full_parser(command):
    full = _helps(build_parser())
    own = _helps(build_parser(command))
    paths = [path for path in full if path[:1] == (command,)]
    assert paths
    for path in paths:
        assert own[path] == full[path], path


def test_help_and_unknown_commands_get_every_subcommand(capsys):
    with pytest.raises(SystemExit) as stop:
        main(['--help'])
    assert stop.value.code == 0
    listing = capsys.readouterr().out
    assert all(command in listing for command in COMMAND_MODULES)
    with pytest.raises(SystemExit) as stop:
        main(['bogus'])
    assert stop.value.code == 2
    error = capsys.readouterr().err
    assert "invalid choice: 'bogus'" in error
    assert all(repr(command) in error for command in COMMAND_MODULES)


def _run(code, **env):
    environment = {key: value for key, value in os.environ.items()
                   if key not in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS')}
    environment.update(env)
    done = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=120, cwd=ROOT, env=environment)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


ENERGY = f"""
import io, json, os, sys
from qeelgs_ros.cli.main import main
out = sys.stdout
sys.stdout = io.StringIO()
code = main(['energy', '--params', {DRONE!r}, '--p0', '0.7', '--p1', '0.9', '--open-loop',
             '--json'])
answer = json.loads(sys.stdout.getvalue())
sys.stdout = out
print(json.dumps({{'code': code, 'feasible': answer['feasible'],
                  'loaded': [name for name in {UNUSED_BY_ENERGY!r} if name in sys.modules],
                  'threads': os.environ.get('OPENBLAS_NUM_THREADS')}}))
"""


def test_an_energy_query_loads_only_what_it_uses():
    report = _run(ENERGY)
    assert report['code'] == 0 and report['feasible'] is True
    assert report['loaded'] == []
    # Set before numpy loaded: OpenBLAS started without worker threads.
    assert report['threads'] == '1'


def test_an_explicit_thread_count_is_kept():
    assert _run(ENERGY, OMP_NUM_THREADS='2')['threads'] is None
    assert _run(ENERGY, OPENBLAS_NUM_THREADS='3')['threads'] == '3'


def test_the_engine_package_loads_numpy_on_first_use_only():
    report = _run('import json, sys\n'
                  'from qeelgs_ros.engine import ModelError\n'
                  'before = "numpy" in sys.modules\n'
                  'from qeelgs_ros.engine import Solver, Model, GramianCache, solver_for\n'
                  'import qeelgs_ros.engine as engine\n'
                  'print(json.dumps({"before": before, "after": "numpy" in sys.modules,\n'
                  '                  "names": sorted(set(engine.__all__) - set(dir(engine)))}))')
    assert report == {'before': False, 'after': True, 'names': []}
