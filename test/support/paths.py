"""Paths of the repository that tests and tools share."""

import os

#: The repository root (the ``qeelgs_ros`` package folder).
ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
#: The shipped parameter files.
CONFIG = os.path.join(ROOT, 'config')
#: The folders and files of our own sources (not .venv/ or colcon's build/, install/, log/).
SOURCES = ('qeelgs_ros', 'test', 'bench', 'tools', 'scripts', 'launch', 'setup.py')


def source_paths():
    """Return the absolute paths of :data:`SOURCES` that exist (what the linters check)."""
    return [os.path.join(ROOT, p) for p in SOURCES if os.path.exists(os.path.join(ROOT, p))]
