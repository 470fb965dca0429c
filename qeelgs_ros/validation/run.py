"""
A validation run: the selected checks on one request, with one progress scale.

:data:`CHECKS` lists the eight checks (number -> title) from their modules;
:func:`run_validation` runs a selection and returns a :class:`ValidationReport`
(check 8, the closed loop, runs by default only when the model has a sample
time: its policy acts at the samples);
:func:`validate_quick` runs checks 1-3 and returns the figures of the node's
``~/validate`` action.  A statistical check passes when the prediction lies
within :data:`SE_MULTIPLE` standard errors of the estimate; with 24 such tests
in a full run (and one one-sided test of check 8), the chance of a false alarm
is about 25 * 6.3e-5 = 1.6e-3.
Every check is seeded from ``SeedSequence(seed)`` with its own spawn key, so a
seed gives the same numbers whichever checks are run.
"""

from dataclasses import dataclass, field
import math
from typing import Callable, Optional, Tuple

from . import continuous, events, feedback, halfspace, kl, optimality, sampling, stress
from .outcome import Check, FAIL, finite_or_none, SE_MULTIPLE
from .progress import stop_requested, Tracker
from .request import check_paths, DEFAULT_PATHS, MAX_PATHS, prepare, ValidationSetup
from .simulations import SimulationCache
from ..engine.model import ModelError
from ..simulation import Stopped

__all__ = ['CHECKS', 'DEFAULT_PATHS', 'FAILED', 'INCONCLUSIVE', 'MAX_PATHS', 'PASSED',
           'QuickValidation', 'run_validation', 'SE_MULTIPLE', 'Stopped', 'validate_quick',
           'ValidationReport']

#: The check modules in the order they run.
MODULES = (halfspace, continuous, kl, optimality, events, stress, sampling, feedback)
#: Number -> title of the eight checks.
CHECKS = {module.NUMBER: module.TITLE for module in MODULES}
_BY_NUMBER = {module.NUMBER: module for module in MODULES}
#: Checks that run by default only when the model has its own sample time.
SAMPLED_ONLY = (feedback.NUMBER,)
#: Checks that step the time-varying chain of a schedule of segments.
SCHEDULE_CHECKS = (halfspace.NUMBER,)
#: The outcomes of a run (:attr:`ValidationReport.status`).
PASSED, FAILED, INCONCLUSIVE = 'passed', 'failed', 'inconclusive'
#: Smallest share of the progress scale of a check [path-steps per path per ZOH step].
MIN_COST = 0.01


@dataclass(frozen=True)
class ValidationReport:
    """
    All checks of one validation run.

    Attributes
    ----------
    passed : bool
        Every check passed (False when one failed or is inconclusive).
    checks : tuple of Check
    paths : int
    seed : int
    setup : ValidationSetup
    data : dict
        Material for plots: 'histograms' (check 1), 'sampling' (check 7), 'grid' (checks 2-3),
        'feedback' (check 8: the closed-loop answer and its simulation).
    skipped : dict of int to str
        Checks of the default selection that did not run, with the reason.

    """

    passed: bool
    checks: Tuple[Check, ...]
    paths: int
    seed: int
    setup: ValidationSetup = field(repr=False, compare=False)
    data: dict = field(default_factory=dict, repr=False, compare=False)
    skipped: dict = field(default_factory=dict)

    @property
    def status(self):
        """Return :data:`FAILED` if a check failed, else :data:`INCONCLUSIVE` or :data:`PASSED`."""
        if any(item.status == FAIL for item in self.checks):
            return FAILED
        return INCONCLUSIVE if any(item.inconclusive for item in self.checks) else PASSED

    @property
    def paths_needed(self):
        """Return the paths that would decide every inconclusive check (None if there is none)."""
        needed = [item.paths_needed for item in self.checks if item.paths_needed is not None]
        return max(needed) if needed else None

    def check(self, name):
        """Return the check called ``name``."""
        for item in self.checks:
            if item.name == name:
                return item
        raise KeyError(name)

    def to_dict(self):
        """JSON-ready dict: ``passed``, ``checks`` and the request's figures."""
        setup = self.setup
        energy = setup.energy
        return {
            'passed': bool(self.passed), 'status': self.status,
            'paths_needed': self.paths_needed,
            'checks': [item.to_dict() for item in self.checks],
            'paths': self.paths, 'seed': self.seed,
            'p1': setup.target.p, 'q1': setup.target.q, 'p0': setup.baseline.p,
            'q0': setup.baseline.q, 'e_min': finite_or_none(energy.e_min), 'r2': energy.r2,
            'e_min_zoh': finite_or_none(energy.e_min_zoh),
            'e_min_discrete': finite_or_none(energy.e_min_discrete),
            'horizon': setup.model.horizon, 'sample_time': setup.sample_time, 'steps': setup.steps,
            'threshold': setup.model.threshold, 'se_multiple': SE_MULTIPLE,
            'notes': list(setup.notes),
            'skipped': [{'number': number, 'title': CHECKS[number], 'reason': reason}
                        for number, reason in sorted(self.skipped.items())],
            **self._feedback_figures(),
        }

    def _feedback_figures(self):
        """Return the engine's closed-loop figures of check 8 (empty when it did not run)."""
        closed = self.data.get('feedback')
        if closed is None:
            return {}
        figures = closed.answer.result
        return {key: finite_or_none(getattr(figures, key))
                for key in ('e_min_feedback', 'e_min_feedback_zoh', 'kl_floor',
                            'feedback_ratio')}


