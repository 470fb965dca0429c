"""
Run one long run of the test suite: ``pytest -m slow`` on its test module, with its options.

The long runs live in the tests (``test/support`` and the ``slow`` test of a
test module); the scripts next to this one only start them.  The options of
a run reach it as one string (``--<run>-args``, registered in
``test/conftest.py``); its summary is printed, and the exit status is 0 when
the run found nothing wrong.
"""

import os
import shlex
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
#: pytest's exit status when it selected no test.
NO_TESTS_RAN = 5


def run_slow(test_module, run, doc, argv=None):
    """
    Run the ``slow`` tests of ``test_module`` (a path under ``test/``) with ``argv``.

    ``run`` names the option ``--<run>-args``; ``doc`` (the script's
    docstring) is printed for ``-h``/``--help``.  Returns pytest's exit status.
    """
    argv = sys.argv[1:] if argv is None else list(argv)
    if {'-h', '--help'} & set(argv):
        print(doc.strip())
        return 0
    command = [sys.executable, '-m', 'pytest', os.path.join('test', test_module), '-m', 'slow',
               '-s', '-q', '-p', 'no:cacheprovider', '-W', 'ignore::DeprecationWarning',
               f'--{run}-args={shlex.join(argv)}']
    status = subprocess.call(command, cwd=ROOT)
    if status == NO_TESTS_RAN:
        print(f'no slow test in test/{test_module}', file=sys.stderr)
    return status
