"""
The request being validated: the model with a sample time, the event threshold and E_min.

Every check starts from a :class:`ValidationSetup` made by :func:`prepare`;
the run-wide limits (:data:`DEFAULT_PATHS`, :data:`MAX_PATHS`) and the seed
streams (:func:`seed_sequence`) live here too, so that importing them is cheap.
"""

from dataclasses import dataclass
import math
from typing import Tuple

import numpy as np

from ..engine.equality import Probability, resolve
from ..engine.model import ModelError
from ..engine.solver import Solver

__all__ = ['baseline_arguments', 'check_paths', 'DEFAULT_PATHS', 'DEFAULT_STEPS', 'MAX_PATHS',
           'prepare', 'seed_sequence', 'ValidationSetup']

#: Default number of simulated paths per simulation.
DEFAULT_PATHS = 200_000
#: Largest number of paths accepted.
MAX_PATHS = 10 ** 10
#: Sample time chosen when the model has none: ``T / DEFAULT_STEPS``.
DEFAULT_STEPS = 100


@dataclass(frozen=True)
class ValidationSetup:
    """
    The request being validated, with an event threshold consistent with p0.

    Attributes
    ----------
    solver : Solver
        Solver of the validated model: the given one, with a sample time added
        when it had none and ``event.threshold`` moved so that
        ``P(w^T X_T >= threshold) = p0`` when p0 was given.
    probabilities : dict
        ``p1``, ``q1``, ``p0``, ``q0`` as given (None when absent).
    target, baseline : Probability
    energy : EnergyResult
        ``solver.min_energy`` of the request.
    mean0 : float
        ``w^T e^{A T} x0``, the mean of ``w^T X_T`` without control.
    notes : tuple of str
        What the validation chose (sample time, threshold).
    sample_time_given : bool
        The model came with its own sample time (else ``T / DEFAULT_STEPS``).

    """

    solver: Solver
    probabilities: dict
    target: Probability
    baseline: Probability
    energy: object
    mean0: float
    notes: Tuple[str, ...] = ()
    sample_time_given: bool = True

    @property
    def model(self):
        """Return the validated :class:`Model`."""
        return self.solver.model

    @property
    def sample_time(self):
        """ZOH sample time dt [s]."""
        return self.model.sample_time

    @property
    def steps(self):
        """Return the number of ZOH steps N = T / dt."""
        return self.model.steps

    @property
    def sampled(self):
        """Return the solver's ``SampledSchedule``: the exact chain, item by item in time."""
        return self.solver.cache.sampled(self.model.horizon, self.sample_time)

    @property
    def chain(self):
        """Return the exact ZOH chain of a constant plant: ``A_d``, ``B_d``, ``Sigma_d``."""
        return self.sampled.chain

    @property
    def sd(self):
        """Return the standard deviation of ``w^T X_T`` (with ``Psi P0 Psi^T``)."""
        return math.sqrt(self.energy.w_v_w)


def _terminal_mean(solver, w, horizon):
    """``w^T e^{A T} x0``: the mean of ``w^T X_T`` without control."""
    transition = solver.cache.horizon(horizon).transition
    return float(np.asarray(w) @ transition @ solver.model.x0)


def baseline_arguments(baseline):
    """``p0`` or ``q0`` keywords carrying a :class:`Probability` at full accuracy."""
    if baseline.p <= baseline.q:
        return {'p0': baseline.p, 'q0': None}
    return {'p0': None, 'q0': baseline.q}


def prepare(solver, p1=None, q1=None, p0=None, q0=None):
    """
    Set up the validation of one request.

    Without a sample time in the model, ``T / DEFAULT_STEPS`` is used.  When p0
    (or q0) is given, the event threshold becomes
    ``a = w^T e^{A T} x0 - Phi^-1(p0) sqrt(w^T V w)`` so that the simulated
    uncontrolled system has exactly that baseline.

    Returns
    -------
    ValidationSetup

    Raises
    ------
    ModelError
        Bad probabilities, or an unreachable direction with ``p1 != p0``.

    """
    model = solver.model
    notes = []
    given = model.sample_time is not None
    if not given:
        dt = model.horizon / DEFAULT_STEPS
        model = model.replace(sample_time=dt)
        notes.append(f'the model has no sample time; T/{DEFAULT_STEPS} = {dt:.6g} s is used')
    target = resolve('p1', p1, q1)
    if target is None:
        raise ModelError('p1', 'give the target probability p1 or its complement q1')
    solver = solver.with_model(model)
    horizon = model.horizon
    mean0 = _terminal_mean(solver, model.w, horizon)
    sd = math.sqrt(solver.snr().w_v_w)
    baseline = resolve('p0', p0, q0)
    if baseline is not None:
        threshold = mean0 - baseline.z * sd
        model = model.replace(threshold=threshold)
        solver = solver.with_model(model)
        notes.append(f'event threshold a = {threshold:.10g} gives P(w^T X_T >= a) = p0 '
                     'without control')
    else:
        baseline = Probability.from_z((mean0 - model.threshold) / sd)
    probabilities = {'p1': p1, 'q1': q1, 'p0': p0, 'q0': q0}
    energy = solver.min_energy(**probabilities)
    if not energy.feasible:
        raise ModelError('w', energy.reason)
    return ValidationSetup(solver=solver, probabilities=probabilities, target=target,
                           baseline=baseline, energy=energy, mean0=mean0, notes=tuple(notes),
                           sample_time_given=given)


def seed_sequence(seed, *key):
    """Return ``SeedSequence(seed, spawn_key=key)``: the stream of one check's simulation."""
    return np.random.SeedSequence(int(seed), spawn_key=tuple(int(k) for k in key))


def check_paths(paths):
    """
    Return ``paths`` as an int.

    Raises
    ------
    ModelError
        'paths' is not an integer in ``[1, MAX_PATHS]``.

    """
    if isinstance(paths, bool) or not float(paths).is_integer() or not 1 <= paths <= MAX_PATHS:
        raise ModelError('paths', f'must be an integer in [1, {MAX_PATHS}], got {paths!r}')
    return int(paths)
