"""Paths of the repository that tests and tools share."""

import os

#: The repository root (the ``qeelgs_ros`` package folder).
ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
#: The shipped parameter files.
CONFIG = os.path.join(ROOT, 'config')
