"""
The closed-loop optimum: the least energy of a state-feedback control that moves p0 to p1.

The quantile-energy equality is the minimum over open-loop inputs.  With state
feedback the problem reduces to the predicted terminal statistic
``y_t = w^T Psi(T, t) x_t`` (``Psi(T, t) = e^{A (T - t)}``), which obeys

    dy = b(t) alpha dt + sigma(t) dB,    energy 1/2 int b alpha^2 dt,
    b = w^T Psi B M^+ B^T Psi^T w,   sigma^2 = w^T Psi Sigma Psi^T w,   kappa = sigma^2 / b,

under the cheapest input ``u = alpha M^+ B^T Psi^T w`` that moves y at rate
``b alpha`` (any other component costs energy and moves nothing).

* Constant kappa: ``E_fb = kappa kl(p1 || p0)``, attained by the Doob h-transform
  ``alpha = kappa d/dy log h``, ``h = (p1/p0) Phi((y - a)/s) + (q1/q0) Phi((a - y)/s)``.
* In general ``kappa_min kl <= E_fb <= min(E_open, kappa_max kl)``; the value
  solves an HJB (:mod:`.feedback_hjb`).
* Sampled data (ZOH steps with feedback at the samples) is an exact dynamic
  program on the chain of y (:mod:`.feedback_dp`), between the continuous
  value and the open-loop ZOH energy.

All probabilities are carried with their complements; a target below the
baseline is solved in the mirrored frame ``z = -(y - a) / s0``.
"""


import dataclasses
from dataclasses import dataclass
import math
from typing import Optional, Union

import numpy as np

from . import feedback_dp, feedback_hjb
from .equality import min_energy, quantile_gap
from .errors import NumericalLimitError
from .feedback_grid import Grid, REFERENCE_RESOLUTION, SAMPLED_RESOLUTION
from .feedback_policy import command_limits, FeedbackPolicy
from .feedback_reduction import (binary_kl, Frame, is_reachable, kappa_range, MODES,
                                 sampled_chain, terminal_frame)
from .model import ModelError
from .results import Record

__all__ = ['ClosedLoop', 'closed_loop', 'DP_MIN_STEP', 'DP_STEP', 'dp_step', 'FeedbackResult',
           'sampled_optimum', 'SMALL_TABLE']

#: Largest and smallest grid spacing of the sampled dynamic program [normalized units]:
#: between them, the spacing at which the grid of twice the spacing (the error
#: estimate's) resolves every step's noise (:func:`dp_step`).
DP_STEP = 0.02
DP_MIN_STEP = 0.01
#: Tables of at most this many cells (steps x nodes) run on the grid of DP_MIN_STEP.  That
#: grid is the reference path: the sampled kernel from REFERENCE_RESOLUTION standard
#: deviations per spacing, the multiplier bracketed by the wide families
#: (:func:`.feedback_root.family_root`) on grids nested in it.  Coarser grids start from
#: a local family around the continuous multiplier on the grid of twice the spacing.
SMALL_TABLE = 50_000
#: Two sampled metrics whose chains of the statistic agree to this share one optimum.
SAME_CHAIN_RTOL = 1e-13
#: A metric whose chain's gains lie within this (relative to the largest) of the other
#: metric's starts Newton steps from the other's multiplier instead of searching.
NEAR_CHAIN_RTOL = 0.05
#: ... and is accepted when its multiplier lies within this ratio of the other's.
NEAR_CHAIN_LAMBDA = (0.5, 2.0)
#: Residual (relative error of the target probability) at which a metric without a
#: policy stops: its energy is the policy's Lagrangian, stationary in lambda, whose error
#: is of the order of the square of the residual.
LAGRANGIAN_RTOL = 1e-7


