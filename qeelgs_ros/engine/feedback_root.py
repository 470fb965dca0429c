"""
The multiplier of the event constraint, from sweeps over families of multipliers.

Both closed-loop solvers price a miss of the event at lambda and need the
lambda whose optimal policy reaches the target probability.  Their recursions
carry a whole family of multipliers as rows of one sweep at little more than
the cost of one, so the root is found in two sweeps instead of a sequence of
single solves: a wide family ``SPACING`` apart in ``log lambda`` (shifted until
it brackets the root) and a cubic spline of the residual give the root to about
1e-4; three multipliers ``FINE_SPACING`` apart and a parabola give it to about
1e-9, with the slope for Newton steps on a finer grid.  The residual is the
logarithm of the smaller of the target's miss and hit probabilities minus its
target, decreasing in lambda, so tail targets keep their relative accuracy.
"""

from dataclasses import dataclass
import math

import numpy as np
import scipy.interpolate
import scipy.optimize

__all__ = ['family_root', 'FAMILY_SIZE', 'FINE_SPACING', 'local_root', 'LOCAL_SIZE',
           'LOCAL_SPACING', 'residual_function', 'Search', 'SPACING']

#: Multipliers of the wide sweep and their spacing in ``log lambda``.
FAMILY_SIZE = 7
SPACING = 0.4
#: Spacing of the three multipliers of the narrow sweep in ``log lambda``.
FINE_SPACING = 2e-3
_SHIFTS = 40
#: Multipliers of the local family around a close guess and their spacing in ``log lambda``.
LOCAL_SIZE = 5
LOCAL_SPACING = 0.08


def residual_function(target_miss, target_hit):
    """
    Return ``f(miss, hit)``: the log-probability residual, decreasing in lambda.

    It is ``log miss - log q1`` when the target's miss probability is the
    smaller, else ``log p1 - log hit``; ``-inf`` / ``+inf`` where the probability
    underflows.
    """
    use_miss = target_miss <= target_hit
    goal = math.log(target_miss if use_miss else target_hit)

    def residual(miss, hit):
        probability = np.asarray(miss if use_miss else hit, dtype=float)
        with np.errstate(divide='ignore'):
            logs = np.log(np.where(probability > 0.0, probability, 1.0)) - goal
        logs = np.where(probability > 0.0, logs, -math.inf if use_miss else math.inf)
        return logs * (1.0 if use_miss else -1.0)
    return residual


@dataclass(frozen=True)
class Search:
    """
    The multiplier of one solver, from two sweeps.

    Attributes
    ----------
    log_lam : float
        Root in ``log lambda``.
    slope : float
        Derivative of the residual in ``log lambda`` there (< 0; nan if unknown).
    points, duals : ndarray, shape (F,)
        ``log lambda`` and the dual values of the last family (3 or :data:`LOCAL_SIZE`).

    """

    log_lam: float
    slope: float
    points: np.ndarray
    duals: np.ndarray

    @property
    def lam(self):
        """Return lambda."""
        return math.exp(self.log_lam)

    def dual(self, log_lam):
        """Polynomial interpolant of the dual value at ``log lambda`` (near the root)."""
        degree = min(self.points.size - 1, 4)
        return float(np.polyval(np.polyfit(self.points - self.log_lam, self.duals, degree),
                                log_lam - self.log_lam))


def family_root(wide, narrow, centre):
    """
    Return the :class:`Search` of the root from a wide and a narrow sweep.

    Parameters
    ----------
    wide, narrow : callable
        ``sweep(log_lams) -> (residuals, duals)``, arrays of the family's size;
        ``wide`` may run on a coarser discretization than ``narrow``.
    centre : float
        Initial guess of ``log lambda``.

    Raises
    ------
    ArithmeticError
        When no family within ``_SHIFTS`` shifts brackets the root.

    """
    offsets = SPACING * (np.arange(FAMILY_SIZE) - (FAMILY_SIZE - 1) / 2.0)
    width = offsets[-1] - offsets[0]
    for _ in range(_SHIFTS):
        points = centre + offsets
        values, _ = wide(points)
        if values[-1] > 0.0:
            centre += width
        elif values[0] < 0.0:
            centre -= width
        else:
            break
    else:
        raise ArithmeticError('no multiplier reaches the target')
    finite = np.isfinite(values)
    crossing = int(np.flatnonzero(values <= 0.0)[0])
    low, high = points[max(crossing - 1, 0)], points[crossing]
    if finite.sum() >= 4 and low < high and finite[crossing] and finite[crossing - 1]:
        spline = scipy.interpolate.CubicSpline(points[finite], values[finite])
        root = scipy.optimize.brentq(spline, low, high, xtol=1e-14)
    else:
        root = 0.5 * (low + high)
    points = root + FINE_SPACING * np.array([-1.0, 0.0, 1.0])
    values, duals = narrow(points)
    if not np.isfinite(values).all():
        return Search(log_lam=root, slope=math.nan, points=points, duals=duals)
    a, b, c = np.polyfit(points - root, values, 2)
    if b < 0.0 and abs(a * c) < 0.1 * b * b:
        # The root of the parabola nearer the centre, without cancellation.
        shift = 2.0 * c / (-b + math.sqrt(b * b - 4.0 * a * c))
    else:
        shift = -c / b if b < 0.0 else 0.0
    return Search(log_lam=root + shift, slope=2.0 * a * shift + b, points=points, duals=duals)


def local_root(sweep, centre, spacing=LOCAL_SPACING, size=LOCAL_SIZE, attempts=3):
    """
    Return the :class:`Search` of the root from a family around a close guess, or None.

    The family of ``size`` multipliers ``spacing`` apart in ``log lambda`` around
    ``centre`` (from the continuous optimum or another metric's root) gives the
    root by a cubic spline of the residual (about 1e-6 at the default spacing),
    its slope, and the duals near it.  A family that does not bracket the root
    moves to where the secant through its nearest end points puts it (at most
    ``attempts`` families).  None when that fails or the residual is not finite
    and decreasing on a family: the caller then searches with :func:`family_root`.

    Parameters
    ----------
    sweep : callable
        ``sweep(log_lams) -> (residuals, duals)``.
    centre : float
        Guess of ``log lambda``.
    spacing, size : float, int
        Of the family.
    attempts : int
        Families swept at most.

    """
    offsets = spacing * (np.arange(size) - (size - 1) / 2.0)
    for _ in range(attempts):
        points = centre + offsets
        values, duals = sweep(points)
        if not (np.isfinite(values).all() and (np.diff(values) < 0.0).all()):
            return None
        if values[0] >= 0.0 >= values[-1]:
            break
        end = -1 if values[-1] > 0.0 else 0
        slope = (values[-1] - values[-2]) / spacing if end else (values[1] - values[0]) / spacing
        # The secant's root, kept within a few family widths of the family.
        shift = float(np.clip(-values[end] / slope, -4.0 * size * spacing, 4.0 * size * spacing))
        centre = points[end] + shift
    else:
        return None
    spline = scipy.interpolate.CubicSpline(points, values)
    crossing = max(int(np.flatnonzero(values <= 0.0)[0]), 1)
    root = scipy.optimize.brentq(spline, points[crossing - 1], points[crossing], xtol=1e-14)
    slope = float(spline(root, 1))
    if not slope < 0.0:
        return None
    return Search(log_lam=root, slope=slope, points=points, duals=np.asarray(duals))
