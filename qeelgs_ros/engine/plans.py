"""
Optimal ZOH plans: the command sequence of one metric on the sampled chain, and its record.

The solver checks the request (sample time, steps, the terminal statistics);
:func:`sampled_plan` turns the quantile gap into the shift the plan must make
and builds the sequence ``U_j = lambda gain_j g_j`` on the chain of a constant
plant (:func:`~qeelgs_ros.engine.control.zoh_sequence`) or of a schedule
(:func:`~qeelgs_ros.engine.schedule_control.sampled_zoh_sequence`).
"""

import math

import numpy as np

from .control import zoh_sequence
from .equality import gap_error, min_energy, quantile_gap, resolve
from .errors import ModelError, NumericalLimitError
from .results import PlanResult
from .schedule_control import sampled_zoh_sequence
from .threads import blas_threads_for

__all__ = ['MAX_PLAN_VALUES', 'mode_and_target', 'MODES', 'plan_sequence', 'sampled_plan']

#: Largest number of values (steps x inputs) a plan may hold (80 MB of doubles).
MAX_PLAN_VALUES = 10_000_000
#: Plan modes: the energy metric the ZOH sequence minimizes.
MODES = ('zoh', 'discrete')


def mode_and_target(mode, p1, q1):
    """Return the checked metric (empty: 'zoh') and the target Probability of a query."""
    mode = mode or 'zoh'
    if mode not in MODES:
        raise ModelError('mode', f'must be one of {", ".join(MODES)}, got {mode!r}')
    target = resolve('p1', p1, q1)
    if target is None:
        raise ModelError('p1', 'give the target probability p1 or its complement q1')
    return mode, target


def sampled_plan(model, terminal, sampled, dt, base, z0_error, target, mode):
    """
    Return the :class:`PlanResult` of the optimal sequence for one metric.

    Parameters
    ----------
    model : Model
        The plant (its schedule and effort weights).
    terminal : TerminalStatistics
        The query's terminal statistics (direction, horizon, variance).
    sampled : SampledGramians or SampledSchedule
        The chain's factors on the plan's grid.
    dt : float
        The grid's step [s].
    base, target : Probability
        The baseline and the target.
    z0_error : float
        The error of the baseline's quantile.
    mode : {'zoh', 'discrete'}
        The metric the sequence minimizes.

    Raises
    ------
    ModelError
        An unreachable direction with ``p1 != p0``.
    NumericalLimitError
        When the plan's estimated relative error exceeds the accuracy rule.

    """
    gap = quantile_gap(base, target)
    shift = gap * math.sqrt(terminal.variance)
    factor = sampled.W_zoh_factor if mode == 'zoh' else sampled.W_discrete_factor
    ratio = terminal.sampled_ratio(factor, mode, dt)
    error = None
    if gap == 0.0:
        u, energy, realized = np.zeros((sampled.steps, model.input_dim)), 0.0, 0.0
        error = 0.0
    elif ratio.r2 is None:
        raise NumericalLimitError('w', f'{ratio.reason}: the plan is refused',
                                  ratio.estimate)
    elif ratio.r2 == 0.0:
        raise ModelError('w', f'direction w is not reachable with sample time {dt!r} '
                         f'(u^T W u = {ratio.form:.3g} for u = w / |w| is not resolved from '
                         'zero)')
    else:
        error = ratio.rel_error + 2.0 * gap_error(base, target, gap, z0_error) / abs(gap)
        with blas_threads_for(model.state_dim):
            u, energy, realized = plan_sequence(model, sampled, terminal.unit, shift,
                                                ratio.form, mode)
    e_min = min_energy(gap, 0.0 if ratio.r2 is None else ratio.r2)
    return PlanResult(mode=mode, sample_time=dt, steps=sampled.steps, input_dim=u.shape[1],
                      u=u, energy=energy, e_min=e_min, rel_error_estimate=error,
                      shift=realized * terminal.norm, target_shift=shift * terminal.norm,
                      p0=base.p, q0=base.q, p1=target.p, q1=target.q, r2=terminal.r2,
                      horizon=terminal.horizon, w=terminal.w.tolist(),
                      threshold=model.threshold)


def plan_sequence(model, sampled, unit, shift, form, mode):
    """Return ``(u, energy, realized shift)`` of the optimal sequence on the sampled chain."""
    segments = model.schedule.segments
    # A given R is exact: its energy is summed without the rounding of a factor.
    exact = [segment.R if mode == 'zoh' and segment.R is not None and (
        np.linalg.cond(segment.R) > 1e3) else None for segment in segments]
    if len(sampled.items) > 1:
        return sampled_zoh_sequence(sampled, unit, shift, form, mode, exact_weights=exact)
    item = sampled.items[0]
    chain = item.gramians.chain
    if mode == 'zoh':
        gain = item.gramians.gain_zoh
        root = item.effort.weight_root * math.sqrt(chain.sample_time)
    else:
        gain, root = item.gramians.chain_effort.gain, item.gramians.chain_effort.weight_root
    return zoh_sequence(chain.A_d, chain.B_d, gain, root, unit, shift, form, sampled.steps,
                        weight=exact[item.segment], weight_scale=chain.sample_time)
