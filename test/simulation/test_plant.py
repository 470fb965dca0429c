"""
The simulated plant: its chain, its law after N steps, the held command, reproducibility.

The mean and covariance of the state after N steps are checked against the
closed forms ``A_d^N x0 + sum_j A_d^(N-1-j) B_d u_j`` and
``A_d^N P0 A_d^(N T) + sum_j A_d^j Sigma_d A_d^(j T)``, summed here step by
step, by Monte Carlo over many independent plants (5 standard errors; seeds
fixed, so a run is repeatable).
"""

import math

import numpy as np
import pytest
from qeelgs_ros.engine import Model, ModelError
from qeelgs_ros.params import load_model
from qeelgs_ros.simulation.plant import ZohPlant
import scipy.stats
from support.paths import CONFIG

PATHS = 40_000


def planar():
    return load_model(f'{CONFIG}/planar_base.yaml')


def closed_form_law(plant, commands):
    """Mean and covariance of x_N from the chain, by the sums of the module docstring."""
    model, chain = plant.model, plant.chain
    mean = np.array(model.x0, dtype=float)
    covariance = np.zeros((model.state_dim,) * 2) if model.P0 is None else np.array(model.P0)
    for u in commands:
        mean = chain.A_d @ mean + chain.B_d @ u
        covariance = chain.A_d @ covariance @ chain.A_d.T + chain.Sigma_d
    return mean, covariance


def test_chain_of_the_double_integrator_in_closed_form(drone):
    model, _, _ = drone
    plant = ZohPlant(model)
    dt, s2 = 0.1, 0.25
    assert plant.steps == 10 and plant.sample_time == pytest.approx(dt, rel=1e-15)
    np.testing.assert_allclose(plant.chain.A_d, [[1.0, dt], [0.0, 1.0]], rtol=1e-14, atol=1e-16)
    np.testing.assert_allclose(plant.chain.B_d, [[dt * dt / 2], [dt]], rtol=1e-13)
    np.testing.assert_allclose(plant.chain.Sigma_d,
                               s2 * np.array([[dt + dt ** 3 / 3, dt * dt / 2],
                                              [dt * dt / 2, dt]]), rtol=1e-13)


def test_the_chain_is_the_one_the_solver_plans_on():
    model = planar()
    plant = ZohPlant(model)
    from qeelgs_ros.engine import Solver
    chain = Solver(model).cache.sampled(model.horizon, model.sample_time).chain
    for name in ('A_d', 'B_d', 'Sigma_d'):
        assert np.array_equal(getattr(plant.chain, name), getattr(chain, name)), name


@pytest.mark.parametrize('case', ['drone', 'planar'])
def test_mean_and_covariance_after_n_steps(drone, case):
    model = drone[0].replace(x0=[0.3, -0.2]) if case == 'drone' else planar()
    rng = np.random.default_rng(11)
    plants = ZohPlant(model, seed=5, paths=PATHS)
    commands = rng.normal(size=(plants.steps, model.input_dim))
    for u in commands:
        plants.hold(u)
        plants.advance()
    mean, covariance = closed_form_law(plants, commands)
    x = plants.state
    assert x.shape == (PATHS, model.state_dim)
    centered = x - mean
    z_mean = centered.mean(axis=0) / (centered.std(axis=0, ddof=1) / math.sqrt(PATHS))
    assert np.abs(z_mean).max() < 5, z_mean
    for i in range(model.state_dim):
        for j in range(i + 1):
            product = centered[:, i] * centered[:, j]
            se = product.std(ddof=1) / math.sqrt(PATHS)
            assert abs(product.mean() - covariance[i, j]) < 5 * se, (i, j)
    # The terminal event's frequency against its Gaussian probability.
    y = model.w @ mean - model.threshold
    p = scipy.stats.norm.sf(-y / math.sqrt(model.w @ covariance @ model.w))
    hits = plants.event_occurred()
    assert hits.shape == (PATHS,)
    assert abs(hits.mean() - p) < 5 * math.sqrt(p * (1 - p) / PATHS)


def test_the_law_of_a_path_is_the_law_of_the_batch(drone):
    """One plant per seed: the same law as the batched plants (mean of w^T x_N)."""
    model = drone[0]
    finals = []
    for seed in range(400):
        plant = ZohPlant(model, seed=seed)
        plant.hold([1.0])
        for _ in range(plant.steps):
            plant.advance()
        finals.append(plant.event_statistic())
    mean, covariance = closed_form_law(plant, np.ones((10, 1)))
    finals = np.asarray(finals)
    se = math.sqrt(model.w @ covariance @ model.w / len(finals))
    assert abs(finals.mean() - model.w @ mean) < 5 * se


