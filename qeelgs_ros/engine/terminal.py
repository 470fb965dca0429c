"""
The statistics of the terminal value ``w^T X_T`` for one query, with their error estimates.

Every quadratic form comes from a Gramian factor (:meth:`Factor.form`) with an
estimated relative error; the estimates of ``R_T^2 = w^T W_c w / w^T V w`` and
of the baseline quantile ``z0`` are combined from them to first order.  A
figure is given when its estimate is at most :data:`ACCURACY_RTOL`; a form
whose estimate reaches 1 is not resolved from zero (the direction counts as
unreachable); in between, the answer is refused with its estimate.
"""

from dataclasses import dataclass
import functools
import math
from typing import Optional

import numpy as np

from .cache import HorizonGramians
from .errors import ModelError, NumericalLimitError
from .noise import noise_cut
from .results import DeterministicOutcome

__all__ = ['ACCURACY_RTOL', 'deterministic_outcome', 'DeterministicTerminalError',
           'SampledRatio', 'Terminal', 'terminal_statistics', 'unit_vector']

_EPS = float(np.finfo(float).eps)
#: Largest estimated relative error of a figure that is given.
ACCURACY_RTOL = 1e-6
#: A ratio whose bound exceeds this is estimated by the perturbation experiment.
EXPERIMENT_FLOOR = 1e-12
#: Relative row error of the effort factor above which its bound is kept as it is.
INPUT_LEVEL = 1e3 * _EPS
#: Largest state dimension whose ratio estimates are measured whenever the bound exceeds
#: :data:`EXPERIMENT_FLOOR`; above it (each run costs as much as the Gramians), only when
#: the bound would refuse the answer or may miss the Sigma weighting.
EXPERIMENT_MAX_DIM = 200


def unit_vector(w):
    """Return ``(w / |w|, |w|)``, scaled first so that neither under- nor overflows."""
    scale = float(np.abs(w).max())
    scaled = w / scale
    length = math.sqrt(float(scaled @ scaled))
    return scaled / length, scale * length


@dataclass(frozen=True)
class SampledRatio:
    """
    ``u^T W u / u^T V u`` of one sampled metric, or why it is not given.

    ``r2`` is None (and ``reason`` says why) when the estimate exceeds
    :data:`ACCURACY_RTOL` for a direction the continuous problem reaches; it is
    0 when neither reaches it.
    """

    r2: Optional[float]
    rel_error: Optional[float]
    form: float
    estimate: float
    reason: str = ''


@dataclass(frozen=True)
class Terminal:
    """
    Statistics of ``w^T X_T`` for one query, kept for the unit direction ``u = w / |w|``.

    The event ``{w^T X_T >= a}`` is ``{u^T X_T >= a / |w|}``; working with u
    keeps every quadratic form away from overflow and underflow.  ``*_error``
    are estimated relative errors, ``z0_error`` an absolute one.
    """

    w: np.ndarray
    unit: np.ndarray
    norm: float
    horizon: float
    gramians: HorizonGramians
    variance: float
    variance_error: float
    controllability: float
    controllability_error: float
    ratio_error: float
    z0: float
    z0_error: float

    @property
    def reachable(self):
        """Whether ``u^T W_c u`` is resolved to :data:`ACCURACY_RTOL`."""
        return self.controllability_error <= ACCURACY_RTOL

    @property
    def unreachable(self):
        """Whether ``u^T W_c u`` is not resolved from zero (its estimate reaches 1)."""
        return not self.controllability_error < 1.0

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

    @property
    def r2_error(self):
        """Estimated relative error of ``R_T^2``."""
        return self.ratio_error

    def check_resolved(self):
        """Raise :class:`NumericalLimitError` when R_T^2 is neither resolved nor zero."""
        if self.reachable and self.r2_error > ACCURACY_RTOL:
            raise NumericalLimitError(
                'w', f'R_T^2 of this direction cannot be resolved on [0, {self.horizon!r}]: '
                f'estimated relative error {self.r2_error:.2g} exceeds {ACCURACY_RTOL:g} '
                '(growing modes of A swamp this direction); shorten the horizon or choose '
                'another w', self.r2_error)
        if not self.reachable and not self.unreachable:
            raise NumericalLimitError(
                'w', f'w^T W_c w = {self.w_wc_w:.3g} on [0, {self.horizon!r}] has an '
                f'estimated relative error of {self.controllability_error:.2g}, above '
                f'{ACCURACY_RTOL:g}: R_T^2 and the energies are refused',
                self.controllability_error)

    def unreachable_reason(self):
        """Explain a direction that is not reachable (empty when it is)."""
        if self.reachable:
            return ''
        return (f'direction w is not reachable on [0, {self.horizon!r}]: w^T W_c w = '
                f'{self.w_wc_w:.3g} is not resolved from zero (estimated relative error '
                f'{min(self.controllability_error, 1e300):.2g})')

    def sampled_ratio(self, factor, metric, sample_time):
        """Return the :class:`SampledRatio` of a sampled metric's Gramian factor."""
        form, error = factor.form(self.unit)
        total = error + self.variance_error
        if total <= ACCURACY_RTOL:
            return SampledRatio(form / self.variance, total, form, total)
        if self.unreachable and not error < 1.0:
            return SampledRatio(0.0, None, form, total)
        return SampledRatio(None, None, form, total, (
            f'{metric} metric at sample time {sample_time!r}: u^T W u = {form:.3g} for '
            f'u = w / |w| has an estimated relative error of {min(error, 1e300):.2g}, above '
            f'{ACCURACY_RTOL:g}'))


