"""
What governs an ExecutePlan stream: the execution parameters, checked as a whole, and the limits.

:func:`execution_settings` turns the execution parameters (``late_tolerance``,
``final_command``, ``max_command``, ``joints``, ``trajectory_field``,
``state_timeout``) into one :class:`ExecutionSettings` or refuses them naming the
field; :func:`clip_commands` applies ``max_command``; :func:`terminal_shift` gives
the terminal mean shift of the clipped commands through the exact ZOH map.
"""

from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np

from ..engine import ModelError
from ..params.table import FINAL_COMMANDS, TRAJECTORY_FIELDS
from ..simulation.drifts import mean_shift, zoh_drift

__all__ = ['clip_commands', 'execution_settings', 'ExecutionSettings', 'terminal_shift']


@dataclass(frozen=True)
class ExecutionSettings:
    """The execution parameters, checked (see :func:`execution_settings`)."""

    final_command: str
    late_tolerance: float
    state_timeout: float
    skipped_warn_fraction: float
    max_command: Optional[np.ndarray]
    joints: Tuple[str, ...]
    trajectory_field: str

    def tolerance(self, sample_time):
        """Return the lateness [s] beyond which a command is skipped (0: half a step)."""
        return self.late_tolerance if self.late_tolerance > 0.0 else 0.5 * sample_time

    def estimate_timeout(self, sample_time):
        """Return the age [s] beyond which a state estimate is stale (0: two steps)."""
        return self.state_timeout if self.state_timeout > 0.0 else 2.0 * sample_time


def _choice(values, name, choices):
    value = values[name]
    if not isinstance(value, str) or value not in choices:
        raise ModelError(name, f'must be one of {", ".join(choices)}, got {value!r}')
    return value


def _fraction(values, name, upper):
    value = values[name]
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
            0.0 <= value <= upper):
        raise ModelError(name, f'must be a number in [0, {upper:g}], got {value!r}')
    return float(value)


def _joint_names(value):
    if isinstance(value, str):
        names = [name.strip() for name in value.split(',')]
        return tuple(name for name in names if name) if value.strip() else ()
    if isinstance(value, (list, tuple)) and all(isinstance(name, str) for name in value):
        if any(not name.strip() for name in value):
            raise ModelError('joints', 'joint names must not be empty')
        return tuple(value)
    raise ModelError('joints', f'expected joint names (a list or one comma-separated string), '
                               f'got {value!r}')


def execution_settings(values, input_dim):
    """
    Check the execution parameters against the model's input dimension.

    Parameters
    ----------
    values : dict
        ``{name: value}`` of every entry of ``EXECUTION_PARAMETERS``.
    input_dim : int
        m, the number of inputs (one joint and one limit per input).

    Returns
    -------
    ExecutionSettings

    Raises
    ------
    ModelError
        Naming the parameter and the reason.

    """
    limits = values['max_command']
    if limits is None or len(limits) == 0:
        limits = None
    else:
        if any(isinstance(x, (bool, str)) for x in limits):
            raise ModelError('max_command', f'expected numbers, got {list(limits)!r}')
        limits = np.asarray(limits, dtype=float)
        if len(limits) != input_dim:
            raise ModelError('max_command', f'expected {input_dim} numbers (one per input), '
                                            f'got {len(limits)}')
        if not (np.isfinite(limits).all() and (limits > 0.0).all()):
            raise ModelError('max_command', f'must be finite and > 0, got {limits.tolist()}')
    joints = _joint_names(values['joints'])
    if joints and len(joints) != input_dim:
        raise ModelError('joints', f'expected {input_dim} names (one per input), '
                                   f'got {len(joints)}')
    if len(set(joints)) != len(joints):
        raise ModelError('joints', f'names must be distinct, got {list(joints)}')
    return ExecutionSettings(
        final_command=_choice(values, 'final_command', FINAL_COMMANDS),
        late_tolerance=_fraction(values, 'late_tolerance', 3600.0),
        state_timeout=_fraction(values, 'state_timeout', 3600.0),
        skipped_warn_fraction=_fraction(values, 'skipped_warn_fraction', 1.0),
        max_command=limits, joints=joints,
        trajectory_field=_choice(values, 'trajectory_field', TRAJECTORY_FIELDS))


def clip_commands(u, limits):
    """
    Clip ZOH rows to ``|u_i| <= limits[i]``.

    Parameters
    ----------
    u : ndarray, shape (steps, m)
        The plan's rows.
    limits : ndarray, shape (m,), or None
        ``max_command`` (None: no limit).

    Returns
    -------
    clipped : ndarray, shape (steps, m)
        ``u`` itself when nothing changes.
    rows : int
        Number of rows changed.

    """
    if limits is None:
        return u, 0
    clipped = np.clip(u, -limits, limits)
    changed = int(np.count_nonzero((clipped != u).any(axis=1)))
    return (clipped, changed) if changed else (u, 0)


def terminal_shift(A_d, B_d, u, w):
    """
    Return ``w^T x_N`` for ``x_{k+1} = A_d x_k + B_d u_k``, ``x_0 = 0`` (the ZOH mean shift).

    Parameters
    ----------
    A_d : ndarray, shape (n, n)
        Transition matrix of the exact ZOH chain of the plan's sample time.
    B_d : ndarray, shape (n, m)
        Input matrix of that chain.
    u : ndarray, shape (steps, m)
        The commands.
    w : array_like, shape (n,)
        Event normal.

    Returns
    -------
    float

    """
    return float(np.asarray(w, dtype=float) @ mean_shift(A_d, zoh_drift(B_d, u)))
