"""
A ROS 2 workspace built as the README's section "In a ROS 2 workspace" says.

The repository is copied into ``<ws>/src/qeelgs_ros`` and the README's
``colcon build`` line runs there with the venv's colcon against the venv's
ament prefix (plus the CMake arguments the Makefile passes for this Python).
The workspace lives in ``build/test_workspace/`` and is rebuilt incrementally
by each run, as a developer's workspace would be (``make clean`` removes it).
The installed ``lib/qeelgs_ros/qeelgs_node`` then answers a service call, and
``colcon test`` runs a subset of the tests and reports their count.
"""

import math
import os
import re
import shutil
import signal
import statistics
import subprocess
import sys

import pytest
from support.paths import ROOT

pytestmark = pytest.mark.ros

README = os.path.join(ROOT, 'README.md')
WORKSPACE = os.path.join(ROOT, 'build', 'test_workspace')
SOURCE = os.path.join(WORKSPACE, 'src', 'qeelgs_ros')
#: Not part of a clone: the project's own build products, venvs, caches and outputs.
NOT_COPIED = {'.git', '.venv', '.venv-jazzy', 'build', 'install', 'log', 'reports',
              '.pytest_cache', '.hypothesis'}
#: Path-like variables from which the project's own build/ and install/ are removed.
PATH_VARIABLES = ('PATH', 'PYTHONPATH', 'AMENT_PREFIX_PATH', 'CMAKE_PREFIX_PATH',
                  'LD_LIBRARY_PATH', 'COLCON_PREFIX_PATH')
BUILD_TIMEOUT = 900


def workspace_commands():
    """Return the shell lines of the README's workspace section (its first bash block)."""
    with open(README, encoding='utf-8') as stream:
        text = stream.read()
    section = re.search(r'^## In a ROS 2 workspace\n(.*?)(?=^## )', text, re.S | re.M)
    assert section, 'README has no section "In a ROS 2 workspace"'
    block = re.search(r'```bash\n(.*?)```', section.group(1), re.S)
    assert block, 'the workspace section has no bash block'
    return [line.split('#')[0].strip() for line in block.group(1).splitlines()
            if line.split('#')[0].strip()]


def documented(prefix):
    """Return the one documented command that starts with ``prefix``."""
    lines = [line for line in workspace_commands() if line.startswith(prefix)]
    assert len(lines) == 1, f'expected one "{prefix}" line in the README, got {lines}'
    return lines[0]


def base_environment():
    """Return this environment (the venv) without the project's own build and install."""
    own = (os.path.join(ROOT, 'install'), os.path.join(ROOT, 'build'))
    env = dict(os.environ)
    for name in PATH_VARIABLES:
        kept = [entry for entry in env.get(name, '').split(os.pathsep)
                if entry and not entry.startswith(own)]
        env[name] = os.pathsep.join(kept)
    venv = os.path.join(ROOT, '.venv')
    env['VIRTUAL_ENV'] = venv
    env['PATH'] = os.path.join(venv, 'bin') + os.pathsep + env['PATH']
    for name in ('AMENT_PREFIX_PATH', 'CMAKE_PREFIX_PATH'):
        if venv not in env[name].split(os.pathsep):
            env[name] = venv + (os.pathsep + env[name] if env[name] else '')
    return env


def copy_repository():
    """Put a fresh copy of the repository's files into the workspace's src/."""
    def ignore(directory, names):
        return [name for name in names
                if (os.path.samefile(directory, ROOT) and name in NOT_COPIED)
                or name == '__pycache__']
    shutil.rmtree(SOURCE, ignore_errors=True)
    # copy2 keeps modification times, so colcon rebuilds only what changed.
    shutil.copytree(ROOT, SOURCE, ignore=ignore, symlinks=True)


def run_in_workspace(command, env, timeout=BUILD_TIMEOUT):
    done = subprocess.run(['bash', '-c', command], cwd=WORKSPACE, env=env, timeout=timeout,
                          stdin=subprocess.DEVNULL, capture_output=True, text=True)
    assert done.returncode == 0, f'{command}\n{done.stdout[-4000:]}\n{done.stderr[-4000:]}'
    return done.stdout