def terminal_statistics(model, grams, w, horizon):
    """
    Return the :class:`Terminal` of direction w on ``[0, horizon]``.

    Raises
    ------
    NumericalLimitError
        When ``w^T V w`` is not resolved to :data:`ACCURACY_RTOL`, or a term overflows.
    DeterministicTerminalError
        When ``w^T V w`` is zero (not resolved from zero): ``w^T X_T`` is deterministic
        and the answer is a :class:`~qeelgs_ros.engine.results.DeterministicOutcome`.

    """
    unit, norm = unit_vector(w)
    with np.errstate(over='ignore', invalid='ignore'):
        variance, variance_error = grams.V_factor.form(unit)
        controllability, controllability_error = grams.W_factor.form(unit)
    if not (math.isfinite(variance) and math.isfinite(controllability)):
        if float(np.abs(grams.transition).max()) > 1e10:
            raise NumericalLimitError('horizon', f'the Gramians on [0, {horizon!r}] overflow '
                                      '(growing modes of A); shorten the horizon')
        raise NumericalLimitError('system.Sigma', f'w^T V_T w overflows on [0, {horizon!r}] '
                                  '(Sigma or B M^+ B^T is too large)')
    transition = grams.transition
    n = unit.size
    costate = transition.T @ unit
    # Componentwise rounding of e^{AT} (each squaring adds about eps) and of the product.
    spread = math.sqrt(grams.doublings + 1.0) * _EPS * (np.abs(transition).T @ np.abs(unit))
    extra = extra_error = 0.0
    if model.P0 is not None:
        with np.errstate(over='ignore', invalid='ignore'):
            extra = float(costate @ model.P0 @ costate)
            scale = float(np.abs(costate) @ np.abs(model.P0) @ np.abs(costate))
            reach = float(np.linalg.norm(model.P0 @ costate))
        if not math.isfinite(extra):
            raise NumericalLimitError('initial_state.P0', 'the terminal variance e^(AT) P0 '
                                      f'e^(A^T T) overflows on [0, {horizon!r}]')
        if extra > 0.0:
            extra_error = (n * _EPS * scale + 2.0 * float(np.linalg.norm(spread)) * reach) / extra
    # What the rank decision of a singular Sigma dropped (0 for a positive definite one).
    cut = _cut_bound(model, horizon)
    if variance_error <= ACCURACY_RTOL and cut <= ACCURACY_RTOL * variance:
        total = variance + extra
        total_error = (variance * variance_error + extra * extra_error + cut) / total
        ratio_error = _ratio_error(grams, unit, variance, controllability, variance_error,
                                   controllability_error) + (extra * extra_error + cut) / total
    else:
        # u^T V_T u is not resolved: what P0 adds may still resolve the total, else it is
        # refused or (not resolved from zero) the terminal value is deterministic.
        bound = _form_bound(grams.V_factor, unit) + cut + (
            extra * extra_error if extra > 0.0 else n * _EPS * _P0_scale(model, costate))
        total = variance + extra
        total_error = bound / total if total > 0.0 else math.inf
        if total_error > ACCURACY_RTOL:
            if extra <= 0.0 and cut == 0.0:
                # As for W_c: resolved from zero while the estimate is below 1.
                resolved, estimate = variance_error < 1.0, variance_error
            else:
                resolved, estimate = total > bound, total_error
            _refuse_unresolved_variance(model, unit, norm, horizon, costate, spread,
                                        variance, total, bound, resolved, estimate,
                                        controllability, controllability_error)
        ratio_error = controllability_error + total_error
    with np.errstate(over='ignore', invalid='ignore'):
        mean = float(costate @ model.x0)
        mean_error = float(spread @ np.abs(model.x0))
        level = model.threshold / norm
        z0 = (mean - level) / math.sqrt(total)
    if not math.isfinite(z0):
        raise NumericalLimitError('initial_state.x0', 'the baseline mean of w^T X_T relative '
                                  'to event.threshold exceeds the floating-point range')
    if not (np.finfo(float).tiny <= norm * norm * total < math.inf):
        raise ModelError('w', f'|w| = {norm:.3g} is too extreme for w^T V w to be '
                         'represented; scale w and event.threshold together')
    z0_error = ((mean_error + _EPS * (abs(mean) + abs(level))) / math.sqrt(total)
                + 0.5 * abs(z0) * total_error)
    return Terminal(w=w, unit=unit, norm=norm, horizon=horizon, gramians=grams,
                    variance=total, variance_error=total_error,
                    controllability=controllability,
                    controllability_error=controllability_error, ratio_error=ratio_error,
                    z0=z0, z0_error=z0_error)


