"""
Gramians of piecewise-constant plants against 50-digit references and their own properties.

The references (``support.reference.ScheduleReference``) build the sampled
chain step by step from the definition and sum it plainly; the engine composes
segment Gramians summed by doubling.  Also: a one-segment schedule is the
constant plant bit for bit, splitting a constant segment changes nothing, and
simulated paths have the composed terminal variance and mean shift.
"""

import math

import numpy as np
import pytest
from qeelgs_ros.engine import Model, ModelError, NumericalLimitError
from qeelgs_ros.engine.cache import GramianCache
from qeelgs_ros.engine.equality import min_energy, Probability, quantile_gap
from qeelgs_ros.engine.schedule import Schedule
from qeelgs_ros.engine.schedule_control import schedule_control
from qeelgs_ros.engine.schedule_gramians import (grid_plan, RunItem, ScheduleGramians,
                                                 StraddleItem)
from qeelgs_ros.engine.terminal import terminal_statistics
from qeelgs_ros.simulation.schedule_simulator import simulate_schedule
import scipy.linalg
import support.reference as mpr
from support.schedule_plants import (cache_of, CASES, DIRECTIONS, GRIDS, PLANTS, reference,
                                     schedule_of, TWO)

#: Largest relative error of a form, a ratio or an energy against the reference.
TIGHT = 1e-12
#: Largest relative change from splitting a constant segment into pieces.
SPLIT = 1e-13


def form(matrix, w):
    """Return ``w^T G w`` of an mp matrix for a float direction."""
    return mpr.quadratic(mpr.to_mp_vector(w), matrix)


@pytest.mark.parametrize('plant', sorted(PLANTS))
def test_transition_and_gramians_match_the_reference(plant):
    grams = cache_of(plant).horizon()
    ref = reference(plant)
    assert grams.horizon == float(ref.horizon)
    assert mpr.relative_error(grams.transition, ref.F) <= SPLIT
    assert mpr.relative_error(grams.V, ref.V) <= TIGHT
    assert mpr.relative_error(grams.W, ref.W) <= TIGHT
    for w in DIRECTIONS[plant]:
        for factor, matrix in ((grams.V_factor, ref.V), (grams.W_factor, ref.W)):
            value, estimate = factor.form(np.array(w))
            error = float(mpr.relative_error(value, form(matrix, w)))
            assert error <= TIGHT
            assert error <= estimate


@pytest.mark.parametrize('plant', sorted(PLANTS))
def test_r2_and_min_energy_through_terminal_statistics(plant):
    segments = PLANTS[plant]
    w = np.array(DIRECTIONS[plant][1])
    x0 = np.linspace(0.3, -0.2, len(w))
    first = segments[0]
    cache = cache_of(plant)
    horizon = cache.schedule.horizon
    # The model carries the event and the initial state; the Gramians are the schedule's.
    model = Model.create(first['A'], first['B'], first['Sigma'], horizon=horizon, w=w,
                         threshold=0.1, x0=x0)
    terminal = terminal_statistics(model, cache.horizon(), w, horizon)
    ref = mpr.ScheduleReference(segments, w, threshold=0.1, x0=x0)
    r2_error = float(mpr.relative_error(terminal.r2, ref.r2))
    assert r2_error <= TIGHT and r2_error <= terminal.r2_error
    assert abs(terminal.z0 - float(ref.z0)) <= max(terminal.z0_error, 1e-15)
    gap = quantile_gap(Probability.from_z(terminal.z0), Probability.from_p(0.9))
    reference_gap, reference_energy = ref.min_energy(0.9)
    assert mpr.relative_error(gap, reference_gap) <= 1e-12
    assert mpr.relative_error(min_energy(gap, terminal.r2), reference_energy) <= TIGHT


