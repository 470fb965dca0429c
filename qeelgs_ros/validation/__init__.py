"""
Monte Carlo validation of the engine: the checks behind ``qeelgs validate`` and ``~/validate``.

Layout: :mod:`.request` (the request being validated, :func:`prepare`),
:mod:`.outcome` (:class:`Check` and the pass/fail policy), :mod:`.progress`
(one progress scale), :mod:`.simulations` (what the checks share), one module
per check (:mod:`.halfspace` 1, :mod:`.continuous` 2, :mod:`.kl` 3,
:mod:`.optimality` 4, :mod:`.events` 5, :mod:`.stress` 6, :mod:`.sampling` 7,
:mod:`.feedback` 8),
:mod:`.run` (:func:`run_validation`, :func:`validate_quick`) and
:mod:`.report` (figures and a Markdown report; imports matplotlib, so it is
not imported here).  Importing this package loads none of them: each name
below is imported from its module on first use (so that the parameter table
and the command line, which need only the request's limits, start fast), and
neither scipy.stats nor matplotlib is loaded until a check or a report runs.
"""

import importlib

#: The module that defines each public name.
_SOURCES = {
    'ball_energy': '.events', 'baseline_arguments': '.request', 'Check': '.outcome',
    'CHECKS': '.run', 'check_continuous': '.continuous', 'check_events': '.events',
    'check_feedback': '.feedback', 'check_halfspace': '.halfspace', 'check_kl': '.kl',
    'check_optimality': '.optimality', 'check_sampling': '.sampling', 'check_stress': '.stress',
    'DEFAULT_PATHS': '.request', 'FAILED': '.run', 'feedback_answer': '.feedback',
    'fine_grid': '.continuous', 'FineGrid': '.continuous', 'INCONCLUSIVE': '.run',
    'interval_energies': '.events', 'MAX_PATHS': '.request', 'PASSED': '.run',
    'prepare': '.request', 'QuickValidation': '.run', 'run_validation': '.run',
    'sampling_curve': '.sampling', 'SamplingCurve': '.sampling', 'SE_MULTIPLE': '.outcome',
    'SimulationCache': '.simulations', 'Stopped': '..simulation', 'validate_quick': '.run',
    'ValidationReport': '.run', 'ValidationSetup': '.request',
}

__all__ = sorted(_SOURCES, key=str.lower)


def __getattr__(name):
    """Import a public name from its module on first use (PEP 562)."""
    source = _SOURCES.get(name)
    if source is None:
        raise AttributeError(f'module {__name__!r} has no attribute {name!r}')
    value = getattr(importlib.import_module(source, __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_SOURCES))