class DeterministicTerminalError(ModelError):
    """
    The direction's terminal value ``w^T X_T`` has no variance: no Gaussian answer exists.

    Every query about such a direction (the ratio ``R_T^2``, the equality, the
    inverse, the plans) would divide by ``w^T V w = 0``; it is refused with this
    error, whose :attr:`outcome` holds what is true instead and whose reason says it.

    Attributes
    ----------
    outcome : DeterministicOutcome

    """

    def __init__(self, outcome):
        super().__init__('w', outcome.reason)
        self.outcome = outcome


#: Standard deviations by which the mean must clear the threshold for a probability that
#: is 0 or 1 in every digit of a double (``Phi(-40)`` is below the smallest double).
DETERMINISTIC_MARGIN = 40.0
#: Factor on the transition's rounding model when deciding the side of a deterministic mean:
#: the model counts the doublings, not the rounding of expm's own Pade step, which differs
#: between scipy releases (7.5 ulp measured on e^{-1.5} with scipy 1.11).
DETERMINISTIC_ROUNDING = 8.0


def _P0_scale(model, costate):
    """``|c|^T |P0| |c|``: the size of the rounding of the P0 term (0 without P0)."""
    if model.P0 is None:
        return 0.0
    return float(np.abs(costate) @ np.abs(model.P0) @ np.abs(costate))


def _form_bound(factor, unit):
    """
    Return an absolute bound of ``u^T G u`` beyond its computed value.

    With ``y = root^T u`` and the row errors' ``d = sum_i |u_i| (e_i + eps |root_i|)``,
    the form is off by at most ``2 |y| d + d^2`` (:meth:`Factor.form`, in absolute terms).
    """
    root = factor.root
    y = root.T @ unit
    length = math.sqrt(float(y @ y))
    rows = np.sqrt(np.einsum('ij,ij->i', root, root)) if root.size else np.zeros(unit.size)
    weights = np.abs(unit)
    deviation = float(weights @ factor.row_error) + _EPS * float(weights @ rows)
    return 2.0 * length * deviation + deviation * deviation


