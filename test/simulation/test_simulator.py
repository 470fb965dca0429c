"""
The path simulator: terminal law, reproducibility, memory bounds, stopping.

Statistical assertions use 5 standard errors (a false alarm about once in
1.7 million runs per assertion); all seeds are fixed, so a run is repeatable.
"""

import tracemalloc

import numpy as np
import pytest
from qeelgs_ros import simulation as mc


def test_terminal_mean_and_variance(drone):
    """The chain's terminal law is N(sum A^(N-1-k) d_k, V_T) with the engine's V_T."""
    model, solver, chain = drone
    drift = mc.zoh_drift(chain.B_d, np.linspace(-1.0, 2.0, 10)[:, None])
    mean = mc.mean_shift(chain.A_d, drift)
    V = solver.cache.horizon(model.horizon).V
    statistics = {'x1': lambda x: x[:, 0], 'x2': lambda x: x[:, 1],
                  'v11': lambda x: (x[:, 0] - mean[0]) ** 2,
                  'v12': lambda x: (x[:, 0] - mean[0]) * (x[:, 1] - mean[1])}
    result = mc.simulate(chain.A_d, chain.Sigma_d, drift, 100_000, seed=2, statistics=statistics)
    for name, expected in (('x1', mean[0]), ('x2', mean[1]), ('v11', V[0, 0]),
                           ('v12', V[0, 1])):
        estimate = result[name]
        assert estimate.kind == 'mean'
        assert abs(estimate.z(expected)) < 5, (name, estimate, expected)


def test_random_initial_state_adds_its_covariance(drone):
    model, solver, chain = drone
    P0 = np.array([[0.3, 0.1], [0.1, 0.2]])
    x0 = np.array([0.5, -1.0])
    grams = solver.cache.horizon(model.horizon)
    psi = grams.transition
    expected_mean = psi @ x0
    expected_var = float(model.w @ (grams.V + psi @ P0 @ psi.T) @ model.w)
    statistics = {'y': lambda x: x @ model.w,
                  'var': lambda x: (x @ model.w - expected_mean[0]) ** 2}
    result = mc.simulate(chain.A_d, chain.Sigma_d, np.zeros((10, 2)), 100_000, seed=3,
                         statistics=statistics, x0=x0, P0=P0)
    assert abs(result['y'].z(expected_mean[0])) < 5
    assert abs(result['var'].z(expected_var)) < 5


def test_same_seed_same_numbers_whatever_the_chunking(drone):
    model, _, chain = drone
    block = mc.block_paths(2)
    paths = 4 * block + 777  # a partial last block
    drift = mc.zoh_drift(chain.B_d, np.ones((10, 1)))
    statistics = {'event': mc.halfspace(model.w, 0.1), 'y': mc.projection(model.w)}
    edges = np.linspace(-3, 3, 31)
    runs = [mc.simulate(chain.A_d, chain.Sigma_d, drift, paths, seed=7, statistics=statistics,
                        histograms={'y': mc.HistogramRequest(mc.projection(model.w), edges)},
                        log_likelihood=True, chunk=chunk)
            for chunk in (None, block, 3 * block, 1)]
    for other in runs[1:]:
        assert other.estimates == runs[0].estimates
        assert np.array_equal(other.histograms['y'].counts, runs[0].histograms['y'].counts)
    different = mc.simulate(chain.A_d, chain.Sigma_d, drift, paths, seed=8,
                            statistics=statistics)
    assert different['event'].value != runs[0]['event'].value


def test_seed_sequence_and_integer_seed_agree(drone):
    _, _, chain = drone
    drift = np.zeros((5, 2))
    statistics = {'x': lambda x: x[:, 0]}
    a = mc.simulate(chain.A_d, chain.Sigma_d, drift, 5000, seed=11, statistics=statistics)
    b = mc.simulate(chain.A_d, chain.Sigma_d, drift, 5000, seed=np.random.SeedSequence(11),
                    statistics=statistics)
    assert a.estimates == b.estimates


def test_chunk_size_bounds_memory():
    for n in (1, 2, 3, 10, 100, 2000):
        block = mc.block_paths(n)
        assert block & (block - 1) == 0
        assert mc.MIN_BLOCK_PATHS <= block <= mc.MAX_BLOCK_PATHS
        chunk = mc.chunk_paths(n, 2)
        assert chunk % block == 0 and chunk >= block
        per_path = mc.bytes_per_path(n, 2)
        assert chunk * per_path <= max(mc.CHUNK_BYTES, block * per_path)
    # 10^7 paths of n = 2 need one chunk's memory, far below 1 GB.
    assert mc.chunk_paths(2) * mc.bytes_per_path(2, 2) < 64 << 20


def test_peak_memory_does_not_grow_with_paths(drone):
    model, _, chain = drone
    drift = np.zeros((2, 2))
    statistics = {'event': mc.halfspace(model.w, 0.0)}
    peaks = []
    for paths in (200_000, 1_000_000):
        tracemalloc.start()
        mc.simulate(chain.A_d, chain.Sigma_d, drift, paths, seed=6, statistics=statistics,
                    log_likelihood=True)
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
    assert max(peaks) < 4 * mc.CHUNK_BYTES
    assert peaks[1] < 1.5 * peaks[0] + (1 << 20)


def test_progress_and_stop(drone):
    model, _, chain = drone
    block = mc.block_paths(2)
    calls = []
    result = mc.simulate(chain.A_d, chain.Sigma_d, np.zeros((3, 2)), 3 * block, seed=9,
                         statistics={'event': mc.halfspace(model.w, 0.0)}, chunk=block,
                         progress=lambda *args: calls.append(args))
    fractions = [call[0] for call in calls]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0 and len(fractions) == 3
    assert calls[-1][1] == result['event'].value and calls[-1][2] == result['event'].se
    assert result.complete and result.paths == 3 * block

    asked = []

    def stop_after_first():
        asked.append(True)
        return len(asked) > 1
    with pytest.raises(mc.Stopped) as info:
        mc.simulate(chain.A_d, chain.Sigma_d, np.zeros((3, 2)), 3 * block, seed=9,
                    statistics={'event': mc.halfspace(model.w, 0.0)}, chunk=block,
                    should_stop=stop_after_first)
    partial = info.value.partial
    assert not partial.complete
    assert partial.paths == block and partial.requested == 3 * block
    assert partial['event'].value == calls[0][1]


def test_bad_arguments(drone):
    _, _, chain = drone
    with pytest.raises(ValueError):
        mc.simulate(chain.A_d, chain.Sigma_d, np.zeros((3, 2)), 0)