@pytest.mark.parametrize('plant, grid', CASES)
def test_sampled_gramians_match_the_reference(plant, grid):
    cache = cache_of(plant)
    dt = GRIDS[plant][grid]
    sampled = cache.sampled(cache.schedule.horizon, dt)
    ref = reference(plant, grid)
    assert sampled.steps == ref.steps
    straddles = [item for item in sampled.items if isinstance(item, StraddleItem)]
    assert bool(straddles) == (grid != 'aligned')
    assert sum(item.count for item in sampled.items) == sampled.steps
    for name, matrix in (('V_N', ref.V_N), ('W_zoh', ref.W_zoh),
                         ('W_discrete', ref.W_discrete)):
        factor = getattr(sampled, f'{name}_factor')
        assert mpr.relative_error(factor.matrix, matrix) <= TIGHT, name
        for w in DIRECTIONS[plant]:
            value, estimate = factor.form(np.array(w))
            error = float(mpr.relative_error(value, form(matrix, w)))
            assert error <= TIGHT and error <= estimate, (name, w)
    # V_N is V_T: the chain's noise is exact.
    assert mpr.relative_error(sampled.V_N, reference(plant).V) <= TIGHT
    # The sampled R^2 of both metrics as the solver forms them, from the continuous terminal.
    w = np.array(DIRECTIONS[plant][0])
    first = PLANTS[plant][0]
    model = Model.create(first['A'], first['B'], first['Sigma'], horizon=cache.schedule.horizon,
                         w=w)
    terminal = terminal_statistics(model, cache.horizon(), w, cache.schedule.horizon)
    for metric, factor, gram in (('zoh', sampled.W_zoh_factor, ref.w_wzoh_w),
                                 ('discrete', sampled.W_discrete_factor, ref.w_wd_w)):
        ratio = terminal.sampled_ratio(factor, metric, dt)
        error = float(mpr.relative_error(ratio.r2, gram / ref.v))
        assert error <= TIGHT and error <= ratio.rel_error, metric


def test_a_coarse_step_holds_several_segments():
    sampled = cache_of('three').sampled(1.25, 0.625)
    assert [item.pieces for item in sampled.items] == [
        ((0, 0.4), (1, pytest.approx(0.225, rel=1e-14))),
        ((1, pytest.approx(0.275, rel=1e-14)), (2, pytest.approx(0.35, rel=1e-14)))]


def test_grid_plan_snaps_only_rounding_and_cuts_every_other_boundary():
    # 0.1 + 0.2 is 3 steps of 0.1 up to rounding: on the grid.
    plan = grid_plan([0.0, 0.1 + 0.2, 1.0], 10)
    assert plan == [('run', 0, 0, 3), ('run', 1, 3, 7)]
    # 1e-12 after a grid point is a boundary inside step 3, with a 1e-12 s sub-interval.
    plan = grid_plan([0.0, 0.3, 0.3 + 1e-12, 1.0], 10)
    pieces = ((1, pytest.approx(1e-12, rel=1e-4)), (2, pytest.approx(0.1)))
    assert plan[:2] == [('run', 0, 0, 3), ('straddle', 3, pieces)]
    assert plan[2] == ('run', 2, 4, 6)
    assert grid_plan([0.0, 0.35, 1.0], 10)[1] == ('straddle', 3,
                                                  ((0, pytest.approx(0.05)),
                                                   (1, pytest.approx(0.05))))


def test_a_boundary_a_rounding_off_the_grid_changes_nothing():
    # A sub-interval of 1e-12 s is discretized exactly: the chain equals the aligned one.
    near = [dict(TWO[0], duration=0.6 + 1e-12), dict(TWO[1], duration=0.9 - 1e-12)]
    aligned, moved = cache_of('two').sampled(1.5, 0.1), ScheduleGramians(
        schedule_of(near)).sampled(1.5, 0.1)
    assert any(isinstance(item, StraddleItem) for item in moved.items)
    for name in ('V_N', 'W_zoh', 'W_discrete'):
        assert deviation(getattr(moved, name), getattr(aligned, name)) <= 1e-11, name


@pytest.mark.parametrize('R', [None, [[2.5]]])
def test_one_segment_schedule_is_the_constant_plant_bit_for_bit(R):
    model = Model.create(TWO[1]['A'], TWO[1]['B'], TWO[1]['Sigma'], horizon=1.5, w=[1.0, 0.0],
                         R=R, sample_time=0.1)
    plain, scheduled = GramianCache(model), ScheduleGramians(Schedule.from_model(model))
    first, second = plain.horizon(1.5), scheduled.horizon()
    assert np.array_equal(first.transition, second.transition)
    for name in ('V_factor', 'W_factor', 'W_factor_input'):
        for part in ('root', 'row_error'):
            assert np.array_equal(getattr(getattr(first, name), part),
                                  getattr(getattr(second, name), part))
    assert first.doublings == second.doublings
    for (v1, w1), (v2, w2) in zip(first.perturbed, second.perturbed):
        assert np.array_equal(v1.root, v2.root) and np.array_equal(w1.root, w2.root)
    one, two = plain.sampled(1.5, 0.1), scheduled.sampled(1.5, 0.1)
    for name in ('V_N_factor', 'W_zoh_factor', 'W_discrete_factor'):
        assert np.array_equal(getattr(one, name).root, getattr(two, name).root)
        assert np.array_equal(getattr(one, name).row_error, getattr(two, name).row_error)
    w = np.array([0.4, 1.0])
    a, b = (terminal_statistics(model, grams, w, 1.5) for grams in (first, second))
    assert (a.r2, a.r2_error, a.z0) == (b.r2, b.r2_error, b.z0)