def _refuse_unresolved_variance(model, unit, norm, horizon, costate, spread, variance, total,
                                bound, resolved, estimate, controllability,
                                controllability_error):
    """Raise for a terminal variance that is not resolved: refused, or deterministic."""
    if resolved:
        what = (f'u^T V_T u = {variance:.3g}' if total == variance else
                f'u^T (V_T + Psi P0 Psi^T) u = {total:.3g}')
        raise NumericalLimitError(
            'w', f'the terminal variance of this direction, {what} for u = w / |w|, cannot '
            f'be resolved on [0, {horizon!r}]: estimated relative error '
            f'{min(estimate, 1e300):.2g} exceeds {ACCURACY_RTOL:g} (growing modes of A '
            'swamp this direction, or Sigma is singular nearly along it); shorten the '
            'horizon or choose another w', estimate)
    outcome = deterministic_outcome(model, unit, norm, horizon, costate, spread,
                                    math.sqrt(total + bound), controllability,
                                    controllability_error)
    raise DeterministicTerminalError(outcome)


def _cut_bound(model, horizon):
    """
    Return a bound of ``u^T G(S) u`` for the part S of Sigma its rank decision dropped.

    ``0 <= S <= level I`` (:func:`~qeelgs_ros.engine.control.noise_cut`) and
    ``|e^{A^T s} u| <= e^{mu s}`` with mu the largest eigenvalue of ``(A + A^T) / 2``, so
    the form is below ``level int_0^T e^{2 mu s} ds``.  For a schedule the largest level
    and mu over its segments bound every segment's part (the transition of a
    time-varying plant grows at most at the largest logarithmic norm).  0 for positive
    definite noise.
    """
    segments = model.schedule.segments if model.segmented else (model,)
    level = max(noise_cut(segment.Sigma) for segment in segments)
    if level == 0.0:
        return 0.0
    mu = max(_log_norm(np.ascontiguousarray(segment.A).tobytes(), model.state_dim)
             for segment in segments)
    with np.errstate(over='ignore'):
        growth = horizon if mu == 0.0 else math.expm1(min(2.0 * mu * horizon, 700.0)) / (
            2.0 * mu)
    return level * growth


@functools.lru_cache(maxsize=8)
def _log_norm(data, n):
    """Largest eigenvalue of ``(A + A^T) / 2`` (memoized per A): ``|e^{At}| <= e^{mu t}``."""
    A = np.frombuffer(data, dtype=float).reshape(n, n)
    return float(np.linalg.eigvalsh(0.5 * (A + A.T))[-1])


def deterministic_outcome(model, unit, norm, horizon, costate, spread, std_bound,
                          controllability, controllability_error):
    """
    Return the :class:`DeterministicOutcome` of a direction without terminal variance.

    Raises
    ------
    NumericalLimitError
        When the mean is so close to the threshold (within its rounding and
        :data:`DETERMINISTIC_MARGIN` times ``std_bound``) that which side it lies on
        is not resolved.

    """
    mean = float(costate @ model.x0)
    level = model.threshold / norm
    margin = mean - level
    margin_error = (DETERMINISTIC_ROUNDING * float(spread @ np.abs(model.x0))
                    + _EPS * (abs(mean) + abs(level)))
    width = margin_error + DETERMINISTIC_MARGIN * std_bound
    exact = margin == 0.0 and width == 0.0
    if not (exact or abs(margin) > width):
        raise NumericalLimitError(
            'w', f'w^T X_T is deterministic up to rounding on [0, {horizon!r}] (standard '
            f'deviation at most {norm * std_bound:.3g}), and its mean '
            f'{norm * mean!r} lies within {norm * width:.3g} of event.threshold '
            f'{model.threshold!r}: whether the event holds is not resolved',
            math.inf)
    holds = margin >= 0.0
    reachable = controllability_error <= ACCURACY_RTOL
    w_wc_w = norm * norm * controllability if reachable else 0.0
    shift = 0.0 - norm * margin  # 0.0, never -0.0, when the threshold is met exactly
    energy = (0.5 * (shift / math.sqrt(w_wc_w)) ** 2 if reachable else math.inf)
    noise = ('the noise never reaches this direction' if std_bound == 0.0 else
             f'the noise does not reach this direction beyond rounding (standard deviation at '
             f'most {norm * std_bound:.3g})')
    state = ('' if model.P0 is None else ' and the initial covariance P0 adds none')
    outcome = 'holds' if holds else 'fails'
    where = ('meets event.threshold exactly (the event is the closed halfspace)' if margin == 0
             else f'{"exceeds" if holds else "is below"} event.threshold {model.threshold!r}')
    reason = (f'w^T X_T is deterministic on [0, {horizon!r}]: {noise}{state} '
              f'(w^T V_T w = 0), so w^T X_T equals its mean {norm * mean!r}, which '
              f'{where}; under zero input the event {outcome} with probability exactly '
              f'{1.0 if holds else 0.0:g}, and no open-loop input gives a probability strictly '
              'between 0 and 1 (an input only shifts w^T X_T, deterministically)')
    if not reachable:
        reason += '; no input moves w^T X_T either (w^T W_c w is not resolved from zero)'
    elif holds:
        reason += (f'; any shift below {shift!r} makes the event fail, at an energy above '
                   f'{energy!r}')
    else:
        reason += (f'; the shift {shift!r} makes the event certain, at the energy '
                   f'{energy!r} = shift^2 / (2 w^T W_c w)')
    return DeterministicOutcome(probability=1.0 if holds else 0.0, mean=norm * mean,
                                threshold=model.threshold, margin=norm * margin,
                                margin_error=norm * margin_error, std_bound=norm * std_bound,
                                w_wc_w=w_wc_w, reachable=reachable, shift=shift,
                                energy=energy, horizon=horizon, reason=reason)