def test_energy_is_the_zoh_energy_with_m_or_r(drone):
    model = drone[0]
    commands = np.array([[1.5], [-0.5], [2.0]])
    plant = ZohPlant(model)
    for u in commands:
        plant.hold(u)
        plant.advance()
    M = model.B.T @ np.linalg.solve(model.Sigma, model.B)
    expected = 0.5 * 0.1 * sum(float(u @ M @ u) for u in commands)
    assert plant.energy == pytest.approx(expected, rel=1e-12)
    assert expected == pytest.approx(0.5 * 0.1 * 4 * (1.5 ** 2 + 0.25 + 4.0), rel=1e-12)
    weighted = ZohPlant(model.replace(R=[[3.0]]))
    for u in commands:
        weighted.hold(u)
        weighted.advance()
    assert weighted.energy == pytest.approx(0.5 * 0.1 * 3 * (1.5 ** 2 + 0.25 + 4.0), rel=1e-12)


def test_same_seed_same_states_bit_for_bit():
    model = planar()
    commands = np.random.default_rng(3).normal(size=(40, 2))

    def run(seed, paths=None):
        plant = ZohPlant(model, seed=seed, paths=paths)
        states = [plant.state]
        for u in commands:
            plant.hold(u)
            states.append(plant.advance())
        return np.array(states)
    first = run(7)
    assert np.array_equal(first, run(7))
    assert not np.array_equal(first[0], run(8)[0])  # P0 given: the initial draw differs
    assert np.array_equal(run(7, paths=50), run(7, paths=50))
    assert not np.array_equal(run(7, paths=50)[:, 0], run(7, paths=50)[:, 1])


@pytest.mark.parametrize('command, words', [
    ([1.0], 'command: expected 2 numbers, got 1'),
    ([1.0, 2.0, 3.0], 'command: expected 2 numbers, got 3'),
    ([0.0, float('nan')], 'command: entry 1 is nan'),
    ([float('inf'), 0.0], 'command: entry 0 is inf'),
], ids=['short', 'long', 'nan', 'inf'])
def test_a_bad_command_is_refused_and_the_previous_one_held(command, words):
    model = planar()
    plant, twin = ZohPlant(model, seed=4), ZohPlant(model, seed=4)
    for p in (plant, twin):
        p.hold([0.5, -1.0])
        p.advance()
    with pytest.raises(ModelError, match=words.replace('.', r'\.')):
        plant.hold(command)
    assert plant.rejected == 1 and twin.rejected == 0
    assert np.array_equal(plant.command, [0.5, -1.0])
    assert np.array_equal(plant.advance(), twin.advance())
    assert np.array_equal(plant.applied, [0.5, -1.0]) and plant.energy == twin.energy


def test_the_command_is_zero_until_one_is_held(drone):
    plant = ZohPlant(drone[0], seed=1)
    assert plant.applied is None and plant.step == 0 and plant.time == 0.0
    twin = ZohPlant(drone[0], seed=1)
    twin.hold([0.0])
    assert np.array_equal(plant.advance(), twin.advance())
    assert plant.energy == 0.0 and plant.step == 1
    assert plant.time == pytest.approx(0.1, rel=1e-15)


def test_deterministic_start_without_p0(drone):
    model = drone[0].replace(x0=[0.25, -1.0])
    assert np.array_equal(ZohPlant(model, seed=9).state, [0.25, -1.0])
    assert np.array_equal(ZohPlant(model, paths=3).state, [[0.25, -1.0]] * 3)


@pytest.mark.parametrize('sample_time, words', [
    (None, 'sample_time: the plant needs a sample time'),
    (0.3, 'sample_time: horizon 1.0 is not an integer multiple'),
    (-0.1, 'sample_time: '),
    (float('nan'), 'sample_time: must be finite'),
])
def test_bad_sample_time_is_refused(sample_time, words):
    model = Model.create(A=[[0.0]], B=[[1.0]], Sigma=[[1.0]], horizon=1.0, w=[1.0])
    with pytest.raises(ModelError, match=words):
        ZohPlant(model, sample_time=sample_time)


def test_a_sample_time_given_overrides_the_model(drone):
    plant = ZohPlant(drone[0], sample_time=0.25)
    assert plant.steps == 4
    np.testing.assert_allclose(plant.chain.A_d, [[1.0, 0.25], [0.0, 1.0]], rtol=1e-14)
