"""
The solver: one model, its Gramians cached per (horizon, sample time), O(n^2) queries.

Every answer of the command line and of the ROS node comes from a
:class:`Solver` method, so offline and online numbers are the same.  The
Gramians are those of the model's schedule (:class:`ScheduleGramians`): for a
constant plant its one segment's :class:`GramianCache` records themselves.
"""

import dataclasses
import math
from typing import Optional

# GramianCache and its records are re-exported: callers import them from this module too.
from .cache import (GramianCache, HorizonGramians, MAX_NORM_HORIZON,  # noqa: F401
                    SampledGramians)
from .control import ContinuousControl
from .equality import gap_error, min_energy, Probability, quantile_gap, quantile_reach, resolve
from .errors import ModelError, NumericalLimitError
from .feedback_memo import array_key, Memo
from .inputs import as_count, as_scalar, is_empty
from .model import (MAX_STEPS, Model, request_direction, request_horizon, request_sample_time,
                    steps_for)
from .plans import MAX_PLAN_VALUES, mode_and_target, MODES, sampled_plan
from .results import EnergyResult, ProbabilityResult, SnrResult
from .schedule import same_gramians, ScheduleFeedbackError
from .schedule_control import schedule_control
from .schedule_gramians import ScheduleGramians
from .terminal import ACCURACY_RTOL, terminal_statistics

__all__ = ['ACCURACY_RTOL', 'DEFAULT_MAX_PLAN_STEPS', 'GramianCache', 'MAX_PLAN_VALUES',
           'MODES', 'Solver', 'solver_for']

#: Default of the largest number of steps a plan may have (the node's ``max_plan_steps``).
DEFAULT_MAX_PLAN_STEPS = 1_000_000
#: Closed-loop answers (each with its policy table) a solver keeps.
FEEDBACK_MEMO_SIZE = 16


