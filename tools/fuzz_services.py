#!/usr/bin/env python3
"""
Send the node's services random and hostile requests; check every answer against the engine.

    python tools/fuzz_services.py                       # 10,000 requests, drone
    python tools/fuzz_services.py --config config/planar_base.yaml --seed 2
    python tools/fuzz_services.py --requests 500 --seed 7

Options: --requests N (10000), --config FILE (config/drone_altitude.yaml),
--goal-rate R (0.01 ExecutePlan goals per request), --huge-rate R (0.02),
--states N (300 hostile ~/state messages), --seed N (1), --timeout S (30),
--max-seconds S (1800).  The run and its checks: test/support/fuzz.py.
"""

import sys

from long_run import run_slow

if __name__ == '__main__':
    sys.exit(run_slow('robustness/test_fuzz_services.py', 'fuzz', __doc__))
