"""
The energy-probability trade-off of open-loop and feedback control, vectorized.

For arrays of targets (p1 or q1) or of energy budgets it returns both curves:
the open-loop ``E = (z1 - z0)^2 / (2 R^2)`` and the continuous feedback
optimum.  With constant kappa and a deterministic x0 the feedback curve is
``kappa kl(p1 || p0)`` in closed form; otherwise one HJB solve per level
carries a whole family of multipliers (rows of the same grid), which traces
the curve parametrically: each multiplier lambda gives a point
``(q(lambda), V(lambda) - lambda q(lambda))`` (the policy's miss probability
and energy); a cubic spline in ``log q`` gives each target's energy on each
of two levels (:data:`CURVE_LEVELS`), combined by Richardson extrapolation.  The
spline of the family bounds the curve's accuracy (about 1e-4 relative against
single queries), so coarser levels and grid than a single query's suffice.
"""

from dataclasses import dataclass
import math
from typing import Optional

import numpy as np
import scipy.interpolate
from scipy.special import ndtr, ndtri

from . import feedback_hjb
from .equality import Probability
from .feedback_grid import Grid
from .feedback_memo import array_key, Memo
from .feedback_reduction import is_reachable, kappa_range, terminal_frame
from .model import ModelError, numbers
from .results import Record

__all__ = ['clear_memo', 'kl_array', 'TradeoffResult', 'tradeoff']

#: Multipliers of the parametric family per direction (at least), and of the scan that
#: places it; a wide range gets more, at most FAMILY_SPACING apart in ``log lambda`` (the
#: spline through them is the curve's accuracy: about 1e-5 relative at that spacing).
FAMILY = 24
FAMILY_SPACING = 0.3
SCAN = 25
#: Nodes of the dense grid in ``log q`` on which a memoized curve is tabulated.
CURVE_POINTS = 8193
#: Slices of the two Richardson levels of a curve, and the spacing of its grid.  The
#: curve's error is its family's interpolation (about 1e-4 relative, against single
#: queries); finer levels and grids than these change it by less than 1e-6.
CURVE_LEVELS = (32, 64)
CURVE_STEP = feedback_hjb.HJB_STEP
_SETUPS = Memo()
_CURVES = Memo()
#: The last set-up with the objects it came from: a solver hands the same cached objects
#: for the same plant, so a repeated call finds it without hashing the plant's arrays.
_LAST_SETUP = []
_SQRT2 = math.sqrt(2.0)
_ABOVE_MINUS_ONE = -1.0 + np.finfo(float).eps


def _g(x):
    """
    Vectorized ``(1 + x) log(1 + x) - x`` (>= 0) without cancellation.

    Where ``|x| < 0.03`` it is ``x^2 / (2 + x) + 2 (1 + x) u^3 S(u^2)`` with
    ``u = x / (2 + x)`` and ``S(v) = sum_j v^j / (2 j + 3)`` (``log1p x = 2 atanh u``),
    whose terms fall by ``u^2 < 2.3e-4`` each: five terms reach roundoff; beyond,
    the direct form loses at most ``4 eps / |x| < 3e-14`` relative.
    """
    # At x = -1 (a probability of 0 or 1) g is 1; just above it g is 1 to 1e-14, so
    # the clamp spares the log of zero.
    x = np.maximum(np.asarray(x, dtype=float), _ABOVE_MINUS_ONE)
    out = (1.0 + x) * np.log1p(x) - x
    small = np.flatnonzero(np.abs(x) < 0.03)
    if small.size:
        t = x[small]
        u = t / (2.0 + t)
        v = u * u
        series = ((((v / 11.0 + 1.0 / 9.0) * v + 1.0 / 7.0) * v + 0.2) * v + 1.0 / 3.0)
        out[small] = t * t / (2.0 + t) + 2.0 * (1.0 + t) * u * v * series
    return out


def kl_array(p1, q1, p0, q0):
    """Vectorized :func:`binary_kl` for arrays ``p1, q1`` against scalars ``p0, q0``."""
    p1, q1 = np.asarray(p1, dtype=float), np.asarray(q1, dtype=float)
    delta = np.where(p1 < 0.5, p1 - p0, q0 - q1)
    both = _g(np.concatenate([delta / p0, delta / -q0]))
    return p0 * both[:delta.size] + q0 * both[delta.size:]


