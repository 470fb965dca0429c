"""
The outcome of one comparison and the pass/fail policy of the statistical checks.

A statistical comparison ('~') passes when the prediction lies within
:data:`SE_MULTIPLE` standard errors of the estimate and, for a proportion,
when both outcomes are expected and seen at least :data:`MIN_EVENTS` times.
When the prediction itself gives fewer than :data:`MIN_EVENTS` events of the
rarer outcome (a tail target with too few paths), the standard error is too
large to decide: the check is :data:`INCONCLUSIVE` and says how many paths it
would need (:func:`paths_for_events`); that is not a failure of the engine.
Deterministic comparisons ('>=', '<=', '==') allow :data:`ENERGY_RTOL` for
rounding.
"""

from dataclasses import dataclass
import math
from typing import Optional

from ..engine.equality import Probability
from ..simulation import Estimate

__all__ = ['aggregate', 'Case', 'Check', 'ENERGY_RTOL', 'FAIL', 'finite_or_none', 'INCONCLUSIVE',
           'MIN_EVENTS', 'PASS', 'paths_for_events', 'SE_MULTIPLE', 'statistical']

#: A statistical check passes when ``|estimate - expected| <= SE_MULTIPLE * SE``.
SE_MULTIPLE = 4.0
#: A proportion is tested only when both outcomes are expected and seen this often.
MIN_EVENTS = 10
#: Relative tolerance of the deterministic inequalities (rounding only).
ENERGY_RTOL = 1e-9
#: The three outcomes of a check (:attr:`Check.status`).
PASS, FAIL, INCONCLUSIVE = 'pass', 'fail', 'inconclusive'


def _rarer(probability):
    """Return ``min(p, 1 - p)``, exactly for a :class:`Probability` (it carries q)."""
    if isinstance(probability, Probability):
        return min(probability.p, probability.q)
    return min(probability, 1.0 - probability)


def _value(expected):
    """Return the number a prediction stands for (p of a :class:`Probability`)."""
    return expected.p if isinstance(expected, Probability) else expected


def paths_for_events(*probabilities):
    """
    Paths at which each event is expected to give ``MIN_EVENTS`` of its rarer outcome.

    ``ceil(MIN_EVENTS / min(p, 1 - p))`` for the rarest of the probabilities
    (floats or :class:`Probability`, whose q is exact where ``1 - p`` rounds).

    Returns
    -------
    int or None
        None when an event is certain (p = 0 or 1): no number of paths helps.

    """
    rarest = min(_rarer(p) for p in probabilities)
    if not rarest > 0:
        return None
    # The product is rounded; a needed count within rounding of an integer is that integer.
    return math.ceil(MIN_EVENTS / rarest * (1.0 - 1e-12))


def finite_or_none(value):
    """Return ``float(value)``, or None for None and non-finite numbers (JSON-safe)."""
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


@dataclass(frozen=True)
class Check:
    """
    The outcome of one comparison.

    Attributes
    ----------
    name : str
        Short identifier, e.g. 'halfspace_plan'.
    passed : bool
    value : float
        The measured figure (an estimate, a margin or a ratio).
    expected : float
        What the engine or the theory predicts for it.
    se : float or None
        Standard error of ``value`` when it is statistical.
    detail : str
        One sentence on what was compared and how.
    number : int
        The check (1-7) it belongs to.
    relation : str
        How value and expected are compared: '~' (within ``SE_MULTIPLE`` SE),
        '>=', '<=' or '=='.
    inconclusive : bool
        Too few paths to decide (``passed`` is then False).
    paths_needed : int or None
        Paths per simulation at which an inconclusive check could be decided.

    """

    name: str
    passed: bool
    value: float
    expected: float
    se: Optional[float] = None
    detail: str = ''
    number: int = 0
    relation: str = '~'
    inconclusive: bool = False
    paths_needed: Optional[int] = None

    @property
    def status(self):
        """Return :data:`PASS`, :data:`FAIL` or :data:`INCONCLUSIVE`."""
        if self.inconclusive:
            return INCONCLUSIVE
        return PASS if self.passed else FAIL

    def to_dict(self):
        """Plain dict; non-finite numbers become None."""
        return {'name': self.name, 'number': self.number, 'passed': bool(self.passed),
                'status': self.status, 'value': finite_or_none(self.value),
                'expected': finite_or_none(self.expected), 'se': finite_or_none(self.se),
                'relation': self.relation, 'detail': self.detail,
                'paths_needed': self.paths_needed}


