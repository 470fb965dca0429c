"""
The outcome of one comparison and the pass/fail policy of the statistical checks.

A statistical comparison ('~') passes when the prediction lies within
:data:`SE_MULTIPLE` standard errors of the estimate and, for a proportion,
when both outcomes are expected and seen at least :data:`MIN_EVENTS` times.
Deterministic comparisons ('>=', '<=', '==') allow :data:`ENERGY_RTOL` for
rounding.
"""

from dataclasses import dataclass
import math
from typing import Optional

from ..simulation import Estimate

__all__ = ['aggregate', 'Case', 'Check', 'ENERGY_RTOL', 'finite_or_none', 'MIN_EVENTS',
           'SE_MULTIPLE', 'statistical']

#: A statistical check passes when ``|estimate - expected| <= SE_MULTIPLE * SE``.
SE_MULTIPLE = 4.0
#: A proportion is tested only when both outcomes are expected and seen this often.
MIN_EVENTS = 10
#: Relative tolerance of the deterministic inequalities (rounding only).
ENERGY_RTOL = 1e-9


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

    """

    name: str
    passed: bool
    value: float
    expected: float
    se: Optional[float] = None
    detail: str = ''
    number: int = 0
    relation: str = '~'

    def to_dict(self):
        """Plain dict; non-finite numbers become None."""
        return {'name': self.name, 'number': self.number, 'passed': bool(self.passed),
                'value': finite_or_none(self.value), 'expected': finite_or_none(self.expected),
                'se': finite_or_none(self.se), 'relation': self.relation, 'detail': self.detail}


def statistical(name, number, estimate, expected, detail):
    """
    Return a '~' check: within ``SE_MULTIPLE`` SE, and enough events for a proportion.

    Parameters
    ----------
    name : str
        Identifier of the check.
    number : int
        The check it belongs to.
    estimate : Estimate
        The simulated figure with its SE.
    expected : float
        The prediction.
    detail : str
        What was compared; the z-score (and a shortage of events) is appended.

    Returns
    -------
    Check

    """
    deviation = abs(estimate.value - expected)
    passed = math.isfinite(deviation) and deviation <= SE_MULTIPLE * estimate.se
    if estimate.kind == 'proportion':
        seen = estimate.paths * min(estimate.value, 1.0 - estimate.value)
        wanted = estimate.paths * min(expected, 1.0 - expected)
        if min(seen, wanted) < MIN_EVENTS:
            passed = False
            detail += (f'; too few paths for this probability ({seen:.0f} events seen, '
                       f'{wanted:.3g} expected, at least {MIN_EVENTS} needed): increase --paths')
    z = estimate.z(expected)
    return Check(name=name, passed=bool(passed), value=estimate.value, expected=expected,
                 se=estimate.se, detail=f'{detail}; z = {z:+.2f}', number=number)


@dataclass(frozen=True)
class Case:
    """One estimate of an :func:`aggregate` check, its prediction and a label."""

    estimate: Estimate
    expected: float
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
    worst = max(range(len(cases)), key=lambda i: abs(cases[i].estimate.z(cases[i].expected)))
    summary = '; '.join(f'{case.label}: {case.estimate.value:.6g} +- {case.estimate.se:.2g}'
                        for case in cases)
    shown = checks[worst]
    return Check(name=name, passed=all(c.passed for c in checks), value=shown.value,
                 expected=shown.expected, se=shown.se,
                 detail=f'{detail}; worst case shown; {summary}', number=number)
