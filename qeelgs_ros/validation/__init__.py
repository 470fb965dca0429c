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
not imported here).  Importing this package loads neither scipy.stats nor
matplotlib.
"""

from .continuous import check_continuous, fine_grid, FineGrid
from .events import ball_energy, check_events, interval_energies
from .feedback import check_feedback, feedback_answer
from .halfspace import check_halfspace
from .kl import check_kl
from .optimality import check_optimality
from .outcome import Check, SE_MULTIPLE
from .request import baseline_arguments, DEFAULT_PATHS, MAX_PATHS, prepare, ValidationSetup
from .run import (CHECKS, FAILED, INCONCLUSIVE, PASSED, QuickValidation, run_validation,
                  validate_quick, ValidationReport)
from .sampling import check_sampling, sampling_curve, SamplingCurve
from .simulations import SimulationCache
from .stress import check_stress
from ..simulation import Stopped

__all__ = ['ball_energy', 'baseline_arguments', 'Check', 'CHECKS', 'check_continuous',
           'check_events', 'check_feedback', 'check_halfspace', 'check_kl', 'check_optimality',
           'check_sampling', 'check_stress', 'DEFAULT_PATHS', 'FAILED', 'feedback_answer',
           'fine_grid', 'FineGrid', 'INCONCLUSIVE', 'interval_energies', 'MAX_PATHS', 'PASSED',
           'prepare', 'QuickValidation', 'run_validation', 'sampling_curve', 'SamplingCurve',
           'SE_MULTIPLE', 'SimulationCache', 'Stopped', 'validate_quick', 'ValidationReport',
           'ValidationSetup']