def _selected(checks):
    if checks is None:
        return tuple(CHECKS)
    wanted = f'expected check numbers 1-{len(CHECKS)}, got {checks!r}'
    try:
        chosen = sorted({int(c) for c in checks})
    except (TypeError, ValueError):
        raise ModelError('checks', wanted) from None
    if not chosen or chosen[0] < 1 or chosen[-1] > len(CHECKS):
        raise ModelError('checks', wanted)
    return tuple(chosen)


def _skipped(setup, checks):
    """
    Return the default checks that do not run, with the reason.

    Check 8 needs the model's own sample time; a schedule of several segments
    runs the checks of :data:`SCHEDULE_CHECKS` only, and refuses the others
    when they are selected.
    """
    schedule = setup.model.schedule
    if len(schedule) > 1:
        reason = (f'the plant is a schedule of {len(schedule)} segments and this check takes '
                  'one constant plant; check 1 steps the time-varying chain')
        if checks is not None:
            for number in _selected(checks):
                if number not in SCHEDULE_CHECKS:
                    raise ModelError('checks', f'check {number} ({CHECKS[number]}): {reason}')
            return {}
        return {number: reason for number in CHECKS if number not in SCHEDULE_CHECKS}
    if checks is not None or setup.sample_time_given:
        return {}
    return {number: ('the model has no sample time and the feedback policy acts at the '
                     f'samples; give sample_time, or select it (--checks {number}) to use '
                     f'T/{setup.steps}')
            for number in SAMPLED_ONLY}


def _planned_costs(setup, chosen, fine_steps):
    """Path-steps per path that each check will simulate (for the progress fraction)."""
    return {number: max(_BY_NUMBER[number].cost(setup, chosen, fine_steps),
                        MIN_COST * setup.steps)
            for number in chosen}


def _report_data(cache):
    data = {}
    histograms = cache.histograms()
    if histograms is not None:
        data['histograms'] = histograms
    if cache.sampling is not None:
        data['sampling'] = cache.sampling
    if cache.grid is not None:
        data['grid'] = cache.grid
    if cache.feedback is not None:
        data['feedback'] = cache.feedback
    return data