@dataclass(frozen=True)
class FeedbackResult(Record):
    """
    Closed-loop minimum energies from p0 to p1, against the open-loop ones.

    ``e_min_feedback`` is the continuous-time optimum (closed form when kappa is
    constant, else the HJB with its error estimate ``e_min_feedback_error``);
    ``e_min_feedback_zoh`` / ``_discrete`` the exact optima of the sampled
    system with feedback at the samples (``*_grid_error`` their grid error
    estimates).  ``kl_floor`` is ``kl(p1 || p0)`` (``kappa_min kl`` with an
    explicit R); ``feedback_ratio = e_min_feedback / e_min``.  With
    ``max_command`` (a limit for every input, or one per input) the policy's
    commands are limited to that box and ``p1_clipped``, ``q1_clipped``,
    ``energy_clipped`` are what it then reaches and costs.
    """

    feasible: bool
    e_min_feedback: float
    e_min_feedback_error: float
    e_min: float
    kl_floor: float
    kl_divergence: float
    kappa_min: float
    kappa_max: float
    kappa_constant: bool
    feedback_ratio: float
    lam: float
    p0: float
    q0: float
    p1: float
    q1: float
    horizon: float
    method: str
    sample_time: Optional[float] = None
    steps: Optional[int] = None
    mode: Optional[str] = None
    e_min_feedback_zoh: Optional[float] = None
    e_min_feedback_zoh_grid_error: Optional[float] = None
    e_min_feedback_discrete: Optional[float] = None
    e_min_feedback_discrete_grid_error: Optional[float] = None
    e_min_zoh: Optional[float] = None
    e_min_discrete: Optional[float] = None
    max_command: Optional[Union[float, tuple]] = None
    p1_clipped: Optional[float] = None
    q1_clipped: Optional[float] = None
    energy_clipped: Optional[float] = None
    reason: str = ''


@dataclass(frozen=True, eq=False)
class ClosedLoop:
    """A :class:`FeedbackResult` and the sampled policy of its mode (None without dt)."""

    result: FeedbackResult
    policy: Optional[FeedbackPolicy]
    frame: Frame


def _log_ratio(target, base):
    """``log(p1/p0) - log(q1/q0)``: lambda / kappa of the constant-kappa optimum."""
    return (math.log(target.p) - math.log(base.p)) - (math.log(target.q) - math.log(base.q))


def _continuous(model, effort, horizon, w, frame, kappas, kl):
    """Return (energy, error, lam, method) of the continuous optimum."""
    target, base = frame.target, frame.base
    log_ratio = _log_ratio(target, base)
    if kappas.constant and frame.spread == 0.0:
        return kappas.kappa_min * kl, 0.0, kappas.kappa_min * log_ratio, 'closed_form'
    if kappas.constant:
        prof = feedback_hjb.Profile(noise=np.ones(1), gain=np.array([1.0 / kappas.kappa_min]),
                                    terminal_variance=frame.scale ** 2)
        grid = feedback_hjb.hjb_grid(prof, frame.start, frame.spread)

        def evaluate(lam):
            return feedback_hjb.cole_hopf(prof, grid, [lam], frame.start, frame.spread)
        lam = feedback_hjb.root(feedback_hjb._residual(evaluate, target.q, target.p),
                                kappas.kappa_min * log_ratio)
        value = float(evaluate(lam)[0][0]) - lam * target.q
        return value, 8.0 * np.finfo(float).eps * max(value, 1.0), lam, 'cole_hopf'
    if not kappas.kappa_min > 0.0:
        raise NumericalLimitError('Sigma', 'the noise of w^T x vanishes on part of the horizon '
                                  'where the input still moves it (kappa_min = 0): the '
                                  'closed-loop optimum is not computed')
    prof = feedback_hjb.profile(model.A, model.Sigma, effort.gram_weight, w, horizon)
    guess = kappas.kappa_min * log_ratio
    solution = feedback_hjb.continuous_optimum(prof, frame.start, frame.spread, target.q,
                                               target.p, guess)
    return solution.energy, solution.error, solution.lam, 'hjb'


@dataclass(frozen=True)
class _Sampled:
    """One metric's sampled optimum: energy, grid error, policy, multiplier and slope."""

    energy: float
    grid_error: float
    policy: Optional[FeedbackPolicy]
    lam: float
    slope: float
    chain: feedback_dp.StatisticChain


def dp_step(chain, frame):
    """
    Return the grid spacing of the sampled program of a chain [normalized units].

    :data:`DP_MIN_STEP` while the table has at most :data:`SMALL_TABLE` cells;
    beyond, the largest spacing up to :data:`DP_STEP` at which every step's
    standard deviation spans :data:`SAMPLED_RESOLUTION` spacings of the grid of
    twice the spacing, so that the error estimate's grid also smooths with the
    sampled Gaussian (no numerical diffusion).
    """
    if _grids(frame, DP_MIN_STEP)[0].size * chain.steps <= SMALL_TABLE:
        return DP_MIN_STEP
    variance = chain.variance[chain.variance > 0.0]
    if not variance.size:
        return DP_MIN_STEP
    sd = math.sqrt(float(variance.min()))
    return min(DP_STEP, max(DP_MIN_STEP, sd / (2.0 * SAMPLED_RESOLUTION)))


