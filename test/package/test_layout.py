"""
The installed package where the ROS 2 command line looks for it.

``ros2 run PKG EXE`` starts an executable file ``lib/PKG/EXE`` below the prefix
that the ament index names for ``PKG``; ``ros2 launch PKG FILE`` walks the share
directory without following directory symlinks and starts the file it finds;
``get_package_share_directory`` needs the index marker and ``package.xml``.
These tests check that layout in the environment they run in (after ``make
build`` and ``source scripts/env.sh``: the colcon install in ``install/``).
"""

import glob
import os
import subprocess
import sys
import tempfile

from ament_index_python.packages import get_package_prefix, get_package_share_directory
import pytest
from support.paths import ROOT

PACKAGE = 'qeelgs_ros'
EXECUTABLES = ('qeelgs', 'qeelgs_node')


@pytest.fixture(scope='module')
def prefix():
    """Install prefix of qeelgs_ros according to the ament index."""
    return get_package_prefix(PACKAGE)


def test_project_environment_uses_the_colcon_install(prefix):
    """With a project build present, the index names install/qeelgs_ros, not the venv."""
    project_prefix = os.path.join(ROOT, 'install', PACKAGE)
    if not os.path.isdir(project_prefix):
        pytest.skip('no install/ in this checkout (a workspace build installs elsewhere)')
    assert os.path.realpath(prefix) == os.path.realpath(project_prefix)
    venv_share = os.path.join(ROOT, '.venv', 'share', PACKAGE)
    assert not os.path.lexists(venv_share), 'a second copy of the package in the venv'


def test_ament_index_marker_and_package_xml(prefix):
    marker = os.path.join(prefix, 'share', 'ament_index', 'resource_index', 'packages', PACKAGE)
    assert os.path.isfile(marker)
    share = get_package_share_directory(PACKAGE)
    assert os.path.realpath(share) == os.path.realpath(os.path.join(prefix, 'share', PACKAGE))
    assert os.path.isfile(os.path.join(share, 'package.xml'))


@pytest.mark.parametrize('name', EXECUTABLES)
def test_executables_where_ros2_run_looks(prefix, name):
    path = os.path.join(prefix, 'lib', PACKAGE, name)
    assert os.path.isfile(path), f'{path} is missing'
    assert os.access(path, os.X_OK), f'{path} is not executable'


def test_no_directory_symlinks_in_share():
    """ros2launch walks the share directory without following directory links."""
    share = get_package_share_directory(PACKAGE)
    for root, dirs, _files in os.walk(share):
        for name in dirs:
            assert not os.path.islink(os.path.join(root, name)), os.path.join(root, name)


def _walk_files(top):
    # What ros2launch sees: os.walk's defaults, directory links not followed.
    return {name: os.path.join(root, name) for root, _dirs, files in os.walk(top)
            for name in files}


@pytest.mark.parametrize('kind, pattern', [('launch', '*.launch.py'), ('config', '*.yaml')])
def test_share_files_where_ros2_launch_looks(kind, pattern):
    shipped = sorted(glob.glob(os.path.join(ROOT, kind, pattern)))
    assert shipped, f'no {kind} files in the repository'
    found = _walk_files(os.path.join(get_package_share_directory(PACKAGE), kind))
    for source in shipped:
        name = os.path.basename(source)
        assert name in found, f'{kind}/{name} is not installed'
        with open(found[name], 'rb') as installed, open(source, 'rb') as original:
            assert installed.read() == original.read(), f'{kind}/{name} differs from the source'


def _python(code):
    """Run ``code`` in a fresh interpreter outside the repository (no cwd on sys.path)."""
    with tempfile.TemporaryDirectory() as cwd:
        done = subprocess.run([sys.executable, '-c', code], cwd=cwd, capture_output=True,
                              text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return done.stdout.strip()


def test_only_the_library_is_installed():
    """setup.py installs the qeelgs_ros package alone (no bench, no test)."""
    top_level = _python('from importlib.metadata import distribution; '
                        'print(distribution("qeelgs_ros").read_text("top_level.txt"))')
    assert top_level.split() == [PACKAGE]
    assert _python("import importlib.util; print(importlib.util.find_spec('bench'))") == 'None'


def test_installed_code_is_the_working_tree():
    """A symlink install imports the working tree, so edits need no rebuild."""
    project_prefix = os.path.join(ROOT, 'install', PACKAGE)
    if not os.path.isdir(project_prefix):
        pytest.skip('no install/ in this checkout')
    where = _python('import os, qeelgs_ros; print(os.path.realpath(qeelgs_ros.__file__))')
    assert where == os.path.realpath(os.path.join(ROOT, PACKAGE, '__init__.py'))


def test_installed_command_line_runs(prefix):
    done = subprocess.run([os.path.join(prefix, 'lib', PACKAGE, 'qeelgs'), '--help'],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert 'energy' in done.stdout
