#!/usr/bin/env python3
"""
Sweep the numerical edge cases of the engine and print what held.

    python tools/edge_cases.py                  # full sweep (a few minutes)
    python tools/edge_cases.py --quick          # fewer sizes and seeds
    python tools/edge_cases.py --only stiff     # the classes whose name contains a word

The sweep (test/support/edge_sweep.py) checks every case against the
references of test/engine/test_numerical_edges.py; the exit status is 1 when
any engine row has a NaN/inf or a wrong answer.
"""

import sys

from long_run import run_slow

if __name__ == '__main__':
    sys.exit(run_slow('engine/test_numerical_edges.py', 'edge', __doc__))
