"""
The solver: one model, its Gramians cached per (horizon, sample time), O(n^2) queries.

Every answer of the command line and of the ROS node comes from a
:class:`Solver` method, so offline and online numbers are the same.
"""

from dataclasses import dataclass
import math
from typing import Optional

import numpy as np

# GramianCache and its records are re-exported: callers import them from this module too.
from .cache import (GramianCache, HorizonGramians, MAX_NORM_HORIZON,  # noqa: F401
                    SampledGramians)
from .control import ContinuousControl, zoh_sequence
from .equality import min_energy, Probability, quantile_gap, quantile_reach, resolve
from .errors import ModelError
from .inputs import as_count, as_scalar, is_empty
from .model import (MAX_STEPS, Model, request_direction, request_horizon, request_sample_time,
                    steps_for)
from .results import EnergyResult, PlanResult, ProbabilityResult, SnrResult
from .threads import blas_threads_for

__all__ = ['ACCURACY_RTOL', 'DEFAULT_MAX_PLAN_STEPS', 'GramianCache', 'MODES', 'resolution',
           'Solver', 'solver_for']

#: A computed ``w^T G w`` is trusted when its estimated relative error
#: ``(k + 1) eps lambda_max(G) |w|^2 / w^T G w`` (k doublings) is at most this.
#: ``w`` is reachable when ``w^T W_c w`` is resolved from zero to this accuracy;
#: a terminal variance ``w^T V_T w`` that is not resolved is refused.
ACCURACY_RTOL = 1e-6
_EPS = float(np.finfo(float).eps)
#: Plan modes: the energy metric the ZOH sequence minimizes.
MODES = ('zoh', 'discrete')
#: Default of the largest number of steps a plan may have (the node's ``max_plan_steps``).
DEFAULT_MAX_PLAN_STEPS = 1_000_000


def resolution(value, largest, w, doublings):
    """
    Estimate the relative error of a computed quadratic form ``w^T G w``.

    Rounding leaves an absolute error of about ``(k + 1) eps lambda_max(G) |w|^2``
    after k doublings, so the relative error is that over ``w^T G w``
    (infinite when the computed form is not positive).
    """
    if not value > 0.0:
        return math.inf
    return (doublings + 1) * _EPS * largest * float(w @ w) / value


@dataclass(frozen=True)
class _Terminal:
    """
    Statistics of ``w^T X_T`` for one query, kept for the unit direction.

    The event ``{w^T X_T >= a}`` is ``{u^T X_T >= a / |w|}`` with ``u = w / |w|``;
    working with u keeps every quadratic form away from overflow and underflow.
    """

    w: np.ndarray
    unit: np.ndarray
    norm: float
    horizon: float
    gramians: HorizonGramians
    variance: float
    controllability: float
    z0: float
    reachable: bool

    @property
    def w_v_w(self):
        """Terminal variance of ``w^T X_T``."""
        return self.norm * self.norm * self.variance

    @property
    def w_wc_w(self):
        """``w^T W_c w``."""
        return self.norm * self.norm * self.controllability

    @property
    def r2(self):
        """``R_T^2``, 0 when unreachable."""
        return self.controllability / self.variance if self.reachable else 0.0

    def ratio(self, gram, largest, count):
        """``u^T G u / u^T V u`` of a sampled Gramian, 0 when not resolved."""
        form = float(self.unit @ gram @ self.unit)
        return form / self.variance if _reachable(form, largest, self.unit, count) else 0.0


def _reachable(w_gram_w, largest, w, count):
    return resolution(w_gram_w, largest, w, count) <= ACCURACY_RTOL


def _unit(w):
    scale = float(np.abs(w).max())
    scaled = w / scale
    length = math.sqrt(float(scaled @ scaled))
    return scaled / length, scale * length