def deviation(value, expected):
    """Return ``||value - expected||_F / ||expected||_F`` of two float arrays."""
    return float(np.linalg.norm(value - expected) / np.linalg.norm(expected))


def split(segment, fractions):
    """Return the segment dict cut into pieces of these fractions of its duration."""
    return [dict(segment, name=f'piece{index}', duration=segment['duration'] * fraction)
            for index, fraction in enumerate(fractions)]


@pytest.mark.parametrize('fractions', [(0.5, 0.5), (0.2, 0.5, 0.3), (0.05,) * 4 + (0.8,),
                                       (0.13, 0.21, 0.17, 0.09, 0.11, 0.19, 0.1)])
@pytest.mark.parametrize('plant', ['two', 'three'])
def test_splitting_a_constant_segment_changes_nothing(plant, fractions):
    segment = dict(PLANTS[plant][1], duration=1.2)
    model = Model.create(segment['A'], segment['B'], segment['Sigma'], horizon=1.2,
                         w=np.eye(len(segment['A']))[0], R=segment.get('R'))
    plain = GramianCache(model)
    pieces = schedule_of(split(segment, fractions))
    cache = ScheduleGramians(pieces)
    horizon = pieces.horizon
    assert abs(horizon - 1.2) <= 4e-16
    whole, composed = plain.horizon(horizon), cache.horizon()
    assert deviation(composed.transition, whole.transition) <= SPLIT
    for name in ('V', 'W'):
        assert deviation(getattr(composed, name), getattr(whole, name)) <= SPLIT
    # 0.15 and 1.2 / 7: the pieces' boundaries fall on the grid or across it.
    for dt in (0.15, horizon / 7):
        one, many = plain.sampled(horizon, dt), cache.sampled(horizon, dt)
        for name in ('V_N', 'W_zoh', 'W_discrete'):
            assert deviation(getattr(many, name), getattr(one, name)) <= SPLIT, name


def test_prefix_horizon_is_the_cut_schedule():
    cache = cache_of('two')
    grams = cache.horizon(1.0)
    cut = [TWO[0], dict(TWO[1], duration=0.4)]
    ref = mpr.ScheduleReference(cut, DIRECTIONS['two'][0])
    assert mpr.relative_error(grams.V, ref.V) <= TIGHT
    assert mpr.relative_error(grams.W, ref.W) <= TIGHT
    # Sampled figures on the cut schedule, across its shortened last segment.
    sampled = cache.sampled(1.0, 1.0 / 7)
    cut_ref = mpr.ScheduleReference(cut, DIRECTIONS['two'][0], sample_time=1.0 / 7)
    assert sampled.steps == cut_ref.steps == 7
    for name, matrix in (('V_N', cut_ref.V_N), ('W_zoh', cut_ref.W_zoh),
                         ('W_discrete', cut_ref.W_discrete)):
        assert mpr.relative_error(getattr(sampled, f'{name}_factor').matrix, matrix) <= TIGHT
    for horizon in (2.0, 1.5 + 1e-6):
        for call in (lambda: cache.horizon(horizon), lambda: cache.sampled(horizon, 0.1)):
            with pytest.raises(ModelError) as caught:
                call()
            assert caught.value.field == 'horizon'
            assert 'sum of its segment durations' in caught.value.reason


def test_an_overflowing_segment_is_refused_with_its_field():
    burst = dict(TWO[1], name='burst', A=[[40.0, 0.0], [0.0, 40.0]], duration=30.0)
    schedule = schedule_of([TWO[0], burst])
    with pytest.raises(NumericalLimitError) as caught:
        ScheduleGramians(schedule).horizon()
    assert caught.value.field == 'system.burst.duration'
    assert 'overflow' in caught.value.reason


