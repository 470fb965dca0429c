"""
Per-step increments: the chain KL and the exact response to a continuous input.

Statistical assertions use 5 standard errors (a false alarm about once in
1.7 million runs per assertion); all seeds are fixed, so a run is repeatable.
"""

import math

import numpy as np
import pytest
from qeelgs_ros import simulation as mc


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


def test_noise_root_of_a_singular_covariance_reproduces_it():
    rng = np.random.default_rng(3)
    factor = rng.standard_normal((4, 2))
    cov = factor @ factor.T  # rank 2
    root = mc.noise_root(cov)
    assert root.shape == (4, 4)
    np.testing.assert_allclose(root @ root.T, cov, rtol=0, atol=1e-13 * np.abs(cov).max())
    np.testing.assert_array_equal(mc.noise_root(2.0 * np.eye(3)),
                                  np.linalg.cholesky(2.0 * np.eye(3)))


def test_whitened_drift_of_a_singular_covariance_gives_the_pseudo_inverse_divergence():
    rng = np.random.default_rng(4)
    factor = rng.standard_normal((4, 2))
    cov = factor @ factor.T
    drift = (factor @ rng.standard_normal((2, 5))).T  # rows inside range(cov)
    expected = 0.5 * float(np.einsum('ki,ij,kj->', drift, np.linalg.pinv(cov), drift))
    assert math.isclose(mc.chain_kl(cov, drift), expected, rel_tol=1e-10)
