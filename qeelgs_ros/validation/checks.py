"""
Former single module of the Monte Carlo checks: the names it gave, re-exported.

The checks now live one per module (:mod:`.halfspace`, :mod:`.continuous`,
:mod:`.kl`, :mod:`.optimality`, :mod:`.events`, :mod:`.stress`,
:mod:`.sampling`), the run in :mod:`.run`; import them from
:mod:`qeelgs_ros.validation`.
"""

from .continuous import check_continuous, fine_grid, FineGrid
from .events import ball_energy, check_events, interval_energies
from .halfspace import check_halfspace, implied_energy, quantile_gap_estimate
from .kl import check_kl
from .optimality import check_optimality
from .outcome import Check, SE_MULTIPLE
from .request import (baseline_arguments, DEFAULT_PATHS, DEFAULT_STEPS, MAX_PATHS, prepare,
                      ValidationSetup)
from .run import CHECKS, QuickValidation, run_validation, validate_quick, ValidationReport
from .sampling import check_sampling, sampling_curve, SamplingCurve
from .stress import check_stress
from ..simulation import Stopped

__all__ = ['ball_energy', 'baseline_arguments', 'Check', 'CHECKS', 'check_continuous',
           'check_events', 'check_halfspace', 'check_kl', 'check_optimality', 'check_sampling',
           'check_stress', 'DEFAULT_PATHS', 'DEFAULT_STEPS', 'fine_grid', 'FineGrid',
           'implied_energy', 'interval_energies', 'MAX_PATHS', 'prepare', 'QuickValidation',
           'quantile_gap_estimate', 'run_validation', 'sampling_curve', 'SamplingCurve',
           'SE_MULTIPLE', 'Stopped', 'validate_quick', 'ValidationReport', 'ValidationSetup']
