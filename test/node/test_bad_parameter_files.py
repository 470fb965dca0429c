"""
Bad parameter files given to the node: exit code 2, one error line, no traceback.

``qeelgs_node --ros-args --params-file FILE`` is started as a real subprocess
on each file.  The node checks every file with the reader of ``qeelgs --params``
before rcl reads it, so a file the reader refuses (not UTF-8, binary, not YAML,
too deep, missing, empty) is refused in one ``qeelgs_node: error: params: ...``
line naming the file, in the reader's own words; a readable file that holds
no valid model is refused with the field named.  rcl's own ``[ERROR]`` log
line may precede the node's line; nothing else is printed.
"""

import os
import subprocess

import pytest
from qeelgs_ros.engine import ModelError
from qeelgs_ros.params.parameter_file import check_parameter_file
from support.paths import CONFIG, ROOT
from support.ros_harness import node_command, ros_env, STARTUP_TIMEOUT

pytestmark = pytest.mark.ros

with open(os.path.join(CONFIG, 'drone_altitude.yaml'), encoding='utf-8') as _stream:
    GOOD = _stream.read()

#: name -> (file bytes or None for a path that is not a file, words of the error line).
CASES = {
    'latin1_comment': (('# caf\xe9\n' + GOOD).encode('latin-1'), "'--params-file {path}'"),
    'binary': (bytes(range(256)) * 4, "'--params-file {path}'"),
    'nul_byte': (GOOD.encode() + b'\x00\n', "'--params-file {path}'"),
    'syntax': (b'qeelgs: {ros__parameters: [1\n', "'--params-file {path}'"),
    'root_list': (b'[1, 2]\n', "'--params-file {path}'"),
    'missing': (None, "'--params-file {path}'"),
    'directory': ('directory', "'--params-file {path}'"),
    'empty': (b'', 'system.A: is required'),
    'deep_without_model': (
        ('/**:\n  ros__parameters:\n    x: ' + '[' * 5000 + ']' * 5000 + '\n').encode(),
        'system.A: is required'),
    'wrong_size': (GOOD.replace('x0: [0.0, 0.0]', 'x0: [0.0, 0.0, 0.0]').encode(),
                   'initial_state.x0: expected 2 numbers, got 3'),
    'sigma_too_short': (GOOD.replace('Sigma: [0.25, 0.0,\n              0.0, 0.25]',
                                     'Sigma: [0.25, 0.0, 0.0]').encode(),
                        'system.Sigma: expected 4 numbers (2x2, row-major), got 3'),
}


def _place(directory, name, content):
    """Return the path of case ``name`` in ``directory``, written (or made) as it says."""
    path = directory / f'{name}.yaml'
    if content == 'directory':
        path.mkdir()
    elif content is not None:
        path.write_bytes(content)
    return str(path)


@pytest.fixture(scope='module')
def outcomes(tmp_path_factory):
    """Start one node per case at once; return name -> (path, exit code, stderr)."""
    directory = tmp_path_factory.mktemp('bad_params')
    paths = {name: _place(directory, name, content) for name, (content, _) in CASES.items()}
    started = {name: subprocess.Popen(node_command() + ['--ros-args', '--params-file', path],
                                      stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                      stdin=subprocess.DEVNULL, env=ros_env(), cwd=ROOT)
               for name, path in paths.items()}
    results = {}
    try:
        for name, process in started.items():
            _, stderr = process.communicate(timeout=STARTUP_TIMEOUT)
            results[name] = (paths[name], process.returncode, stderr.decode('utf-8', 'replace'))
    finally:
        for process in started.values():
            if process.poll() is None:
                process.kill()
                process.communicate()
    return results


@pytest.mark.parametrize('name', sorted(CASES))
def test_the_node_refuses_a_bad_file_in_one_line(outcomes, name):
    path, code, stderr = outcomes[name]
    assert code == 2, stderr
    assert 'Traceback' not in stderr, stderr
    lines = stderr.splitlines()
    errors = [line for line in lines if line.startswith('qeelgs_node: error: ')]
    assert len(errors) == 1, stderr
    try:
        check_parameter_file(path)  # what qeelgs --params says of the file itself
    except ModelError as error:
        assert errors[0] == f'qeelgs_node: error: {error}', errors[0]
        assert errors[0].startswith('qeelgs_node: error: params: '), errors[0]
    else:
        assert CASES[name][1].format(path=path) in errors[0], errors[0]
    others = [line for line in lines if line not in errors]
    assert all(line.startswith('[ERROR] ') and '[rcl]' in line for line in others), stderr