def statistical(name, number, estimate, expected, detail, paths_needed=None):
    """
    Return a '~' check: within ``SE_MULTIPLE`` SE, and enough events for a proportion.

    Inconclusive when the estimate has fewer paths than ``paths_needed``
    (for a proportion by default :func:`paths_for_events` of the prediction).

    Parameters
    ----------
    name : str
        Identifier of the check.
    number : int
        The check it belongs to.
    estimate : Estimate
        The simulated figure with its SE.
    expected : float or Probability
        The prediction (a :class:`Probability` gives the rarer outcome exactly).
    detail : str
        What was compared; the z-score (and a shortage of events) is appended.
    paths_needed : int, optional
        Paths the estimate needs to decide the comparison.

    Returns
    -------
    Check

    """
    if paths_needed is None and estimate.kind == 'proportion':
        paths_needed = paths_for_events(expected)
    expected = _value(expected)
    deviation = abs(estimate.value - expected)
    passed = math.isfinite(deviation) and deviation <= SE_MULTIPLE * estimate.se
    inconclusive = paths_needed is not None and paths_needed > estimate.paths
    if inconclusive:
        passed = False
        detail += (f'; inconclusive: too few paths to decide (fewer than {MIN_EVENTS} events '
                   f'of the rarer outcome expected in {estimate.paths} paths); '
                   f'--paths {paths_needed} would decide it')
    elif estimate.kind == 'proportion':
        seen = estimate.paths * min(estimate.value, 1.0 - estimate.value)
        wanted = estimate.paths * min(expected, 1.0 - expected)
        if min(seen, wanted) < MIN_EVENTS:
            passed = False
            detail += (f'; too few events seen for this probability ({seen:.0f} seen, '
                       f'{wanted:.3g} expected, at least {MIN_EVENTS} needed)')
    z = estimate.z(expected)
    return Check(name=name, passed=bool(passed), value=estimate.value, expected=expected,
                 se=estimate.se, detail=f'{detail}; z = {z:+.2f}', number=number,
                 inconclusive=inconclusive, paths_needed=paths_needed if inconclusive else None)


@dataclass(frozen=True)
class Case:
    """One estimate of an :func:`aggregate` check, its prediction and a label."""

    estimate: Estimate
    expected: object
    label: str


def aggregate(name, number, cases, detail):
    """
    One '~' check for several estimates: passes when all do; the worst (largest |z|) is shown.

    Parameters
    ----------
    name, number
        As for :func:`statistical`.
    cases : list of Case
        The estimates, each with its prediction and label.
    detail : str
        What was compared; the worst case and a summary of all are appended.

    """
    checks = [statistical(name, number, case.estimate, case.expected, case.label)
              for case in cases]
    worst = max(range(len(cases)),
                key=lambda i: abs(cases[i].estimate.z(_value(cases[i].expected))))
    summary = '; '.join(f'{case.label}: {case.estimate.value:.6g} +- {case.estimate.se:.2g}'
                        for case in cases)
    shown = checks[worst]
    failed = any(c.status == FAIL for c in checks)
    undecided = [c.paths_needed for c in checks if c.inconclusive]
    inconclusive = bool(undecided) and not failed
    return Check(name=name, passed=all(c.passed for c in checks), value=shown.value,
                 expected=shown.expected, se=shown.se,
                 detail=f'{detail}; worst case shown; {summary}', number=number,
                 inconclusive=inconclusive, paths_needed=max(undecided) if inconclusive else None)