def test_run_items_carry_their_segment_chain():
    sampled = cache_of('two').sampled(1.5, 1.5 / 7)
    runs = [item for item in sampled.items if isinstance(item, RunItem)]
    assert [item.segment for item in runs] == [0, 1]
    for item in runs:
        segment = cache_of('two').schedule.segments[item.segment]
        expected = scipy.linalg.expm(segment.A * sampled.sample_time)
        assert np.allclose(item.A_d, expected, rtol=1e-13, atol=0)
    assert np.array_equal(sampled.items[-1].after, np.eye(2))


# -- Monte Carlo -------------------------------------------------------------------------

#: Paths of the Monte Carlo checks, and the largest accepted deviation in standard errors.
PATHS, Z_LIMIT = 40_000, 4.5


def test_simulated_terminal_variance_and_mean_shift_match_the_composition():
    cache = cache_of('two')
    schedule = cache.schedule
    grams = cache.horizon()
    w = np.array([1.0, 0.4])
    x0 = np.array([0.2, -0.1])
    variance = grams.V_factor.form(w)[0]
    controllability = grams.W_factor.form(w)[0]
    mean0 = float(w @ grams.transition @ x0)
    # The event {w^T X_T >= a} from p0 = Phi(-0.5) to p1 = 0.9: the optimal shift.
    threshold = mean0 + 0.5 * math.sqrt(variance)
    start, target = Probability.from_z(-0.5), Probability.from_p(0.9)
    shift = quantile_gap(start, target) * math.sqrt(variance)
    control = schedule_control(grams, cache, w, beta=shift / controllability)
    free = simulate_schedule(schedule, PATHS, seed=11, x0=x0, max_step=0.003) @ w
    driven = simulate_schedule(schedule, PATHS, seed=12, control=control, x0=x0,
                               max_step=0.003) @ w
    variance_se = variance * math.sqrt(2.0 / (PATHS - 1))
    assert abs(free.var(ddof=1) - variance) <= Z_LIMIT * variance_se
    assert abs(driven.var(ddof=1) - variance) <= Z_LIMIT * variance_se
    mean_se = math.sqrt(variance / PATHS)
    assert abs(free.mean() - mean0) <= Z_LIMIT * mean_se
    assert abs(driven.mean() - mean0 - shift) <= Z_LIMIT * mean_se
    for values, probability in ((free, start.p), (driven, target.p)):
        hits = float(np.mean(values >= threshold))
        assert abs(hits - probability) <= Z_LIMIT * math.sqrt(probability * (1 - probability)
                                                              / PATHS)
    # The check can fail: the first segment's plant on the whole horizon has another variance.
    first = schedule.segments[0]
    constant = GramianCache(first.plant).horizon(schedule.horizon).V_factor.form(w)[0]
    assert abs(constant - variance) > 20 * variance_se


@pytest.mark.parametrize('plant', sorted(PLANTS))
def test_the_perturbation_experiment_composes_perturbed_segments(plant):
    grams = cache_of(plant).horizon()
    ref = reference(plant)
    runs = grams.perturbed
    assert len(runs) == 3
    w = np.array(DIRECTIONS[plant][1])
    ratio = float(form(ref.W, w) / form(ref.V, w))
    changes = []
    for V, W in runs:
        moved = W.form(w)[0] / V.form(w)[0]
        changes.append(abs(moved / ratio - 1.0))
    # Rounding-level moves: nonzero, and far inside the ratio's bound.
    assert 0.0 < max(changes) <= 1e-13
    assert max(changes) <= grams.W_factor.form(w)[1] + grams.V_factor.form(w)[1]


@pytest.mark.parametrize('duration', [3.0, 15.0])
def test_a_long_unstable_segment_keeps_r2_within_its_estimate(duration):
    # e^{15} of the unstable mode: the ratio's bound exceeds 1e-12, the experiment measures it.
    segments = [TWO[0], dict(TWO[1], duration=duration),
                dict(TWO[0], name='glide', duration=2.0)]
    grams = ScheduleGramians(schedule_of(segments)).horizon()
    w = np.array([0.3, -1.0])
    model = Model.create(TWO[0]['A'], TWO[0]['B'], TWO[0]['Sigma'], horizon=grams.horizon,
                         w=w)
    terminal = terminal_statistics(model, grams, w, grams.horizon)
    ref = mpr.ScheduleReference(segments, w)
    error = float(mpr.relative_error(terminal.r2, ref.r2))
    assert error <= TIGHT and error <= terminal.r2_error
    assert mpr.relative_error(grams.V, ref.V) <= TIGHT