@dataclass(frozen=True)
class TradeoffResult(Record):
    """
    Open-loop and feedback energies of many targets, or probabilities of many budgets.

    Given targets: ``p1, q1`` and the energies ``e_open``, ``e_feedback`` and the
    floor ``kl``.  Given budgets (``energy``): the highest probability each
    control reaches, ``p1_open`` / ``q1_open`` and ``p1_feedback`` / ``q1_feedback``.
    """

    p0: float
    q0: float
    kappa_min: float
    kappa_max: float
    method: str
    p1: Optional[np.ndarray] = None
    q1: Optional[np.ndarray] = None
    e_open: Optional[np.ndarray] = None
    e_feedback: Optional[np.ndarray] = None
    kl: Optional[np.ndarray] = None
    energy: Optional[np.ndarray] = None
    p1_open: Optional[np.ndarray] = None
    q1_open: Optional[np.ndarray] = None
    p1_feedback: Optional[np.ndarray] = None
    q1_feedback: Optional[np.ndarray] = None


def clear_memo():
    """Forget the memoized set-ups and curves (the next call rebuilds them)."""
    _SETUPS.clear()
    _CURVES.clear()
    _LAST_SETUP.clear()


def _array(field, values):
    if isinstance(values, np.ndarray) and values.dtype == np.float64:
        array = values.ravel()  # float64 arrays hold only numbers: no element checks
    else:
        array = np.atleast_1d(numbers(field, values)).astype(float).ravel()
    if array.size == 0 or not np.isfinite(array).all():
        raise ModelError(field, 'expected a nonempty list of finite numbers')
    return array


