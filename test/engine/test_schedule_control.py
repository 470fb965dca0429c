"""
Controls of piecewise-constant plants: the piecewise matched filter and the sampled sequences.

Energies and shifts against 50-digit references (``support.reference.ScheduleReference``)
and by quadrature of the definition on each segment; the solver's filter and plan of a
schedule, including one cut at a horizon inside a segment.
"""

from mpmath import mp
import numpy as np
import pytest
from qeelgs_ros.engine import GramianCache, Model, Solver
from qeelgs_ros.engine.schedule_control import (sampled_zoh_sequence, schedule_control,
                                                ScheduleControl)
import scipy.linalg
import support.reference as mpr
from support.schedule_plants import (cache_of, DIRECTIONS, GRIDS, PLANTS, reference,
                                     schedule_of, TWO)

#: Largest relative error of a form, a ratio or an energy against the reference.
TIGHT = 1e-12


@pytest.mark.parametrize('plant, grid', [('two', 'misaligned'), ('three', 'misaligned'),
                                         ('three', 'coarse')])
@pytest.mark.parametrize('metric', ['zoh', 'discrete'])
def test_sampled_sequences_reach_the_shift_at_the_metric_energy(plant, grid, metric):
    cache = cache_of(plant)
    sampled = cache.sampled(cache.schedule.horizon, GRIDS[plant][grid])
    ref = reference(plant, grid)
    w = np.array(DIRECTIONS[plant][0])
    gram = ref.w_wzoh_w if metric == 'zoh' else ref.w_wd_w
    factor = sampled.W_zoh_factor if metric == 'zoh' else sampled.W_discrete_factor
    u, energy, realized = sampled_zoh_sequence(sampled, w, 0.8, factor.form(w)[0], metric)
    assert u.shape == (sampled.steps, cache.schedule.input_dim)
    assert abs(realized - 0.8) <= 1e-13
    with mp.workdps(mpr.DPS):
        assert mpr.relative_error(energy, mp.mpf(0.8) ** 2 / (2 * gram)) <= TIGHT
    # The energy is each step's own weight: the reference chain's M_step (zoh) or M_d.
    with mp.workdps(mpr.DPS):
        total = mp.mpf(0)
        for row, (_, B_d, Sigma_d, M_step) in zip(u, ref.chain):
            weight = M_step if metric == 'zoh' else B_d.T * mpr.solve(Sigma_d, B_d)
            total += mpr.quadratic(mpr.to_mp_vector(row), weight) / 2
    assert mpr.relative_error(energy, total) <= TIGHT


def gauss_rule(start, end, count=24):
    """Return Gauss-Legendre nodes and weights on [start, end]."""
    nodes, weights = np.polynomial.legendre.leggauss(count)
    half = 0.5 * (end - start)
    return start + half * (nodes + 1.0), half * weights


@pytest.mark.parametrize('plant', sorted(PLANTS))
def test_piecewise_matched_filter_energy_and_shift_by_quadrature(plant):
    cache = cache_of(plant)
    grams = cache.horizon()
    w = np.array(DIRECTIONS[plant][1])
    control = schedule_control(grams, cache, w, beta=1.7)
    ref = mpr.ScheduleReference(PLANTS[plant], w)
    energy = shift = 0.0
    horizon = cache.schedule.horizon
    for segment, start, end, effort in zip(cache.schedule.segments, cache.schedule.boundaries,
                                           cache.schedule.boundaries[1:],
                                           [c.effort for c in cache.segment_caches]):
        times, weights = gauss_rule(start, end)
        u = control.at(times)
        energy += 0.5 * float(np.einsum('k,ki,ij,kj->', weights, u, effort.weight, u))
        for t, c, row in zip(times, weights, u):
            # Psi(T, t) from the definition: the exponentials of the segments after t.
            psi = np.eye(len(w))
            for later, low, high in zip(cache.schedule.segments, cache.schedule.boundaries,
                                        cache.schedule.boundaries[1:]):
                length = min(high, horizon) - max(low, t)
                if length > 0.0:
                    psi = scipy.linalg.expm(later.A * length) @ psi
            shift += c * float(w @ psi @ segment.B @ row)
    with mp.workdps(mpr.DPS):
        assert mpr.relative_error(energy, mp.mpf(1.7) ** 2 * ref.w_wc_w / 2) <= 1e-11
        assert mpr.relative_error(shift, mp.mpf(1.7) * ref.w_wc_w) <= 1e-11
    assert control.shift == pytest.approx(1.7 * grams.W_factor.form(w)[0], rel=1e-15)