def run_validation(solver, p1=None, q1=None, p0=None, q0=None, paths=DEFAULT_PATHS, seed=0,
                   progress: Optional[Callable[[float, float, float], None]] = None,
                   should_stop: Optional[Callable[[], bool]] = None, checks=None,
                   hold_target=False):
    """
    Run the selected checks (all eight by default) on one request.

    Parameters
    ----------
    solver : Solver
        Solver of the model to validate (its Gramian cache is reused).
    p1, q1, p0, q0 : float, optional
        As for :meth:`Solver.min_energy`; p0 (or q0) also sets the event threshold.
    paths : int
        Paths per simulation.
    seed : int
        Root seed; each check draws from its own stream.
    progress : callable, optional
        ``progress(fraction_done, running_estimate, running_se)`` after every chunk
        of paths: the fraction of the whole run and the running estimate of the
        headline figure of the check in progress (check 1: p1 under the plan, also
        while its no-control paths run).  With ``hold_target``, the p1 estimate of
        check 1 is shown throughout, held at its final value after check 1.
    should_stop : callable, optional
        Checked between chunks and checks; when it returns True,
        :class:`Stopped` is raised with ``checks`` (those finished).
    checks : iterable of int, optional
        Subset of 1-8.  By default all, except check 8 when the model has no
        sample time, and for a schedule of segments all but check 1 (listed in
        :attr:`ValidationReport.skipped`; selected, they are refused).
    hold_target : bool
        Report the p1 estimate of check 1 as the running estimate throughout.

    Returns
    -------
    ValidationReport

    Raises
    ------
    ModelError
        Bad input.
    Stopped
        On request by ``should_stop``.

    """
    paths = check_paths(paths)
    chosen = _selected(checks)
    setup = prepare(solver, p1=p1, q1=q1, p0=p0, q0=q0)
    skipped = _skipped(setup, checks)
    chosen = tuple(number for number in chosen if number not in skipped)
    cache = SimulationCache()
    if continuous.NUMBER in chosen or kl.NUMBER in chosen:
        cache.grid = continuous.fine_grid(setup, paths)
    costs = _planned_costs(setup, chosen, cache.grid.steps if cache.grid is not None else 0)
    tracker = Tracker(progress, sum(costs.values()))
    results = []
    try:
        for number in chosen:
            stop_requested(should_stop)
            primary = number == halfspace.NUMBER or not hold_target
            results.extend(_BY_NUMBER[number].run(
                setup, paths, seed, progress=tracker.simulation(costs[number], primary),
                should_stop=should_stop, cache=cache))
            tracker.advance(costs[number])
            if progress is not None and hold_target and tracker.held is not None:
                progress(min(1.0, tracker.done / tracker.total), *tracker.held)
    except Stopped as error:
        error.checks = tuple(results)
        raise
    if progress is not None:
        final = tracker.held if hold_target and tracker.held else (math.nan, math.nan)
        progress(1.0, *final)
    return ValidationReport(passed=all(c.passed for c in results), checks=tuple(results),
                            paths=paths, seed=int(seed), setup=setup, data=_report_data(cache),
                            skipped=skipped)


@dataclass(frozen=True)
class QuickValidation:
    """
    The figures of checks 1-3 (the result of the node's ``~/validate`` action).

    Probabilities are of ``{w^T X_T >= a}``; ``energy`` is ``E_min`` (continuous,
    dimensionless) and ``kl_estimate`` its Girsanov estimate from the fine-grid paths.
    """

    passed: bool
    paths: int
    p1_expected: float
    p1_estimate: float
    p1_se: float
    p0_expected: float
    p0_estimate: float
    p0_se: float
    p1_continuous_estimate: float
    p1_continuous_se: float
    energy: float
    kl_estimate: float
    kl_se: float
    check_names: Tuple[str, ...]
    check_passed: Tuple[bool, ...]

    def to_dict(self):
        """Plain dict (tuples as lists)."""
        return {key: (list(value) if isinstance(value, tuple) else value)
                for key, value in self.__dict__.items()}


def validate_quick(solver, p1=None, q1=None, p0=None, q0=None, paths=DEFAULT_PATHS, seed=0,
                   progress=None, should_stop=None):
    """
    Run checks 1-3 only and return the figures of the ``~/validate`` action result.

    ``progress(fraction_done, p1_estimate, p1_se)`` reports the running estimate of
    p1 under the ZOH plan (held once that simulation is done).  Cancel by making
    ``should_stop()`` return True: :class:`Stopped` is raised between chunks.

    Returns
    -------
    QuickValidation

    """
    report = run_validation(solver, p1=p1, q1=q1, p0=p0, q0=q0, paths=paths, seed=seed,
                            progress=progress, should_stop=should_stop,
                            checks=(halfspace.NUMBER, continuous.NUMBER, kl.NUMBER),
                            hold_target=True)
    plan, baseline = report.check('halfspace_plan'), report.check('halfspace_no_control')
    continuous_plan, kl_check = report.check('continuous_plan'), report.check('kl_continuous')
    return QuickValidation(
        passed=report.passed, paths=report.paths, p1_expected=plan.expected,
        p1_estimate=plan.value, p1_se=plan.se, p0_expected=baseline.expected,
        p0_estimate=baseline.value, p0_se=baseline.se,
        p1_continuous_estimate=continuous_plan.value, p1_continuous_se=continuous_plan.se,
        energy=report.setup.energy.e_min, kl_estimate=kl_check.value, kl_se=kl_check.se,
        check_names=tuple(c.name for c in report.checks),
        check_passed=tuple(bool(c.passed) for c in report.checks))