def sampled_optimum(sampled, effort, w, frame, mode, lam_guess=None, grid_step=None,
                    keep_policy=True):
    """
    Return the sampled closed-loop optimum of one metric and its policy.

    Returns
    -------
    energy : float
        The policy's expected energy on the fine grid.
    grid_error : float
        ``|E_h - E_2h|``: the first-order bound (the error is O(h) where the policy
        switches between pushing and giving up, O(h^2) elsewhere), ``E_2h`` the
        policy's energy on the grid of twice the spacing.
    policy : FeedbackPolicy or None

    """
    found = _sampled_optimum(sampled, effort, w, frame, mode, lam_guess, grid_step,
                             keep_policy)
    return found.energy, found.grid_error, found.policy


def _grids(frame, grid_step):
    """
    Return the fine grid of the program and its coarse (2h) and rough (4h) grids.

    Each has the start as a node, so that none interpolates there (the start of the
    coarse grid is the error estimate's reference point).
    """
    margin = 9.0 + 6.0 * math.sqrt(frame.spread)
    low, high = min(frame.start, 0.0), max(frame.start, 0.0)
    return tuple(Grid.covering(low, high, step=factor * grid_step, margin=margin,
                               anchor=frame.start) for factor in (1.0, 2.0, 4.0))


def _nested(fine):
    """Return the grids of spacing 2h and 4h nested in ``fine`` (same first node)."""
    return (Grid(start=fine.start, step=2.0 * fine.step, size=(fine.size + 1) // 2,
                 resolution=fine.resolution),
            Grid(start=fine.start, step=4.0 * fine.step, size=(fine.size + 3) // 4,
                 resolution=fine.resolution))


def _sampled_optimum(sampled, effort, w, frame, mode, lam_guess, grid_step, keep_policy,
                     known=None):
    """
    :func:`sampled_optimum` with its multiplier and slope; ``known`` reuses another metric's.

    ``known`` (the :class:`_Sampled` of the other metric on the same chain of
    noise) is the answer itself when both metrics give the same chain, and
    otherwise the start of Newton steps on the fine grid: no family search.
    """
    chain, statistic, directions, rates, weight, _ = sampled_chain(sampled, effort, w, mode)
    target = frame.target
    fine, coarse, rough_grid = _grids(frame, grid_step or dp_step(chain, frame))
    if fine.size * chain.steps > feedback_dp.MAX_TABLE:
        raise ModelError('sample_time', f'the policy table of {chain.steps} steps x '
                         f'{fine.size} grid nodes exceeds {feedback_dp.MAX_TABLE} entries; '
                         'use a longer sample time')
    reference = fine.step == DP_MIN_STEP
    if reference:
        fine = dataclasses.replace(fine, resolution=REFERENCE_RESOLUTION)
        coarse, rough_grid = _nested(fine)
    if known is not None and not keep_policy and _same_chain(known.chain, chain):
        return known
    if known is not None and not keep_policy:
        try:
            return _sampled_from(known, chain, fine, coarse, frame, reference)
        except (ArithmeticError, ValueError):
            pass
    if lam_guess is None:
        lam_guess = _log_ratio(target, frame.base) / max(float(chain.gain.sum()),
                                                         np.finfo(float).tiny)
    # Coarse to fine: the root on a grid of spacing 2h starts Newton steps on the fine
    # grid.  The reference path brackets it by wide families on grids nested in the fine
    # one, whose Bellman dual (stationary in lambda) gives the coarse value at the fine
    # root; the others start from a local family on the coarse grid, whose policy
    # Lagrangian (stationary too) gives the coarse energy there.
    try:
        coarse_root = feedback_dp.search(chain, coarse, frame.start, frame.spread, target.q,
                                         target.p, lam_guess, rough=rough_grid,
                                         local=not reference, bellman=reference)
    except ArithmeticError:
        coarse_root = None
    if coarse_root is None:
        exact = feedback_dp.solve(chain, fine, frame.start, frame.spread, target.q, target.p,
                                  lam_guess, keep_policy=keep_policy)
        slope = math.nan
        rough = _coarse_dual(chain, coarse, frame, exact.lam, reference)
    else:
        exact = feedback_dp.solve(chain, fine, frame.start, frame.spread, target.q, target.p,
                                  math.exp(coarse_root.log_lam), keep_policy=keep_policy,
                                  slope=coarse_root.slope)
        rough = coarse_root.dual(math.log(exact.lam))
        slope = coarse_root.slope
        if not reference and exact.slope < 0.0:
            slope = exact.slope  # the fine grid's: the better start for the other metric
    policy = None
    if keep_policy:
        tables = exact.tables
        hit, miss = (tables.hit, tables.miss) if frame.sign > 0 else (tables.miss, tables.hit)
        policy = FeedbackPolicy(mode=mode, sample_time=sampled.chain.sample_time, grid=fine,
                                alpha=tables.alpha, event_probability=hit,
                                event_complement=miss, statistic=statistic,
                                directions=directions, rates=rates, weight=weight,
                                chain=chain, offset=frame.offset, scale=frame.scale,
                                sign=frame.sign)
    return _Sampled(energy=exact.energy, grid_error=abs(exact.energy - rough), policy=policy,
                    lam=exact.lam, slope=slope, chain=chain)