def solver_of(plant, grid):
    """Return a Solver of a named plant with a grid's sample time (x0 = 0, threshold 0)."""
    model = Model.from_schedule(schedule_of(PLANTS[plant]), w=DIRECTIONS[plant][0],
                                sample_time=GRIDS[plant][grid])
    return Solver(model)


@pytest.mark.parametrize('plant, grid', [('two', 'aligned'), ('two', 'misaligned'),
                                         ('three', 'coarse')])
def test_the_solvers_filter_and_plans_of_a_schedule(plant, grid):
    solver = solver_of(plant, grid)
    ref = reference(plant, grid)
    result = solver.min_energy(p1=0.9)
    gap = mp.mpf(result.z_gap)
    with mp.workdps(mpr.DPS):
        assert mpr.relative_error(result.e_min, gap ** 2 / (2 * ref.r2)) <= TIGHT
        for metric, gram in (('zoh', ref.w_wzoh_w), ('discrete', ref.w_wd_w)):
            expected = gap ** 2 * ref.v / (2 * gram)
            assert mpr.relative_error(getattr(result, f'e_min_{metric}'), expected) <= TIGHT
            plan = solver.plan(p1=0.9, mode=metric)
            assert plan.steps == ref.steps
            assert mpr.relative_error(plan.energy, expected) <= TIGHT
            assert abs(plan.shift - plan.target_shift) <= 1e-13 * plan.target_shift
    control = solver.matched_filter(p1=0.9)
    assert isinstance(control, ScheduleControl)
    assert (control.energy, control.shift) == (result.e_min, result.shift)
    assert control.horizon == solver.model.horizon
    direct = schedule_control(solver.cache.horizon(), solver.cache,
                              np.array(DIRECTIONS[plant][0]), result.beta)
    times = np.linspace(0.0, solver.model.horizon, 41)
    assert np.array_equal(control.at(times), direct.at(times))


def test_a_horizon_inside_a_segment_is_the_cut_schedule():
    solver = solver_of('two', 'aligned')
    cut = [TWO[0], dict(TWO[1], duration=0.4)]
    ref = mpr.ScheduleReference(cut, DIRECTIONS['two'][0], sample_time=0.1)
    result = solver.min_energy(p1=0.9, horizon=1.0)
    gap = mp.mpf(result.z_gap)
    with mp.workdps(mpr.DPS):
        assert mpr.relative_error(result.e_min, gap ** 2 / (2 * ref.r2)) <= TIGHT
        plan = solver.plan(p1=0.9, horizon=1.0)
        assert plan.steps == 10
        assert mpr.relative_error(plan.energy, gap ** 2 * ref.v / (2 * ref.w_wzoh_w)) <= TIGHT
    control = solver.matched_filter(p1=0.9, horizon=1.0)
    assert control.horizon == 1.0 and len(control.pieces) == 2
    # Its energy by quadrature of the definition on the cut schedule.
    energy = 0.0
    for segment, start, end, cache in zip(schedule_of(cut).segments, [0.0, 0.6], [0.6, 1.0],
                                          solver.cache.segment_caches):
        times, weights = gauss_rule(start, end)
        u = control.at(times)
        energy += 0.5 * float(np.einsum('k,ki,ij,kj->', weights, u, cache.effort.weight, u))
    with mp.workdps(mpr.DPS):
        assert mpr.relative_error(energy, mp.mpf(result.e_min)) <= 1e-11


def test_a_constant_plants_gramian_cache_is_shared_by_the_solver():
    model = Model.create(TWO[0]['A'], TWO[0]['B'], TWO[0]['Sigma'], horizon=1.5, w=[1.0, 0.0],
                         sample_time=0.1)
    cache = GramianCache(model)
    solver = Solver(model, cache)
    assert solver.cache.segment_caches == (cache,)
    assert solver.cache.horizon(1.5) is cache.horizon(1.5)
    assert solver.min_energy(p1=0.9) == Solver(model).min_energy(p1=0.9)
    # Another plant's cache is not used.
    other = Model.create(TWO[1]['A'], TWO[1]['B'], TWO[1]['Sigma'], horizon=1.5, w=[1.0, 0.0])
    assert Solver(other, cache).cache.segment_caches[0] is not cache
