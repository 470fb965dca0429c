"""
``make demo`` (``scripts/demo.py``): two at once, and beside another qeelgs node.

Each demo gets its own candidate domains (``QEELGS_DEMO_DOMAIN_ID``, two
disjoint lists), so the two cannot meet: each runs its node, its plant and
its feedback goal, and reports the energy its plant used and the event.  A
demo told to use only a domain where a qeelgs node already serves refuses
with a message instead of driving that node.
"""

import os
import re
import subprocess
import sys

import pytest
from support.paths import ROOT
from support.ros_harness import DRONE, NodeProcess, ros_env, RosClient, STARTUP_TIMEOUT

pytestmark = pytest.mark.ros

DEMO = os.path.join(ROOT, 'scripts', 'demo.py')


def start_demo(domains):
    env = ros_env({'QEELGS_DEMO_DOMAIN_ID': ','.join(str(domain) for domain in domains)})
    return subprocess.Popen([sys.executable, DEMO], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, env=env, cwd=ROOT, text=True)


def test_two_demos_at_once_both_succeed(ros):
    own = int(os.environ['ROS_DOMAIN_ID'])
    lists = [[1 + (own - 1 + offset + 2 * k) % 101 for k in range(4)] for offset in (0, 1)]
    demos = [start_demo(domains) for domains in lists]
    outputs = [demo.communicate(timeout=2 * STARTUP_TIMEOUT)[0] for demo in demos]
    used = []
    for domains, demo, output in zip(lists, demos, outputs):
        assert demo.returncode == 0, output
        used += [d for d in domains if f'ROS_DOMAIN_ID={d} (private)' in output]
        assert 'all equal' in output and 'Traceback' not in output
        assert 'feedback commands == policy(state)' in output
        assert re.search(r'energy used +[0-9.e+-]+ over 10 steps', output), output
        assert re.search(r'event w\^T x\(T\) >= a +(occurred|missed)', output), output
    assert len(used) == 2 and used[0] != used[1]


def test_a_demo_refuses_a_domain_where_a_qeelgs_node_serves(ros):
    process = NodeProcess(DRONE)
    try:
        with RosClient('test_demo_client') as client:
            assert client.wait_ready(), process.stderr()
        demo = start_demo([os.environ['ROS_DOMAIN_ID']])
        output = demo.communicate(timeout=STARTUP_TIMEOUT)[0]
        assert demo.returncode == 1, output
        assert 'already has a qeelgs node (/qeelgs' in output
        assert 'set QEELGS_DEMO_DOMAIN_ID to a free domain' in output
        assert 'Traceback' not in output
    finally:
        process.cleanup()
