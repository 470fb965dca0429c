"""
The path simulator: statistics, reproducibility, memory bounds, stopping.

Statistical assertions use 5 standard errors (a false alarm about once in
1.7 million runs per assertion); all seeds are fixed, so a run is repeatable.
"""

import math
import tracemalloc

import numpy as np
import pytest
from qeelgs_ros.engine import Model, Solver
from qeelgs_ros.simulation import montecarlo as mc

SIGMA2 = 0.25
DRONE = {'A': [[0.0, 1.0], [0.0, 0.0]], 'B': [[0.0], [1.0]],
         'Sigma': [[SIGMA2, 0.0], [0.0, SIGMA2]], 'horizon': 1.0, 'w': [1.0, 0.0],
         'sample_time': 0.1}


@pytest.fixture(scope='module')
def drone():
    model = Model.create(**DRONE)
    solver = Solver(model)
    chain = solver.cache.sampled(model.horizon, model.sample_time).chain
    return model, solver, chain


def test_binomial_se_known_case():
    assert mc.binomial_se(30, 100) == pytest.approx(math.sqrt(0.3 * 0.7 / 100), rel=1e-15)
    assert mc.binomial_se(0, 10) == 0.0
    with pytest.raises(ValueError):
        mc.binomial_se(1, 0)


def test_proportion_estimate_is_the_binomial_se(drone):
    _, _, chain = drone
    paths = 3 * mc.block_paths(2) + 1000

    def every_fourth(terminal):
        return np.arange(terminal.shape[0]) % 4 == 0
    result = mc.simulate(chain.A_d, chain.Sigma_d, np.zeros((3, 2)), paths, seed=1,
                         statistics={'quarter': every_fourth})
    estimate = result['quarter']
    assert estimate.kind == 'proportion'
    assert estimate.value == pytest.approx(0.25, abs=1e-12)
    assert estimate.se == pytest.approx(math.sqrt(0.25 * 0.75 / paths), rel=1e-12)
    assert estimate.paths == paths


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
                        histograms={'y': (mc.projection(model.w), edges)}, log_likelihood=True,
                        chunk=chunk)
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


def test_log_likelihood_ratio_estimates_the_chain_kl(drone):
    """Its mean is 1/2 sum d^T Sigma_d^-1 d and its variance twice that (deterministic input)."""
    _, _, chain = drone
    drift = mc.zoh_drift(chain.B_d, np.full((10, 1), 1.5))
    kl = mc.chain_kl(chain.Sigma_d, drift)
    white = np.linalg.solve(np.linalg.cholesky(chain.Sigma_d), drift.T)
    assert kl == pytest.approx(0.5 * float(np.sum(white ** 2)), rel=1e-12)
    paths = 50_000
    result = mc.simulate(chain.A_d, chain.Sigma_d, drift, paths, seed=4, log_likelihood=True)
    llr = result[mc.LOG_LIKELIHOOD_RATIO]
    assert result.chain_kl == pytest.approx(kl, rel=1e-14)
    assert abs(llr.z(kl)) < 5
    assert llr.se == pytest.approx(math.sqrt(2.0 * kl / paths), rel=0.03)


def test_continuous_drift_is_exact_for_a_linear_input(drone):
    """Simpson's rule is exact for the drone's matched filter (linear in t)."""
    model, solver, _ = drone
    control = solver.matched_filter(p1=0.9, p0=0.7)
    for steps in (7, 64):
        chain = solver.cache.sampled(model.horizon, model.horizon / steps).chain
        drift = mc.continuous_drift(control.at, model.A, model.B, chain.A_d, model.horizon, steps)
        shift = float(model.w @ mc.mean_shift(chain.A_d, drift))
        assert shift == pytest.approx(control.shift, rel=1e-12)


def test_indicators():
    points = np.array([[0.0, 0.0], [1.0, 0.0], [2.5, 0.0], [0.0, 3.0]])
    w = np.array([1.0, 0.0])
    assert mc.halfspace(w, 1.0)(points).tolist() == [False, True, True, False]
    assert mc.interval(w, 0.5, 2.0)(points).tolist() == [False, True, False, False]
    assert mc.interval(w, 0.5, 2.0, complement=True)(points).tolist() == [True, False, True, True]
    factor = np.diag([1.0, 2.0])
    inside = mc.ellipsoid(np.zeros(2), factor, 1.5)(points).tolist()
    assert inside == [True, True, False, True]
    assert mc.ellipsoid(np.zeros(2), factor, 1.5, complement=True)(points).tolist() == [
        False, False, True, False]


def test_histogram_counts_every_path(drone):
    model, _, chain = drone
    edges = np.linspace(-0.5, 0.5, 11)
    result = mc.simulate(chain.A_d, chain.Sigma_d, np.zeros((10, 2)), 20_000, seed=5,
                         histograms={'y': (mc.projection(model.w), edges)})
    histogram = result.histograms['y']
    assert histogram.total == 20_000
    assert histogram.below > 0 and histogram.above > 0
    assert np.all(np.diff(histogram.edges) > 0)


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