def _ratio_error(grams, unit, variance, controllability, variance_error,
                 controllability_error):
    """
    Estimate the relative error of ``u^T W_c u / u^T V_T u``.

    The sum of the two forms' bounds when it is small (below
    :data:`EXPERIMENT_FLOOR`) and Sigma well conditioned (``eps cond(Sigma)``, the
    Sigma weighting's first-order sensitivity, below it too), and for more than
    :data:`EXPERIMENT_MAX_DIM` states while it is at most :data:`ACCURACY_RTOL` and
    above that sensitivity.  Otherwise the error is measured for this
    direction, by recomputing the Gramians from perturbed inputs, and the
    estimate is three times the largest change of the ratio over the runs:

    * without an effort weight R, from B and Sigma moved by their backward
      errors (:attr:`HorizonGramians.input_perturbed`).  The effort factor of a
      nearly dependent B is known to ``eps cond(B)`` only, and with an
      ill-conditioned Sigma its Sigma-weighted projection moves with Sigma's
      rounding; how far either moves ``u^T W_c u`` depends on u, where the row
      bounds hold for the worst direction (and do not cover the Sigma weighting),
      so the measured change is the estimate;
    * with R, with every step and the factors' rows moved at rounding level
      (:attr:`HorizonGramians.perturbed`), the smaller of it and the bound; the
      bound stands when R's factor is itself known only to more than
      :data:`INPUT_LEVEL` (one fixed error, which the runs would not find).
    """
    total = variance_error + controllability_error
    if not (controllability > 0.0 and math.isfinite(total)):
        return total
    ratio = controllability / variance
    # The projection's first-order sensitivity to Sigma's rounding, which the bound leaves out.
    weighting = _EPS * grams.sigma_condition
    if unit.size > EXPERIMENT_MAX_DIM and weighting <= total <= ACCURACY_RTOL:
        return total
    runs = grams.input_perturbed if max(total, weighting) > EXPERIMENT_FLOOR else []
    if runs:
        measured = _measured_change(runs, unit, ratio)
        return total if measured is None else measured
    if total <= EXPERIMENT_FLOOR:
        return total
    weight = grams.W_factor_input
    if weight is not None and weight.root.size:
        rows = np.linalg.norm(weight.root, axis=1)
        level = float(np.max(np.divide(weight.row_error, rows, out=np.zeros_like(rows),
                                       where=rows > 0.0)))
        if level > INPUT_LEVEL:
            return total
    measured = _measured_change(grams.perturbed, unit, ratio)
    return total if measured is None else min(total, measured)


def _measured_change(runs, unit, ratio):
    """
    Return three times the largest relative change of the ratio over the perturbed runs.

    None when there is no run or a run does not resolve the forms.
    """
    if not runs:
        return None
    changes = [0.0]
    for V, W in runs:
        other_v, other_w = V.form(unit)[0], W.form(unit)[0]
        if not (other_v > 0.0 and math.isfinite(other_w)):
            return None
        changes.append(abs(other_w / other_v / ratio - 1.0))
    return 3.0 * max(changes) + 4.0 * _EPS