@pytest.fixture(scope='session')
def workspace():
    """Build the workspace with the README's colcon line; return its environment."""
    build = documented('colcon build')
    # The venv's CMake must use this interpreter (as the Makefile does); tests are off.
    build += f' --cmake-args -DPython3_EXECUTABLE={sys.executable} -DBUILD_TESTING=OFF'
    copy_repository()
    env = base_environment()
    run_in_workspace(build, env)
    source = documented('source')
    assert source == 'source install/setup.bash'
    dump = run_in_workspace(f'{source} && env -0', env, timeout=120)
    return dict(item.split('=', 1) for item in dump.split('\0') if '=' in item)


def test_both_packages_come_from_the_workspace(workspace):
    code = ('import os, qeelgs_interfaces, qeelgs_ros; '
            'print(os.path.realpath(qeelgs_interfaces.__file__)); '
            'print(os.path.realpath(qeelgs_ros.__file__))')
    done = subprocess.run([sys.executable, '-c', code], cwd=WORKSPACE, env=workspace,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    interfaces, library = done.stdout.split()
    assert interfaces.startswith(os.path.join(WORKSPACE, 'install', 'qeelgs_interfaces'))
    assert library.startswith(os.path.join(WORKSPACE, 'install', 'qeelgs_ros'))


def test_installed_node_answers_a_service_call(workspace, ros):
    from qeelgs_interfaces.srv import ComputeMinEnergy
    from qeelgs_ros.engine import Solver
    from qeelgs_ros.params import load_model
    from support.ros_harness import LOG_ALARMS, RosClient, ros_env, TIMEOUT

    prefix = os.path.join(WORKSPACE, 'install', 'qeelgs_ros')
    params = os.path.join(prefix, 'share', 'qeelgs_ros', 'config', 'drone_altitude.yaml')
    command = [os.path.join(prefix, 'lib', 'qeelgs_ros', 'qeelgs_node'),
               '--ros-args', '--params-file', params]
    log = os.path.join(WORKSPACE, 'node_stderr.txt')
    with open(log, 'wb') as stderr:
        node = subprocess.Popen(command, env=ros_env(workspace), cwd=WORKSPACE,
                                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                stderr=stderr)
    try:
        with RosClient('qeelgs_workspace_client') as client:
            assert client.wait_answering(), 'the workspace node never answered'
            answer = client.call(ComputeMinEnergy, 'compute_min_energy',
                                 ComputeMinEnergy.Request(p0=0.7, p1=0.9))
    finally:
        node.send_signal(signal.SIGINT)
        code = node.wait(TIMEOUT)
    with open(log, encoding='utf-8', errors='replace') as stream:
        output = stream.read()
    assert code == 0, output
    assert not [word for word in LOG_ALARMS if word in output], output
    assert answer.success, answer.message
    # The quantile-energy equality with the node's own r2 ...
    gap = statistics.NormalDist().inv_cdf(0.9) - statistics.NormalDist().inv_cdf(0.7)
    assert math.isclose(answer.e_min, gap ** 2 / (2 * answer.r2), rel_tol=1e-12)
    # ... and the same numbers as this checkout's engine on the same file.
    expected = Solver(load_model(params)).min_energy(0.9, p0=0.7)
    assert math.isclose(answer.r2, expected.r2, rel_tol=1e-12)
    assert math.isclose(answer.e_min, expected.e_min, rel_tol=1e-12)


def test_colcon_test_runs_the_tests(workspace):
    """``colcon test`` finds pytest (test dependency declared) and reports a count."""
    run_in_workspace('colcon test --packages-select qeelgs_ros '
                     '--pytest-args test/params -p no:cacheprovider', workspace)
    summary = run_in_workspace('colcon test-result --test-result-base build/qeelgs_ros',
                               workspace, timeout=120)
    match = re.search(r'(\d+) tests, (\d+) errors, (\d+) failures', summary)
    assert match, summary
    tests, errors, failures = (int(group) for group in match.groups())
    assert tests > 1 and errors == 0 and failures == 0, summary
