#!/usr/bin/env python3
"""
Monte Carlo throughput: simulated paths per second of the exact sampled chain.

The workload is the plan simulation of validation check 1 on the paper's
drone plant (n = 2, m = 1, dt = T/100, so 100 steps): the optimal ZOH plan
for p0 = 0.7 -> p1 = 0.9, the halfspace indicator at ``X_T`` and the Girsanov
log-likelihood ratio accumulated per step.  Target: 10^6 paths x 100 steps in
under 10 s.  Timings are medians with min-max over repetitions (after a
warm-up run with a tenth of the paths).  Peak memory is traced with
``tracemalloc`` for a run of 10^7 paths (10^6 in quick mode) with 2 steps:
the chunking keeps it independent of the number of paths.

Usage::

    python bench/bench_montecarlo.py [--quick]

or through ``bench/run_all.py``, which calls :func:`run`.
"""

import argparse
import json
import os
import sys
import time
import tracemalloc

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

from bench import common  # noqa: E402  (the repository root is put on the path first)
from qeelgs_ros import simulation  # noqa: E402
from qeelgs_ros.engine import Model, Solver  # noqa: E402
from qeelgs_ros.validation import prepare  # noqa: E402

#: Paths, steps and repetitions of the timed runs (full, quick).
PATHS = (10**6, 10**5)
STEPS = 100
REPS = (5, 3)
#: Paths of the peak-memory run (full, quick).
MEMORY_PATHS = (10**7, 10**6)
TARGET_TIME = 10.0
TARGET_MEMORY_MB = 1024.0


def drone_setup(steps=STEPS):
    """Return the validation setup of the drone example with ``T / steps`` sampling."""
    model = Model.create(A=[[0.0, 1.0], [0.0, 0.0]], B=[[0.0], [1.0]],
                         Sigma=[[0.25, 0.0], [0.0, 0.25]], horizon=1.0, w=[1.0, 0.0],
                         sample_time=1.0 / steps)
    return prepare(Solver(model), p1=0.9, p0=0.7)


def _simulation(setup, paths, log_likelihood=True, seed=0, steps=None):
    model = setup.model
    plan = setup.solver.plan(**setup.probabilities)
    inputs = plan.u if steps is None else plan.u[:steps]
    statistics = {'event': simulation.halfspace(model.w, model.threshold)}
    chain = setup.chain

    def simulate():
        return simulation.simulate_zoh(chain, inputs, paths, seed=seed, statistics=statistics,
                                       log_likelihood=log_likelihood)
    return simulate


def _timed(fn, reps, warmup):
    warmup()
    samples = []
    for _ in range(reps):
        start = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - start)
    return common.summarize(samples)


def peak_memory_mb(setup, paths):
    """Return the traced peak memory [MB] of a simulation of ``paths`` paths with 2 steps."""
    simulate = _simulation(setup, paths, steps=2)
    tracemalloc.start()
    try:
        simulate()
        return tracemalloc.get_traced_memory()[1] / 2**20
    finally:
        tracemalloc.stop()


def chunk_independent(setup, paths=50_000):
    """Return whether one block per chunk gives the default chunking's numbers bit for bit."""
    model, chain = setup.model, setup.chain
    inputs = setup.solver.plan(**setup.probabilities).u
    statistics = {'event': simulation.halfspace(model.w, model.threshold)}
    runs = [simulation.simulate_zoh(chain, inputs, paths, seed=3, statistics=statistics,
                                    log_likelihood=True, chunk=chunk)
            for chunk in (None, simulation.block_paths(model.state_dim))]
    return runs[0].estimates == runs[1].estimates


def run(quick=False):
    """
    Measure paths per second for paths x 100 steps, n = 2, and the peak memory.

    Parameters
    ----------
    quick : bool
        10^5 paths and 3 repetitions instead of 10^6 and 5; the time target
        (stated for 10^6 paths) then reads NOT MEASURED.

    Returns
    -------
    dict
        ``summary``, ``targets``, ``rows`` (one per variant), ``time_s`` and
        ``paths_per_s`` (median, min, max over repetitions), ``peak_memory_mb``,
        ``chunk_paths``, ``block_paths``, ``chunk_independent``.

    """
    index = 1 if quick else 0
    paths, reps = PATHS[index], REPS[index]
    setup = drone_setup()
    rows = []
    results = {}
    for label, log_likelihood in (('event + log-likelihood ratio', True), ('event only', False)):
        # A tenth of the paths warms up caches and allocators before timing.
        timing = _timed(_simulation(setup, paths, log_likelihood), reps,
                        _simulation(setup, paths // 10, log_likelihood))
        rate = common.summarize([paths / t for t in timing['samples']])
        results[label] = (timing, rate)
        rows.append({'variant': label, 'paths': paths, 'steps': STEPS, 'n': 2,
                     'time_median_s': timing['median'], 'time_min_s': timing['min'],
                     'time_max_s': timing['max'], 'paths_per_s_median': rate['median'],
                     'paths_per_s_min': rate['min'], 'paths_per_s_max': rate['max']})
    timing, rate = results['event + log-likelihood ratio']
    memory_paths = MEMORY_PATHS[index]
    memory = peak_memory_mb(setup, memory_paths)
    measured_time = None if quick else timing['median']
    targets = [
        common.target('time_1e6', f'{PATHS[0]:.0e} paths x {STEPS} steps, n = 2', measured_time,
                      TARGET_TIME, 's', '<=', f'median of {reps} repetitions'),
        common.target('memory', f'peak memory, {memory_paths:.0e} paths', memory,
                      TARGET_MEMORY_MB, 'MB', '<=', 'tracemalloc peak of one run'),
    ]
    summary = (f'{paths} paths x {STEPS} steps (n = 2, with the log-likelihood ratio): '
               f'{timing["median"]:.3g} s median ({timing["min"]:.3g}-{timing["max"]:.3g} s), '
               f'{rate["median"]:.3g} paths/s; peak memory {memory:.1f} MB for '
               f'{memory_paths} paths.')
    return {
        'summary': summary, 'targets': targets, 'rows': rows, 'time_s': timing,
        'paths_per_s': rate, 'paths': paths, 'steps': STEPS, 'reps': reps,
        'peak_memory_mb': memory, 'memory_paths': memory_paths,
        'chunk_paths': simulation.chunk_paths(2, 2), 'block_paths': simulation.block_paths(2),
        'chunk_independent': chunk_independent(setup), 'quick': quick,
    }


def main(argv=None):
    """Run the benchmark and print its result as JSON."""
    parser = argparse.ArgumentParser(description='Monte Carlo throughput benchmark.')
    parser.add_argument('--quick', action='store_true', help='10^5 paths, 3 repetitions')
    args = parser.parse_args(argv)
    result = run(quick=args.quick)
    print(result['summary'])
    print(json.dumps({key: value for key, value in result.items() if key != 'summary'},
                     indent=1, default=float))
    return 0


if __name__ == '__main__':
    sys.exit(main())
