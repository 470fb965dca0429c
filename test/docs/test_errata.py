"""
Checks of the ``docs/errata.md`` items that no other test module covers (items 8 to 10).

Each check computes the stated fact independently (closed forms, scipy) and,
where the engine computes the quantity, compares the engine with it.
"""

import math

import numpy as np
import pytest
from qeelgs_ros.engine import Model, ModelError, Solver
from scipy.special import ndtri


def binary_divergence(p1, p0):
    """``kl(p1 ‖ p0)`` of two Bernoulli laws [nats]."""
    return p1 * math.log(p1 / p0) + (1.0 - p1) * math.log((1.0 - p1) / (1.0 - p0))


def open_loop_minimum(p1, p0):
    """``(Phi^-1(p1) - Phi^-1(p0))^2 / 2``: the open-loop minimum when ``R_T^2 = 1``."""
    return 0.5 * float(ndtri(p1) - ndtri(p0)) ** 2


def test_feedback_floor_is_below_the_open_loop_minimum():
    # dx = u dt + dW on [0, 1]: V_T = W_c = T, so R_T^2 = 1 for w = 1.
    model = Model.create(A=[[0.0]], B=[[1.0]], Sigma=[[1.0]], horizon=1.0, w=[1.0])
    result = Solver(model).min_energy(p1=0.9, p0=0.5)
    assert result.r2 == pytest.approx(1.0, rel=1e-14)
    assert result.e_min == pytest.approx(open_loop_minimum(0.9, 0.5), rel=1e-13)
    assert round(result.e_min, 4) == 0.8212
    assert round(binary_divergence(0.9, 0.5), 4) == 0.3681
    grid = np.linspace(0.01, 0.99, 41)
    for p0 in grid:
        for p1 in grid:
            if p1 != p0:
                assert binary_divergence(p1, p0) < open_loop_minimum(p1, p0), (p1, p0)


def test_rank_of_m_is_decided_by_b():
    # B = I: M = Sigma^-1 is invertible, B M^+ B^T = Sigma, so W_c = V_T and R_T^2 = 1 for any w.
    Sigma = np.diag([1.0, 1e-12])
    model = Model.create(A=-np.eye(2), B=np.eye(2), Sigma=Sigma, horizon=1.0, w=[1.0, 0.0])
    solver = Solver(model)
    np.testing.assert_allclose(solver.cache.horizon(1.0).W, solver.cache.horizon(1.0).V,
                               rtol=1e-10)
    assert solver.snr().r2 == pytest.approx(1.0, rel=1e-10)


def test_pseudo_inverse_is_the_divergence_only_inside_the_range():
    # Force noise on the velocity of the mass-spring-damper, force input: B = G (1/m).
    A = [[0.0, 1.0], [-4.0, -0.5]]
    Sigma = np.array([[0.0, 0.0], [0.0, 0.125]])
    force = np.array([[0.0], [0.5]])
    pseudo = np.linalg.pinv(Sigma)
    assert (force.T @ pseudo @ force)[0, 0] == pytest.approx(2.0, rel=1e-15)  # 1 / q
    model = Model.create(A=A, B=force, Sigma=Sigma, horizon=2.0, w=[1.0, 0.0])
    result = Solver(model).min_energy(p1=0.9, p0=0.3)
    gap = float(ndtri(0.9) - ndtri(0.3))
    # B M^+ B^T = Sigma: R_T^2 = 1 and the energy is the Gaussian divergence gap^2 / 2.
    assert result.r2 == pytest.approx(1.0, rel=1e-13)
    assert result.e_min == pytest.approx(gap * gap / 2.0, rel=1e-13)
    # A position input leaves range(Sigma): the pseudo-inverse prices it at zero.
    position = np.array([[1.0], [0.0]])
    assert (position.T @ pseudo @ position)[0, 0] == 0.0
    with pytest.raises(ModelError, match='range.B. is not inside range.Sigma.'):
        Model.create(A=A, B=position, Sigma=Sigma, horizon=2.0, w=[1.0, 0.0])
    explicit = Model.create(A=A, B=position, Sigma=Sigma, R=[[1.0]], horizon=2.0, w=[1.0, 0.0])
    assert Solver(explicit).min_energy(p1=0.9, p0=0.3).feasible
