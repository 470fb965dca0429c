#!/usr/bin/env python3
"""
Random sequences of valid and invalid parameter updates; the node must never serve a mix.

    python tools/parameter_faults.py                          # 300 sequences of 8 updates
    python tools/parameter_faults.py --sequences 20 --seed 4
    python tools/parameter_faults.py --seed 1 --only 37       # one sequence again

Options: --sequences N (300), --length N (8 updates after each reset),
--only I (one sequence), --seed N (1), --timeout S (30), --max-seconds S
(1800).  The run and its checks: test/support/faults.py.
"""

import sys

from long_run import run_slow

if __name__ == '__main__':
    sys.exit(run_slow('robustness/test_parameter_faults.py', 'faults', __doc__))
