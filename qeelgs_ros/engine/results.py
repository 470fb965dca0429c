"""Plain result records returned by the solver; no ROS types, no formatting."""

from dataclasses import dataclass, field, fields
import math
from typing import List, Optional

import numpy as np

__all__ = ['DeterministicOutcome', 'DirectionStatistics', 'EnergyResult', 'FEEDBACK_ABSENT',
           'json_safe', 'PlanResult',
           'ProbabilityResult', 'Record', 'SnrResult']

#: Start of the reason given when an energy answer has no closed-loop figures.
FEEDBACK_ABSENT = 'closed-loop figures absent'


def json_safe(value):
    """
    Return ``value`` as plain JSON-safe Python values.

    Arrays and numpy scalars become lists and floats, dicts, lists and tuples
    are converted item by item, and non-finite floats become None (strict JSON
    has no inf or NaN).
    """
    if isinstance(value, dict):
        return {key: json_safe(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(item) for item in value]
    if hasattr(value, 'tolist'):
        return json_safe(value.tolist())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


class Record:
    """Mixin: ``to_dict()`` with JSON-safe values (infinite -> None)."""

    #: Leading keys of ``to_dict()``: the published order, where inheritance would
    #: otherwise put the shared fields first; the other fields follow as declared.
    KEY_ORDER = ()

    @classmethod
    def keys(cls):
        """Return the field names in the published order (:attr:`KEY_ORDER` first)."""
        names = [item.name for item in fields(cls)]
        ordered = [name for name in cls.KEY_ORDER if name in names]
        return ordered + [name for name in names if name not in ordered]

    def to_dict(self):
        """Return the fields as a dict of plain Python values; non-finite numbers become None."""
        return {name: json_safe(getattr(self, name)) for name in self.keys()}


@dataclass(frozen=True)
class DirectionStatistics(Record):
    """
    The statistics of one direction w on one horizon that every answer about it starts with.

    ``r2 = w_wc_w / w_v_w``; ``w_v_w`` is the full terminal variance of
    ``w^T X_T`` (``V_T`` plus ``Psi P0 Psi^T`` for a random initial state).
    ``rel_error_estimate`` is the estimated relative error of the answer's
    main figure (``r2``, or ``e_min``), None when it is not given (an
    unreachable direction); a figure whose estimate would exceed 1e-6 is
    refused instead (``NumericalLimitError``).
    """

    r2: float
    w_wc_w: float
    w_v_w: float
    horizon: float
    rel_error_estimate: Optional[float]


@dataclass(frozen=True)
class SnrResult(DirectionStatistics):
    """
    Controllability-to-noise ratio ``R_T^2 = w^T W_c w / w^T V w`` of one direction.

    With a sample time the ``*_zoh`` and ``*_discrete`` ratios of the sampled
    metrics are given too, each with its estimated relative error; a sampled
    figure that is None has its ``sampled_reason``.  ``reason`` says why a
    direction is not reachable.
    """

    KEY_ORDER = ('r2', 'w_wc_w', 'w_v_w', 'reachable', 'horizon')

    reachable: bool
    sample_time: Optional[float] = None
    r2_zoh: Optional[float] = None
    r2_discrete: Optional[float] = None
    rel_error_estimate_zoh: Optional[float] = None
    rel_error_estimate_discrete: Optional[float] = None
    sampled_reason: str = ''
    reason: str = ''


@dataclass(frozen=True)
class EnergyResult(DirectionStatistics):
    """
    Minimal energy that moves ``P(w^T X_T >= threshold)`` from p0 to p1.

    ``e_min = z_gap^2 / (2 r2)``; ``beta`` is the matched-filter gain and
    ``shift = z_gap sqrt(w_v_w)`` the terminal mean shift.  Probabilities come
    with their complements (``q = 1 - p``) for the tails.  Not ``feasible``:
    the direction is unreachable, ``e_min`` is infinite and ``reason`` says why.
    """

    KEY_ORDER = ('feasible', 'e_min', 'r2', 'p0', 'q0', 'p1', 'q1', 'z_gap', 'beta', 'shift',
                 'w_wc_w', 'w_v_w', 'horizon')

    feasible: bool
    e_min: float
    p0: float
    q0: float
    p1: float
    q1: float
    z_gap: float
    beta: float
    shift: float
    sample_time: Optional[float] = None
    steps: Optional[int] = None
    e_min_zoh: Optional[float] = None
    e_min_discrete: Optional[float] = None
    rel_error_estimate_zoh: Optional[float] = None
    rel_error_estimate_discrete: Optional[float] = None
    sampled_reason: str = ''
    reason: str = ''


@dataclass(frozen=True)
class ProbabilityResult(Record):
    """
    Highest and lowest event probability reachable with an energy budget.

    ``p1_max = Phi(z0 + sqrt(2 E r2))`` and ``p1_min = Phi(z0 - sqrt(2 E r2))``,
    with complements ``q1_max``, ``q1_min``.
    """

    energy: float
    p1_max: float
    q1_max: float
    p1_min: float
    q1_min: float
    p0: float
    q0: float
    r2: float
    z_shift: float
    reachable: bool
    horizon: float
    rel_error_estimate: Optional[float] = None


@dataclass(frozen=True)
class PlanResult(Record):
    """
    An optimal ZOH command sequence and its bookkeeping.

    ``u`` is ``steps x input_dim`` (row k holds on ``[k dt, (k + 1) dt)``);
    ``energy`` and ``shift`` are summed from ``u`` itself, ``e_min`` is the
    closed form of the same metric, ``rel_error_estimate`` its estimated
    relative error.
    """

    mode: str
    sample_time: float
    steps: int
    input_dim: int
    u: np.ndarray = field(repr=False)
    energy: float
    e_min: float
    shift: float
    target_shift: float
    p0: float
    q0: float
    p1: float
    q1: float
    r2: float
    horizon: float
    w: List[float]
    threshold: float
    rel_error_estimate: Optional[float] = None


@dataclass(frozen=True)
class DeterministicOutcome(Record):
    """
    The answer about a direction w whose terminal value ``w^T X_T`` has no variance.

    When ``w^T (V_T + Psi P0 Psi^T) w = 0`` (the noise never reaches w and the
    initial state adds no spread) ``w^T X_T`` equals its mean: under zero input
    the event ``{w^T X_T >= threshold}`` holds with ``probability`` exactly 1 or 0
    (1 when the mean meets the threshold exactly: the event is a closed
    halfspace).  No open-loop input gives a probability strictly between 0 and 1;
    an input only shifts the value, deterministically.

    Attributes
    ----------
    probability : float
        1.0 or 0.0, the event's probability under zero input.
    mean : float
        ``w^T e^{AT} x0``, the value of ``w^T X_T`` under zero input.
    threshold : float
        The event level a.
    margin : float
        ``mean - threshold``; ``margin_error`` bounds its rounding.
    std_bound : float
        Bound of the standard deviation of ``w^T X_T`` (0 when exactly deterministic;
        the size of what rounding leaves otherwise).
    w_wc_w : float
        ``w^T W_c w``: 0 when no input moves ``w^T X_T`` either.
    reachable : bool
        Whether ``w^T W_c w`` is resolved from zero.
    shift : float
        The shift that turns the outcome over: ``-margin`` (the least shift making the
        event certain when it fails; with an event that holds, any shift below it
        makes the event fail).
    energy : float
        ``shift^2 / (2 w^T W_c w)``, the energy of that shift (inf when not reachable).
    horizon : float
    reason : str
        All of the above in words.

    """

    probability: float
    mean: float
    threshold: float
    margin: float
    margin_error: float
    std_bound: float
    w_wc_w: float
    reachable: bool
    shift: float
    energy: float
    horizon: float
    reason: str = ''