def _coarse_dual(chain, coarse, frame, lam, bellman=False):
    """
    Return the dual value on the coarse grid at ``lam``.

    The policy's Lagrangian ``E + lambda (q - q1)``, or with ``bellman`` the Bellman
    value's ``V - lambda q1`` (the reference path's).
    """
    tables = feedback_dp.backward(chain, coarse, lam)
    if bellman:
        return float(feedback_dp.at_start(coarse, tables.value, frame.start,
                                          frame.spread)[0]) - lam * frame.target.q
    cost, miss = feedback_dp.at_start(coarse, np.stack([tables.cost, tables.miss]),
                                      frame.start, frame.spread)
    return float(cost) + lam * (float(miss) - frame.target.q)


def _sampled_from(known, chain, fine, coarse, frame, reference):
    """
    Return the optimum (no policy) of a chain close to ``known``'s by Newton steps from its root.

    The reference path starts at ``known``'s multiplier and solves to
    :data:`.feedback_dp.PROBABILITY_RTOL`; the fast path starts at it times the ratio
    of the two metrics' summed gains, stops at :data:`LAGRANGIAN_RTOL` and reports the
    policy's Lagrangian.

    Raises
    ------
    ArithmeticError
        When the chains are not close (their gains differ by more than
        :data:`NEAR_CHAIN_RTOL`), or the steps diverge: the caller searches instead.

    """
    difference = float(np.abs(chain.gain - known.chain.gain).max())
    largest = max(float(known.chain.gain.max()), np.finfo(float).tiny)
    if not (np.array_equal(known.chain.variance, chain.variance) and math.isfinite(known.slope)
            and difference <= NEAR_CHAIN_RTOL * largest):
        raise ArithmeticError('the chains are not close')
    target = frame.target
    if reference:
        exact = feedback_dp.solve(chain, fine, frame.start, frame.spread, target.q, target.p,
                                  known.lam, slope=known.slope)
    else:
        # lambda scales as 1 / gain when all gains scale alike.
        guess = known.lam * float(known.chain.gain.sum()) / max(float(chain.gain.sum()),
                                                                np.finfo(float).tiny)
        exact = feedback_dp.solve(chain, fine, frame.start, frame.spread, target.q, target.p,
                                  guess, slope=known.slope, tolerance=LAGRANGIAN_RTOL)
    ratio = exact.lam / known.lam
    if not NEAR_CHAIN_LAMBDA[0] < ratio < NEAR_CHAIN_LAMBDA[1]:
        raise ArithmeticError('the multiplier moved too far for Newton steps')
    energy = exact.energy
    if not reference:
        energy += exact.lam * (exact.miss - target.q)
    rough = _coarse_dual(chain, coarse, frame, exact.lam, reference)
    return _Sampled(energy=energy, grid_error=abs(energy - rough), policy=None,
                    lam=exact.lam, slope=known.slope, chain=chain)


def _same_chain(first, second):
    """Whether two chains of the statistic agree to roundoff (then so do their optima)."""
    return (np.array_equal(first.variance, second.variance)
            and np.allclose(first.gain, second.gain, rtol=SAME_CHAIN_RTOL, atol=0.0))