class Solver:
    """
    Answers the design questions for one :class:`Model`.

    Parameters
    ----------
    model : Model
    cache : ScheduleGramians or GramianCache, optional
        Reused when the plant is the same (a new x0, w or threshold costs nothing);
        a constant plant's ``GramianCache`` is shared as its one segment's.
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
        if isinstance(cache, GramianCache):  # a constant plant's own cache: shared
            cache = ScheduleGramians(cache.plant.schedule, caches=(cache,))
        if cache is None or not same_gramians(cache.schedule, model.schedule):
            cache = ScheduleGramians(model.schedule)
        self.model = model
        self.cache = cache
        self.max_plan_steps = DEFAULT_MAX_PLAN_STEPS if max_plan_steps is None else as_count(
            'max_plan_steps', max_plan_steps, largest=MAX_STEPS)
        # The model is immutable: the statistics of its own w and horizon are kept.
        self._defaults = {}
        # Closed-loop answers (with their policies) per target, w, horizon and mode.
        self._closed_loops = Memo(FEEDBACK_MEMO_SIZE)

    def with_model(self, model):
        """Return a solver for ``model``, keeping these Gramians when the plant is unchanged."""
        return Solver(model, self.cache, self.max_plan_steps)

    def with_max_plan_steps(self, max_plan_steps):
        """Return a solver for the same model and Gramians with another plan step limit."""
        solver = Solver(self.model, self.cache, max_plan_steps)
        solver._defaults = self._defaults
        solver._closed_loops = self._closed_loops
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
            w = request_direction(self.model, w)
            horizon = request_horizon(self.model, horizon)
            terminal = terminal_statistics(self.model, self.cache.horizon(horizon), w, horizon)
            if default:
                self._defaults['terminal'] = terminal
        return terminal

    def _companion(self, terminal):
        """Return ``(sampled or None, zoh ratio, discrete ratio, reason)`` for the sample time."""
        default = terminal is self._defaults.get('terminal')
        if default and 'companion' in self._defaults:
            return self._defaults['companion']
        sampled, reason = self._sampled_companion(terminal)
        if sampled is None:
            companion = (None, None, None, reason)
        else:
            dt = self.model.sample_time
            zoh = terminal.sampled_ratio(sampled.W_zoh_factor, 'zoh', dt)
            discrete = terminal.sampled_ratio(sampled.W_discrete_factor, 'discrete', dt)
            reason = '; '.join(item.reason for item in (zoh, discrete) if item.reason)
            companion = (sampled, zoh, discrete, reason)
        if default:
            self._defaults['companion'] = companion
        return companion

    def _sampled(self, horizon, sample_time, field='horizon'):
        try:
            return self.cache.sampled(horizon, sample_time)
        except ModelError as error:
            if error.field == 'sample_time':
                raise type(error)(field, error.reason) from None
            raise

    def _sampled_companion(self, terminal):
        """
        Return ``(sampled Gramians, '')`` for the configured sample time, or ``(None, reason)``.

        None without a sample time (and no reason), and for a requested horizon
        that the sample time does not divide: the continuous answer stands.
        """
        dt = self.model.sample_time
        if dt is None:
            return None, ''
        if terminal.horizon != self.model.horizon:
            try:
                steps_for(terminal.horizon, dt, 'horizon')
            except ModelError as error:
                return None, f'no sampled figures: {error.reason}'
        return self._sampled(terminal.horizon, dt), ''

    def _baseline(self, terminal, p0, q0):
        given = resolve('p0', p0, q0)
        if given is not None:
            return given, 0.0
        return Probability.from_z(terminal.z0), terminal.z0_error

    def snr(self, w=None, horizon=None):
        """
        Controllability-to-noise ratio ``R_T^2(w)``; see :class:`SnrResult`.

        Raises
        ------
        NumericalLimitError
            When ``w^T W_c w`` or ``w^T V w`` is resolved from zero but not to
            :data:`ACCURACY_RTOL` (the reason carries the estimate).

        """
        terminal = self._terminal(w, horizon)
        terminal.check_resolved()
        sampled, zoh, discrete, sampled_reason = self._companion(terminal)
        return SnrResult(r2=terminal.r2, w_wc_w=terminal.w_wc_w, w_v_w=terminal.w_v_w,
                         horizon=terminal.horizon, reachable=terminal.reachable,
                         rel_error_estimate=terminal.r2_error if terminal.reachable else None,
                         sample_time=None if sampled is None else self.model.sample_time,
                         r2_zoh=None if zoh is None else zoh.r2,
                         r2_discrete=None if discrete is None else discrete.r2,
                         rel_error_estimate_zoh=None if zoh is None else zoh.rel_error,
                         rel_error_estimate_discrete=(None if discrete is None
                                                      else discrete.rel_error),
                         sampled_reason=sampled_reason,
                         reason=terminal.unreachable_reason())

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

        Raises
        ------
        NumericalLimitError
            When an estimated relative error exceeds :data:`ACCURACY_RTOL`.

        """
        target = resolve('p1', p1, q1)
        if target is None:
            raise ModelError('p1', 'give the target probability p1 or its complement q1')
        terminal = self._terminal(w, horizon)
        base, z0_error = self._baseline(terminal, p0, q0)
        gap = quantile_gap(base, target)
        if gap != 0.0:
            terminal.check_resolved()
        reach = terminal.reachable or gap == 0.0
        gap_part = 2.0 * gap_error(base, target, gap, z0_error) / abs(gap) if gap else 0.0
        error = None if not reach else (terminal.r2_error + gap_part if gap else 0.0)
        if error is not None and error > ACCURACY_RTOL:
            raise NumericalLimitError('p1', f'the quantile gap {gap:.3g} has an estimated '
                                      f'relative error of {0.5 * gap_part:.2g}; E_min is '
                                      f'refused (estimated relative error {error:.2g})', error)
        shift = gap * math.sqrt(terminal.variance) * terminal.norm
        if terminal.reachable:
            beta = gap * math.sqrt(terminal.variance) / terminal.controllability / terminal.norm
        else:
            beta = 0.0 if gap == 0.0 else math.inf
        sampled, zoh, discrete, sampled_reason = self._companion(terminal)
        figures = {}
        if sampled is not None:
            for name, ratio in (('zoh', zoh), ('discrete', discrete)):
                energy = None if ratio.r2 is None else min_energy(gap, ratio.r2)
                figures[f'e_min_{name}'] = 0.0 if gap == 0.0 else energy
                figures[f'rel_error_estimate_{name}'] = (
                    None if ratio.rel_error is None else ratio.rel_error + gap_part)
        return EnergyResult(
            r2=terminal.r2, w_wc_w=terminal.w_wc_w, w_v_w=terminal.w_v_w,
            horizon=terminal.horizon, feasible=reach, e_min=min_energy(gap, terminal.r2),
            rel_error_estimate=error, p0=base.p, q0=base.q, p1=target.p, q1=target.q,
            z_gap=gap, beta=beta, shift=shift,
            sample_time=None if sampled is None else self.model.sample_time,
            steps=None if sampled is None else sampled.steps, sampled_reason=sampled_reason,
            reason='' if reach else terminal.unreachable_reason(), **figures)

    def probability_at_energy(self, energy, p0=None, q0=None, w=None, horizon=None):
        """
        Highest and lowest probabilities reachable with an energy budget.

        See :class:`ProbabilityResult`.

        ``p1_max = Phi(z0 + sqrt(2 E R_T^2))``, ``p1_min = Phi(z0 - sqrt(2 E R_T^2))``.
        """
        energy = as_scalar('energy', energy, positive=True)
        terminal = self._terminal(w, horizon)
        if energy > 0.0:
            terminal.check_resolved()
        base, _ = self._baseline(terminal, p0, q0)
        r2 = terminal.r2
        z_shift = quantile_reach(energy, r2)
        high = Probability.from_z(base.z + z_shift) if z_shift else base
        low = Probability.from_z(base.z - z_shift) if z_shift else base
        return ProbabilityResult(energy=energy, p1_max=high.p, q1_max=high.q, p1_min=low.p,
                                 q1_min=low.q, p0=base.p, q0=base.q, r2=r2, z_shift=z_shift,
                                 reachable=terminal.reachable, horizon=terminal.horizon,
                                 rel_error_estimate=(terminal.r2_error if terminal.reachable
                                                     else None))

    def matched_filter(self, p1=None, q1=None, p0=None, q0=None, w=None, horizon=None):
        """
        Return the continuous optimal control ``u*(t) = beta K e^{A^T (T - t)} w``.

        See :class:`ContinuousControl`; for a schedule of segments the piecewise
        filter :class:`~qeelgs_ros.engine.schedule_control.ScheduleControl` (the
        same ``at(times)``, energy and shift).

        Raises
        ------
        ModelError
            When the direction is unreachable and ``p1 != p0``.

        """
        result = self.min_energy(p1=p1, q1=q1, p0=p0, q0=q0, w=w, horizon=horizon)
        if not result.feasible:
            raise ModelError('w', result.reason)
        w = request_direction(self.model, w)
        if len(self.model.schedule) > 1:
            control = schedule_control(self.cache.horizon(result.horizon), self.cache, w,
                                       result.beta, result.horizon)
            return dataclasses.replace(control, energy=result.e_min, shift=result.shift)
        return ContinuousControl(A=self.model.A, gain=self.cache.effort.gain, w=w,
                                 horizon=result.horizon, beta=result.beta, energy=result.e_min,
                                 shift=result.shift)

    def feedback(self, p1=None, q1=None, p0=None, q0=None, w=None, horizon=None,
                 sample_time=None, mode='zoh', max_command=None, limit_steps=False):
        """
        Closed-loop minimum energies and the sampled feedback policy; see :class:`ClosedLoop`.

        Parameters
        ----------
        p1, q1, p0, q0, w, horizon
            As in :meth:`min_energy`.
        sample_time : float, optional
            dt [s] of the sampled optima and the policy; the model's by default.
            Without one (or when it does not divide the horizon) only the
            continuous figures are computed and the policy is None.
        mode : {'zoh', 'discrete'}
            Metric whose policy is returned (both sampled optima are computed).
        max_command : float or sequence of float, optional
            Limits ``|U_i| <= c_i`` of the policy's commands, one for every input
            or one per input; what the limited policy reaches and costs is in the
            result.
        limit_steps : bool
            Refuse, as :meth:`plan` does, a sampled policy of more than
            ``max_plan_steps`` steps (the policy is a plan of that many steps).

        Returns
        -------
        ClosedLoop
            ``result`` (a ``FeedbackResult``), ``policy`` and the normalized frame.
            Cached: the same question returns the same object.

        Raises
        ------
        ModelError
            Bad input.
        NumericalLimitError
            When ``R_T^2`` is not resolved to :data:`ACCURACY_RTOL`.
        ScheduleFeedbackError
            For a schedule of several segments (the closed loop takes one plant).

        """
        mode, target = mode_and_target(mode, p1, q1)
        self._check_closed_loop()
        from .feedback_policy import command_limits  # on use, as closed_loop below
        max_command = command_limits(max_command, self.model.input_dim)
        terminal = self._terminal(w, horizon)
        base, _ = self._baseline(terminal, p0, q0)
        if quantile_gap(base, target) != 0.0:
            terminal.check_resolved()
        dt = request_sample_time(self.model, sample_time)
        sampled = None
        if dt is not None:
            field = 'sample_time' if sample_time not in (None, 0.0) else 'horizon'
            if limit_steps:
                self._check_steps(terminal.horizon, dt, horizon, sample_time)
            if sample_time not in (None, 0.0) or terminal.horizon == self.model.horizon:
                steps_for(terminal.horizon, dt, field)
                sampled = self._sampled(terminal.horizon, dt, field=field)
            else:
                sampled, _ = self._sampled_companion(terminal)
        key = array_key(target.p, target.q, base.p, base.q, terminal.w, terminal.horizon,
                        None if sampled is None else dt, mode, max_command)

        def build():
            # Imported on use: scipy.optimize and scipy.interpolate stay out of start-up.
            from .feedback import closed_loop
            # The constant plant's own SampledGramians: the closed loop takes one chain.
            return closed_loop(self.model, self.cache.effort, self.cache.horizon(
                terminal.horizon), target, base, w=terminal.w,
                sampled=None if sampled is None else sampled.constant, mode=mode,
                max_command=max_command)
        return self._closed_loops.get(key, build)

    def _check_closed_loop(self):
        """Refuse the closed loop of a schedule of several segments (its reason, typed)."""
        if len(self.model.schedule) > 1:
            raise ScheduleFeedbackError(self.model.schedule)

    def _check_steps(self, horizon, dt, requested_horizon, requested_sample_time):
        """
        Return ``(field, steps)`` of a plan or policy; refuse more than ``max_plan_steps``.

        The field blamed is ``horizon`` when only the horizon was given, else ``sample_time``.
        """
        field = 'horizon' if requested_sample_time in (None, 0.0) and requested_horizon not in (
            None, 0.0) else 'sample_time'
        steps = steps_for(horizon, dt, field)
        if steps > self.max_plan_steps:
            raise ModelError(field, f'the plan would have {steps} steps, more than '
                             f'max_plan_steps = {self.max_plan_steps}')
        return field, steps

    def tradeoff(self, p1=None, q1=None, energy=None, p0=None, q0=None, w=None, horizon=None):
        """
        Open-loop and feedback energies for an array of targets, or probabilities for budgets.

        Exactly one of ``p1``, ``q1`` (arrays of targets) and ``energy`` (an
        array of budgets >= 0) is given; ``p0``, ``q0``, ``w``, ``horizon`` as
        in :meth:`min_energy`.  One vectorized call; see ``TradeoffResult``.
        Refused (:class:`ScheduleFeedbackError`) for a schedule of several segments.
        """
        self._check_closed_loop()
        terminal = self._terminal(w, horizon)
        terminal.check_resolved()
        base, _ = self._baseline(terminal, p0, q0)
        from .feedback_tradeoff import tradeoff
        return tradeoff(self.model, self.cache.effort, self.cache.horizon(terminal.horizon),
                        base, w=terminal.w, p1=p1, q1=q1, energy=energy)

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
            Bad input, no sample time, more than ``max_plan_steps`` steps or
            :data:`MAX_PLAN_VALUES` values, or an unreachable direction with ``p1 != p0``.
        NumericalLimitError
            When the plan's estimated relative error exceeds :data:`ACCURACY_RTOL`.

        """
        mode, target = mode_and_target(mode, p1, q1)
        dt = request_sample_time(self.model, sample_time)
        if dt is None:
            raise ModelError('sample_time', 'no sample time is configured; give one')
        terminal = self._terminal(w, horizon)
        field, steps = self._check_steps(terminal.horizon, dt, horizon, sample_time)
        if steps * self.model.input_dim > MAX_PLAN_VALUES:
            raise ModelError(field, f'the plan would hold {steps} x {self.model.input_dim} '
                             f'values, more than the limit of {MAX_PLAN_VALUES}')
        sampled = self._sampled(terminal.horizon, dt, field=field)
        base, z0_error = self._baseline(terminal, p0, q0)
        return sampled_plan(self.model, terminal, sampled, dt, base, z0_error, target, mode)


def solver_for(model: Model, previous: Optional[Solver] = None, max_plan_steps=None):
    """
    Return a warmed solver for ``model``, reusing ``previous``'s Gramians for the same plant.

    ``max_plan_steps`` defaults to ``previous``'s limit (or :data:`DEFAULT_MAX_PLAN_STEPS`).
    """
    if max_plan_steps is None and previous is not None:
        max_plan_steps = previous.max_plan_steps
    cache = previous.cache if previous is not None else None
    return Solver(model, cache, max_plan_steps).warm()
