"""
Importing the validation package is cheap: neither scipy.stats nor matplotlib is loaded.

The node imports its constants and :func:`validate_quick` from it; the slow
imports wait until a check or a report needs them.  Each import runs in a
fresh interpreter, so that what other tests imported does not count.
"""

import json
import subprocess
import sys

import pytest

SLOW = ('scipy.stats', 'matplotlib')


def _loaded_after(statement):
    """Top-level packages of ``SLOW`` in ``sys.modules`` after ``statement`` in a subprocess."""
    probe = (f'import json, sys\n{statement}\n'
             f'print(json.dumps(sorted({{name for name in sys.modules for slow in {SLOW!r} '
             f'if name == slow or name.startswith(slow + ".")}})))')
    output = subprocess.run([sys.executable, '-c', probe], check=True, capture_output=True,
                            text=True, timeout=120).stdout
    return json.loads(output.strip().splitlines()[-1])


@pytest.mark.parametrize('statement', [
    'import qeelgs_ros.validation',
    'from qeelgs_ros.validation import CHECKS, DEFAULT_PATHS, MAX_PATHS, Stopped, validate_quick',
    'import qeelgs_ros.simulation',
])
def test_package_import_loads_no_slow_module(statement):
    assert _loaded_after(statement) == []


def test_the_probe_sees_a_slow_import():
    """The probe itself can fail: the report module does load matplotlib."""
    assert 'matplotlib' in _loaded_after('import qeelgs_ros.validation.report')