def _family(prof, frame, grid, low_miss, high_miss, high_energy=0.0):
    """
    Multipliers whose misses cover ``[low_miss, high_miss]`` and energies reach ``high_energy``.

    A broad geometric scan on the coarsest level picks the range; the family is
    at least :data:`FAMILY` multipliers spaced geometrically over it, at most
    :data:`FAMILY_SPACING` apart in ``log lambda``.
    """
    coarse = prof.coarsened(feedback_hjb.LEVELS[-1] // feedback_hjb.LEVELS[0])
    theta = float((prof.gain / prof.noise).max())
    scan = np.geomspace(1e-6 / theta, 1e10 / theta, SCAN)
    value, miss, _ = feedback_hjb.cole_hopf(coarse, grid, scan, frame.start, frame.spread)
    energy = value - scan * miss
    above = np.flatnonzero(miss >= high_miss)
    low = scan[max(int(above[-1]) - 1, 0)] if above.size else scan[0]
    covered = np.flatnonzero((miss <= low_miss) & (energy >= high_energy))
    if not covered.size:
        raise ModelError('p1', 'a target or budget lies beyond the range of the HJB '
                         'solver (multipliers up to 1e10 kappa_min)')
    high = scan[min(int(covered[0]) + 1, SCAN - 1)]
    count = max(FAMILY, int(math.ceil(math.log(high / low) / FAMILY_SPACING)) + 1)
    return np.geomspace(low, high, count)


def _curve(prof, frame, grid, lams, level):
    """Return the points ``(log miss, energy)`` of the family on one level, by increasing miss."""
    coarse = prof.coarsened(feedback_hjb.LEVELS[-1] // level)
    value, miss, _ = feedback_hjb.cole_hopf(coarse, grid, lams, frame.start, frame.spread)
    energy = value - lams * miss
    order = np.argsort(miss)
    log_miss, energy = np.log(np.maximum(miss[order], 1e-300)), energy[order]
    keep = np.concatenate([[True], np.diff(log_miss) > 0])
    return log_miss[keep], energy[keep]


@dataclass(frozen=True)
class _Curve:
    """The feedback curve of one direction: Richardson energies on a dense grid of log miss."""

    low: float
    high: float
    log_miss: np.ndarray
    energy: np.ndarray

    def covers(self, low, high):
        return self.low <= low and high <= self.high

    def __call__(self, log_miss):
        return np.interp(log_miss, self.log_miss, self.energy)


def _curve_grid(frame):
    """Return the grid of the curves: :data:`CURVE_STEP`, covering the start and 0."""
    margin = 9.0 + 6.0 * math.sqrt(frame.spread)
    return Grid.covering(min(frame.start, 0.0), max(frame.start, 0.0), step=CURVE_STEP,
                         margin=margin, anchor=frame.start)


def _build_curve(prof, frame, low_miss, high_miss):
    grid = _curve_grid(frame)
    lams = _family(prof, frame, grid, low_miss, high_miss)
    dense = np.linspace(math.log(low_miss), math.log(high_miss), CURVE_POINTS)
    levels = []
    for level in CURVE_LEVELS:
        log_miss, energy = _curve(prof, frame, grid, lams, level)
        levels.append(scipy.interpolate.CubicSpline(log_miss, energy)(dense))
    energy = levels[1] + (levels[1] - levels[0]) / 3.0
    return _Curve(low=low_miss, high=high_miss, log_miss=dense, energy=energy)


def _hjb_energies(setup, direction, frame, target_miss):
    """
    Feedback energies of many targets from the memoized curve of the baseline.

    The curve of one plant, baseline and direction is built once for a range of
    miss probabilities (one HJB sweep per level over a family of multipliers,
    splines in ``log q`` on a dense grid, the Richardson combination) and rebuilt
    over the union of ranges when a target lies outside.
    """
    low, high = float(target_miss.min()), float(target_miss.max())
    key = setup.key + (direction,)
    curve = _CURVES.peek(key)
    if curve is None or not curve.covers(low, high):
        if curve is not None:
            low, high = min(low, curve.low), max(high, curve.high)
        curve = _build_curve(setup.prof, frame, low, high)
        _CURVES.put(key, curve)
    return curve(np.log(target_miss))


def _hjb_reach(prof, frame, budgets):
    """Return the normalized miss probability each budget reaches (finest level)."""
    grid = _curve_grid(frame)
    lams = _family(prof, frame, grid, frame.base.q, frame.base.q, float(budgets.max()))
    log_miss, energy = _curve(prof, frame, grid, lams, feedback_hjb.LEVELS[-1])
    order = np.argsort(energy)
    energy, log_miss = energy[order], log_miss[order]
    keep = np.concatenate([[True], np.diff(energy) > 0])
    curve = scipy.interpolate.PchipInterpolator(energy[keep], log_miss[keep])
    inside = np.clip(budgets, energy[keep][0], energy[keep][-1])
    return np.where(budgets <= 0.0, frame.base.q, np.exp(curve(inside)))


def tradeoff(model, effort, horizon_gramians, base, w=None, p1=None, q1=None, energy=None):
    """
    Open-loop and feedback trade-off for arrays of targets or of budgets (one call).

    Parameters
    ----------
    model : Model
        The plant.
    effort : EffortFactor
        ``GramianCache.effort``.
    horizon_gramians : HorizonGramians
        ``GramianCache.horizon(T)``.
    base : Probability
        The baseline p0.
    w : ndarray, shape (n,), optional
        Event normal; the model's by default.
    p1, q1 : array_like, optional
        Targets (or their complements); exactly one of p1, q1, energy is given.
    energy : array_like, optional
        Budgets >= 0: the highest probability each reaches.

    Returns
    -------
    TradeoffResult

    """
    given = [name for name, value in (('p1', p1), ('q1', q1), ('energy', energy))
             if value is not None]
    if len(given) != 1:
        raise ModelError('p1', 'give exactly one of the arrays p1, q1 or energy')
    w = model.w if w is None else np.asarray(w, dtype=float)
    setup = _setup(model, effort, horizon_gramians, base, w)
    kappas, closed, r2 = setup.kappas, setup.closed, setup.r2
    common = {'p0': base.p, 'q0': base.q, 'kappa_min': kappas.kappa_min,
              'kappa_max': kappas.kappa_max, 'method': 'closed_form' if closed else 'hjb'}
    if energy is not None:
        budgets = _array('energy', energy)
        if (budgets < 0).any():
            raise ModelError('energy', 'every budget must be >= 0')
        shift = np.sqrt(2.0 * budgets * r2)
        if closed:
            reach = _closed_reach(kappas.kappa_min, base, budgets)
        else:
            up = terminal_frame(model, horizon_gramians, Probability.from_z(base.z + 1.0), base, w)
            reach = _hjb_reach(setup.prof, up, budgets)
        return TradeoffResult(energy=budgets, p1_open=ndtr(base.z + shift),
                              q1_open=ndtr(-base.z - shift), p1_feedback=1.0 - reach,
                              q1_feedback=reach, **common)
    if p1 is not None:
        targets_p = _array('p1', p1)
        targets_q = 1.0 - targets_p
    else:
        targets_q = _array('q1', q1)
        targets_p = 1.0 - targets_q
    if not (targets_p.min() > 0 and targets_q.min() > 0 and targets_p.max() < 1
            and targets_q.max() < 1):
        raise ModelError(given[0], 'every probability must lie strictly between 0 and 1')
    lower = targets_p < 0.5
    z1 = ndtri(np.where(lower, targets_p, targets_q))
    z1 = np.where(lower, z1, -z1)
    e_open = 0.5 * (z1 - base.z) ** 2 / r2
    kl = kl_array(targets_p, targets_q, base.p, base.q)
    if closed:
        e_feedback = kappas.kappa_min * kl
    else:
        e_feedback = np.zeros_like(kl)
        up = targets_p > base.p
        for direction, mask, sample in (
                (1, up, Probability.from_z(base.z + 1.0)),
                (-1, ~up & (targets_p < base.p), Probability.from_z(base.z - 1.0))):
            if not mask.any():
                continue
            frame = terminal_frame(model, horizon_gramians, sample, base, w)
            miss = targets_q[mask] if frame.sign > 0 else targets_p[mask]
            e_feedback[mask] = _hjb_energies(setup, direction, frame, miss)
    return TradeoffResult(p1=targets_p, q1=targets_q, e_open=e_open, e_feedback=e_feedback,
                          kl=kl, **common)


@dataclass(frozen=True)
class _Setup:
    """What a trade-off needs of the plant and the baseline, memoized."""

    key: tuple
    kappas: object
    closed: bool
    r2: float
    prof: Optional[feedback_hjb.Profile]


def _setup(model, effort, horizon_gramians, base, w):
    entries = _LAST_SETUP[:]  # one copy: another thread may replace or clear it
    last = entries[0] if entries else None
    if (last is not None and last[0] is model and last[1] is effort
            and last[2] is horizon_gramians and last[3] == tuple(base)
            and np.array_equal(last[4], w)):
        return last[5]
    setup = _keyed_setup(model, effort, horizon_gramians, base, w)
    _LAST_SETUP[:] = [(model, effort, horizon_gramians, tuple(base), np.array(w), setup)]
    return setup


def _keyed_setup(model, effort, horizon_gramians, base, w):
    P0 = None if model.P0 is None else np.asarray(model.P0, dtype=float)
    key = array_key('tradeoff', model.A, model.Sigma, effort.gram_weight, w, model.x0, P0,
                    horizon_gramians.W, horizon_gramians.V, horizon_gramians.transition,
                    float(horizon_gramians.horizon), tuple(base))

    def build():
        if not is_reachable(horizon_gramians, w):
            raise ModelError('w', 'direction w is not reachable on the horizon')
        horizon = horizon_gramians.horizon
        kappas = kappa_range(model.A, model.Sigma, effort.gram_weight, w, horizon)
        closed = kappas.constant and model.P0 is None
        frame = terminal_frame(model, horizon_gramians, Probability.from_z(1.0), base, w)
        r2 = float(w @ horizon_gramians.W @ w) / (frame.scale ** 2 * (1.0 + frame.spread))
        prof = None if closed else feedback_hjb.profile(model.A, model.Sigma,
                                                        effort.gram_weight, w, horizon)
        return _Setup(key=key, kappas=kappas, closed=closed, r2=r2, prof=prof)
    return _SETUPS.get(key, build)


def _closed_reach(kappa, base, budgets):
    """Miss probability ``q`` with ``kappa kl(1 - q || p0) = E``, by bisection in z."""
    low = np.full(budgets.shape, base.z)
    high = np.full(budgets.shape, base.z + 40.0)
    for _ in range(200):
        middle = 0.5 * (low + high)
        value = kappa * kl_array(ndtr(middle), ndtr(-middle), base.p, base.q)
        above = value > budgets
        high = np.where(above, middle, high)
        low = np.where(above, low, middle)
    return ndtr(-0.5 * (low + high))
