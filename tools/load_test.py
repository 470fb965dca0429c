#!/usr/bin/env python3
"""
Load the node with concurrent clients while a plan streams and the model is switched.

    python tools/load_test.py                             # 8 clients x 1,000 requests
    python tools/load_test.py --client-depth 0            # ROS default client QoS
    python tools/load_test.py --clients 16 --requests 300

Options: --clients N (8 processes), --requests N (1000 per client), --dt S
(0.01), --stream-seconds S (600), --switch-period S (0.05), --threads
(clients as threads), --client-depth N (100; 0: ROS defaults), --seed N (1),
--timeout S (30), --max-seconds S (900).  The run and its checks:
test/support/load.py.
"""

import sys

from long_run import run_slow

if __name__ == '__main__':
    sys.exit(run_slow('robustness/test_load.py', 'load', __doc__))