class Solver:
    """
    Answers the design questions for one :class:`Model`.

    Parameters
    ----------
    model : Model
    cache : GramianCache, optional
        Reused when the plant is the same (a new x0, w or threshold costs nothing).
    max_plan_steps : int, optional
        Largest number of ZOH steps :meth:`plan` computes (default
        :data:`DEFAULT_MAX_PLAN_STEPS`); the command line and the node pass
        their ``max_plan_steps`` here, so both refuse the same plans.

    Raises
    ------
    ModelError
        When ``max_plan_steps`` is not an integer from 1 to ``MAX_STEPS``.

    """

    def __init__(self, model, cache=None, max_plan_steps=None):
        if cache is None or not model.same_plant(cache.plant):
            cache = GramianCache(model)
        self.model = model
        self.cache = cache
        self.max_plan_steps = DEFAULT_MAX_PLAN_STEPS if max_plan_steps is None else as_count(
            'max_plan_steps', max_plan_steps, largest=MAX_STEPS)
        # The model is immutable: the statistics of its own w and horizon are kept.
        self._defaults = {}

    def with_model(self, model):
        """Return a solver for ``model``, keeping these Gramians when the plant is unchanged."""
        return Solver(model, self.cache, self.max_plan_steps)

    def with_max_plan_steps(self, max_plan_steps):
        """Return a solver for the same model and Gramians with another plan step limit."""
        solver = Solver(self.model, self.cache, max_plan_steps)
        solver._defaults = self._defaults
        return solver

    def warm(self):
        """Compute the configured horizon's (and sample time's) Gramians now; return self."""
        self.cache.horizon(self.model.horizon)
        if self.model.sample_time is not None:
            self.cache.sampled(self.model.horizon, self.model.sample_time)
        return self

    # -- queries -------------------------------------------------------------------------

    def _terminal(self, w, horizon):
        default = is_empty(w) and (horizon is None or (
            isinstance(horizon, float) and horizon in (0.0, self.model.horizon)))
        terminal = self._defaults.get('terminal') if default else None
        if terminal is None:
            terminal = self._new_terminal(w, horizon)
            if default:
                self._defaults['terminal'] = terminal
        return terminal

    def _companion(self, terminal):
        """Return ``(sampled, r2_zoh, r2_discrete)`` for the configured sample time, or None."""
        default = terminal is self._defaults.get('terminal')
        if default and 'companion' in self._defaults:
            return self._defaults['companion']
        sampled = self._sampled_companion(terminal)
        companion = None if sampled is None else (
            sampled, terminal.ratio(sampled.W_zoh, sampled.W_zoh_max, sampled.doublings),
            terminal.ratio(sampled.W_discrete, sampled.W_discrete_max, sampled.doublings))
        if default:
            self._defaults['companion'] = companion
        return companion

    def _new_terminal(self, w, horizon):
        model = self.model
        w = request_direction(model, w)
        horizon = request_horizon(model, horizon)
        grams = self.cache.horizon(horizon)
        unit, norm = _unit(w)
        controllability = float(unit @ grams.W @ unit)
        variance = float(unit @ grams.V @ unit)
        error = resolution(variance, grams.V_max, unit, grams.doublings)
        if error > ACCURACY_RTOL:
            raise ModelError(
                'w', f'the terminal variance of this direction, u^T V_T u = {variance:.3g} for '
                f'u = w / |w|, cannot be resolved on [0, {horizon!r}]: lambda_max(V_T) = '
                f'{grams.V_max:.3g} (growing modes of A), estimated relative error '
                f'{min(error, 1.0):.1g}; shorten the horizon or choose another w')
        costate = grams.transition.T @ unit
        if model.P0 is not None:
            with np.errstate(over='ignore', invalid='ignore'):
                variance += float(costate @ model.P0 @ costate)
            if not math.isfinite(variance):
                raise ModelError('initial_state.P0', 'the terminal variance e^(AT) P0 e^(A^T T) '
                                 f'exceeds the floating-point range on [0, {horizon!r}]')
        with np.errstate(over='ignore', invalid='ignore'):
            mean = float(costate @ model.x0)
            z0 = (mean - model.threshold / norm) / math.sqrt(variance)
        if not math.isfinite(z0):
            raise ModelError('initial_state.x0', 'the baseline mean of w^T X_T relative to '
                             'event.threshold exceeds the floating-point range')
        if not (np.finfo(float).tiny <= norm * norm * variance < math.inf):
            raise ModelError('w', f'|w| = {norm:.3g} is too extreme for w^T V w to be '
                             'represented; scale w and event.threshold together')
        return _Terminal(w=w, unit=unit, norm=norm, horizon=horizon, gramians=grams,
                         variance=variance, controllability=controllability, z0=z0,
                         reachable=_reachable(controllability, grams.W_max, unit,
                                              grams.doublings))

    def _sampled(self, horizon, sample_time, field='horizon'):
        try:
            return self.cache.sampled(horizon, sample_time)
        except ModelError as error:
            if error.field == 'sample_time':
                raise ModelError(field, error.reason) from None
            raise

    def _sampled_companion(self, terminal):
        """
        Return the sampled Gramians for the configured sample time, or None.

        None without a sample time, and for a requested horizon that the sample
        time does not divide: the continuous answer stands, without sampled figures.
        """
        dt = self.model.sample_time
        if dt is None:
            return None
        if terminal.horizon != self.model.horizon:
            try:
                steps_for(terminal.horizon, dt, 'horizon')
            except ModelError:
                return None
        return self._sampled(terminal.horizon, dt)

    def _baseline(self, terminal, p0, q0):
        return resolve('p0', p0, q0) or Probability.from_z(terminal.z0)

    def snr(self, w=None, horizon=None):
        """Controllability-to-noise ratio ``R_T^2(w)``; see :class:`SnrResult`."""
        terminal = self._terminal(w, horizon)
        companion = self._companion(terminal)
        dt = None if companion is None else self.model.sample_time
        r2_zoh = r2_discrete = None
        if companion is not None:
            _, r2_zoh, r2_discrete = companion
        return SnrResult(r2=terminal.r2,
                         w_wc_w=terminal.w_wc_w, w_v_w=terminal.w_v_w,
                         reachable=terminal.reachable,
                         horizon=terminal.horizon, sample_time=dt, r2_zoh=r2_zoh,
                         r2_discrete=r2_discrete, reason=self._unreachable_reason(terminal))

    @staticmethod
    def _unreachable_reason(terminal):
        if terminal.reachable:
            return ''
        floor = (terminal.gramians.doublings + 1) * _EPS * terminal.gramians.W_max * (
            terminal.norm * terminal.norm) / ACCURACY_RTOL
        return (f'direction w is not reachable on [0, {terminal.horizon!r}]: w^T W_c w = '
                f'{terminal.w_wc_w:.3g} is not resolved from zero (needs > {floor:.3g} for '
                f'relative accuracy {ACCURACY_RTOL:g})')

    def min_energy(self, p1=None, q1=None, p0=None, q0=None, w=None, horizon=None):
        """
        Minimal energy from p0 to p1 (the quantile-energy equality); see :class:`EnergyResult`.

        Parameters
        ----------
        p1, q1 : float, optional
            Target probability of ``{w^T X_T >= threshold}`` or its complement (one is needed).
        p0, q0 : float, optional
            Baseline probability or complement; by default computed from the model.
        w : array_like, shape (n,), optional
            Event normal; the model's by default.
        horizon : float, optional
            T [s]; the model's by default.

        """
        target = resolve('p1', p1, q1)
        if target is None:
            raise ModelError('p1', 'give the target probability p1 or its complement q1')
        terminal = self._terminal(w, horizon)
        base = self._baseline(terminal, p0, q0)
        gap = quantile_gap(base, target)
        reach = terminal.reachable or gap == 0.0
        r2 = terminal.r2
        shift = gap * math.sqrt(terminal.variance) * terminal.norm
        if terminal.reachable:
            beta = gap * math.sqrt(terminal.variance) / terminal.controllability / terminal.norm
        else:
            beta = 0.0 if gap == 0.0 else math.inf
        companion = self._companion(terminal)
        dt = None if companion is None else self.model.sample_time
        e_zoh = e_discrete = steps = None
        if companion is not None:
            sampled, r2_zoh, r2_discrete = companion
            steps = sampled.steps
            e_zoh = min_energy(gap, r2_zoh)
            e_discrete = min_energy(gap, r2_discrete)
        return EnergyResult(
            feasible=reach, e_min=min_energy(gap, r2), r2=r2, p0=base.p, q0=base.q, p1=target.p,
            q1=target.q, z_gap=gap, beta=beta, shift=shift, w_wc_w=terminal.w_wc_w,
            w_v_w=terminal.w_v_w, horizon=terminal.horizon, sample_time=dt, steps=steps,
            e_min_zoh=e_zoh, e_min_discrete=e_discrete,
            reason='' if reach else self._unreachable_reason(terminal))

    def probability_at_energy(self, energy, p0=None, q0=None, w=None, horizon=None):
        """
        Highest and lowest probabilities reachable with an energy budget.

        See :class:`ProbabilityResult`.

        ``p1_max = Phi(z0 + sqrt(2 E R_T^2))``, ``p1_min = Phi(z0 - sqrt(2 E R_T^2))``.
        """
        energy = as_scalar('energy', energy, positive=True)
        terminal = self._terminal(w, horizon)
        base = self._baseline(terminal, p0, q0)
        r2 = terminal.r2
        z_shift = quantile_reach(energy, r2)
        high = Probability.from_z(base.z + z_shift) if z_shift else base
        low = Probability.from_z(base.z - z_shift) if z_shift else base
        return ProbabilityResult(energy=energy, p1_max=high.p, q1_max=high.q, p1_min=low.p,
                                 q1_min=low.q, p0=base.p, q0=base.q, r2=r2, z_shift=z_shift,
                                 reachable=terminal.reachable, horizon=terminal.horizon)

    def matched_filter(self, p1=None, q1=None, p0=None, q0=None, w=None, horizon=None):
        """
        Return the continuous optimal control ``u*(t) = beta K e^{A^T (T - t)} w``.

        See :class:`ContinuousControl`.

        Raises
        ------
        ModelError
            When the direction is unreachable and ``p1 != p0``.

        """
        result = self.min_energy(p1=p1, q1=q1, p0=p0, q0=q0, w=w, horizon=horizon)
        if not result.feasible:
            raise ModelError('w', result.reason)
        w = request_direction(self.model, w)
        return ContinuousControl(A=self.model.A, gain=self.cache.effort.gain, w=w,
                                 horizon=result.horizon, beta=result.beta, energy=result.e_min,
                                 shift=result.shift)

    def plan(self, p1=None, q1=None, p0=None, q0=None, w=None, horizon=None, sample_time=None,
             mode='zoh'):
        """
        Return the optimal ZOH command sequence for one metric; see :class:`PlanResult`.

        Parameters
        ----------
        p1, q1, p0, q0, w, horizon
            As in :meth:`min_energy`.
        mode : {'zoh', 'discrete'}
            ``zoh`` minimizes the true continuous energy ``1/2 sum dt U^T M U``;
            ``discrete`` the chain's ``1/2 sum U^T M_d U`` (Theorem 2).
        sample_time : float, optional
            dt [s]; the model's by default.  ``horizon / dt`` must be an integer.

        Raises
        ------
        ModelError
            Bad input, no sample time, or an unreachable direction with ``p1 != p0``.

        """
        mode = mode or 'zoh'
        if mode not in MODES:
            raise ModelError('mode', f'must be one of {", ".join(MODES)}, got {mode!r}')
        target = resolve('p1', p1, q1)
        if target is None:
            raise ModelError('p1', 'give the target probability p1 or its complement q1')
        dt = request_sample_time(self.model, sample_time)
        if dt is None:
            raise ModelError('sample_time', 'no sample time is configured; give one')
        terminal = self._terminal(w, horizon)
        field = 'horizon' if sample_time in (None, 0.0) and horizon not in (None, 0.0) else (
            'sample_time')
        steps = steps_for(terminal.horizon, dt, field)
        if steps > self.max_plan_steps:
            raise ModelError(field, f'the plan would have {steps} steps, more than '
                             f'max_plan_steps = {self.max_plan_steps}')
        sampled = self._sampled(terminal.horizon, dt, field=field)
        chain = sampled.chain
        base = self._baseline(terminal, p0, q0)
        gap = quantile_gap(base, target)
        shift = gap * math.sqrt(terminal.variance)
        if mode == 'zoh':
            gain, weight = sampled.gain_zoh, chain.sample_time * self.cache.effort.weight
            gram, largest = sampled.W_zoh, sampled.W_zoh_max
        else:
            gain, weight = sampled.chain_effort.gain, sampled.chain_effort.weight
            gram, largest = sampled.W_discrete, sampled.W_discrete_max
        w_gram_w = float(terminal.unit @ gram @ terminal.unit)
        reachable = _reachable(w_gram_w, largest, terminal.unit, sampled.doublings)
        if gap == 0.0:
            u, energy, realized = np.zeros((sampled.steps, self.model.input_dim)), 0.0, 0.0
        elif not reachable:
            raise ModelError('w', f'direction w is not reachable with sample time {dt!r} '
                             f'(u^T W u = {w_gram_w:.3g} for u = w / |w| is not resolved from '
                             'zero)')
        else:
            with blas_threads_for(self.model.state_dim):
                u, energy, realized = zoh_sequence(chain.A_d, chain.B_d, gain, weight,
                                                   terminal.unit, shift, w_gram_w, sampled.steps)
        return PlanResult(mode=mode, sample_time=dt, steps=sampled.steps, input_dim=u.shape[1],
                          u=u,
                          energy=energy, e_min=min_energy(gap, w_gram_w / terminal.variance),
                          shift=realized * terminal.norm, target_shift=shift * terminal.norm,
                          p0=base.p, q0=base.q, p1=target.p, q1=target.q,
                          r2=terminal.r2,
                          horizon=terminal.horizon,
                          w=terminal.w.tolist(), threshold=self.model.threshold)


def solver_for(model: Model, previous: Optional[Solver] = None, max_plan_steps=None):
    """
    Return a warmed solver for ``model``, reusing ``previous``'s Gramians for the same plant.

    ``max_plan_steps`` defaults to ``previous``'s limit (or :data:`DEFAULT_MAX_PLAN_STEPS`).
    """
    if max_plan_steps is None and previous is not None:
        max_plan_steps = previous.max_plan_steps
    cache = previous.cache if previous is not None else None
    return Solver(model, cache, max_plan_steps).warm()
