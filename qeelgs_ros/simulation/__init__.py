"""
The path simulator of the exact sampled-data chain.

:mod:`.simulator` propagates paths in reproducible blocks (a constant chain,
or the pieces of a time-varying one: :mod:`.schedule_simulator`); :mod:`.drifts`
builds the per-step increments of an input; :mod:`.events` gives the
statistics of the terminal state; :mod:`.estimates` holds the records a run
returns (estimates with standard errors, histograms).
"""

from .drifts import (chain_kl, continuous_drift, initial_factor, mean_shift, noise_root,
                     whitened_drift, zoh_drift)
from .estimates import (binomial_se, BlockMoments, Estimate, Histogram, HistogramRequest,
                        RunningMoments)
from .events import ellipsoid, halfspace, interval, projection
from .schedule_simulator import chain_items, simulate_schedule, simulate_zoh_schedule
from .simulator import (BLOCK_ELEMENTS, block_paths, bytes_per_path, CHUNK_BYTES, chunk_paths,
                        LOG_LIKELIHOOD_RATIO, MAX_BLOCK_PATHS, MIN_BLOCK_PATHS, simulate,
                        simulate_pieces, simulate_zoh, SimulationResult, Stopped)

__all__ = ['binomial_se', 'BLOCK_ELEMENTS', 'block_paths', 'BlockMoments', 'bytes_per_path',
           'chain_items', 'chain_kl', 'CHUNK_BYTES', 'chunk_paths', 'continuous_drift',
           'ellipsoid', 'Estimate', 'halfspace', 'Histogram', 'HistogramRequest',
           'initial_factor', 'interval',
           'LOG_LIKELIHOOD_RATIO', 'MAX_BLOCK_PATHS', 'mean_shift', 'MIN_BLOCK_PATHS',
           'noise_root', 'projection', 'RunningMoments', 'simulate', 'simulate_pieces',
           'simulate_schedule', 'simulate_zoh', 'simulate_zoh_schedule', 'SimulationResult',
           'Stopped', 'whitened_drift', 'zoh_drift']