def closed_loop(model, effort, horizon_gramians, target, base, w=None, sampled=None,
                mode='zoh', max_command=None, metrics=MODES, grid_step=None):
    """
    Answer the closed-loop question for one target: energies, bounds and the policy.

    Meant to be called by ``Solver.feedback`` with what the solver already has.

    Parameters
    ----------
    model : Model
        The plant (A, Sigma, x0, P0, threshold).
    effort : EffortFactor
        ``GramianCache.effort``.
    horizon_gramians : HorizonGramians
        ``GramianCache.horizon(T)``: ``e^{A T}``, ``V_T``, ``W_c``.
    target, base : Probability
        p1 and p0 (with complements).
    w : ndarray, shape (n,), optional
        Event normal; the model's by default.
    sampled : SampledGramians, optional
        ``GramianCache.sampled(T, dt)``: with it, the sampled optima and the policy.
    mode : {'zoh', 'discrete'}
        Metric of the returned policy.
    max_command : float or sequence of float, optional
        Limits ``|U_i| <= c_i`` of the policy's commands (a number: every input's);
        the multiplier saturates so that the command stays in the box along its
        direction, and the effect is evaluated.
    metrics : sequence of str
        Sampled metrics whose optimum is computed (``mode`` always is).
    grid_step : float, optional
        Spacing of the sampled dynamic program's grid [normalized units]; by
        default :func:`dp_step` of the chain.

    Returns
    -------
    ClosedLoop

    """
    if mode not in MODES:
        raise ModelError('mode', f'must be one of {", ".join(MODES)}, got {mode!r}')
    max_command = command_limits(max_command, model.input_dim)
    w = model.w if w is None else np.asarray(w, dtype=float)
    horizon = horizon_gramians.horizon
    frame = terminal_frame(model, horizon_gramians, target, base, w)
    gap = quantile_gap(base, target)
    e_open = min_energy(gap, float(w @ horizon_gramians.W @ w) / (
        frame.scale ** 2 * (1.0 + frame.spread)))
    kl = binary_kl(target, base)
    kappas = kappa_range(model.A, model.Sigma, effort.gram_weight, w, horizon)
    floor = kl if model.R is None else kappas.kappa_min * kl
    common = {'kl_floor': floor, 'kl_divergence': kl, 'kappa_min': kappas.kappa_min,
              'kappa_max': kappas.kappa_max, 'kappa_constant': kappas.constant,
              'p0': base.p, 'q0': base.q, 'p1': target.p, 'q1': target.q,
              'horizon': horizon, 'max_command': max_command}
    if gap == 0.0 or not is_reachable(horizon_gramians, w):
        energy = 0.0 if gap == 0.0 else math.inf
        reason = '' if gap == 0.0 else 'direction w is not reachable on the horizon'
        result = FeedbackResult(feasible=gap == 0.0, e_min_feedback=energy,
                                e_min_feedback_error=0.0, e_min=e_open, feedback_ratio=(
                                    1.0 if gap == 0.0 else math.nan), lam=0.0,
                                method='trivial', reason=reason, **common)
        return ClosedLoop(result=result, policy=None, frame=frame)
    energy, error, lam, method = _continuous(model, effort, horizon, w, frame, kappas, kl)
    slack = error + 1e-12 * max(e_open, 1.0)
    if not floor - slack <= energy <= e_open + slack:
        # Outside kappa_min kl <= E_fb <= E_open: the solver has failed; never print it.
        raise NumericalLimitError('p1', f'the closed-loop optimum {energy:.6g} (estimated error '
                                  f'{error:.2g}) lies outside its bounds [{floor:.6g}, '
                                  f'{e_open:.6g}]: refused', error / max(abs(energy), 1e-300))
    sampled_fields = {}
    policy = None
    if sampled is not None:
        sampled_fields.update(sample_time=sampled.chain.sample_time, steps=sampled.steps,
                              mode=mode)
        known = None
        # The policy's metric first; the other starts from its multiplier (or is it).
        for metric in (mode,) + tuple(item for item in MODES if item != mode):
            if metric != mode and metric not in metrics:
                continue
            found = _sampled_optimum(sampled, effort, w, frame, metric, lam, grid_step,
                                     keep_policy=metric == mode, known=known)
            known = found
            sampled_fields[f'e_min_feedback_{metric}'] = found.energy
            sampled_fields[f'e_min_feedback_{metric}_grid_error'] = found.grid_error
            sampled_fields[f'e_min_{metric}'] = min_energy(
                gap, float(w @ (sampled.W_zoh if metric == 'zoh' else sampled.W_discrete) @ w)
                / (frame.scale ** 2 * (1.0 + frame.spread)))
            policy = found.policy if metric == mode else policy
        if max_command is not None:
            policy = policy.with_max_command(max_command)
            clipped, p, q = policy.evaluate(frame.start, frame.spread)
            sampled_fields.update(p1_clipped=p, q1_clipped=q, energy_clipped=clipped)
    result = FeedbackResult(feasible=True, e_min_feedback=energy, e_min_feedback_error=error,
                            e_min=e_open, feedback_ratio=energy / e_open if e_open else 1.0,
                            lam=lam, method=method, **common, **sampled_fields)
    return ClosedLoop(result=result, policy=policy, frame=frame)
