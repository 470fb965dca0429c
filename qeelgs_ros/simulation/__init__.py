"""
The path simulator of the exact sampled-data chain.

:mod:`.simulator` propagates paths in reproducible blocks; :mod:`.drifts`
builds the per-step increments of an input; :mod:`.events` gives the
statistics of the terminal state; :mod:`.estimates` holds the records a run
returns (estimates with standard errors, histograms).
"""

from .drifts import (chain_kl, continuous_drift, initial_factor, mean_shift, noise_root,
                     whitened_drift, zoh_drift)
from .estimates import (binomial_se, BlockMoments, Estimate, Histogram, HistogramRequest,
                        RunningMoments)
from .events import ellipsoid, halfspace, interval, projection
from .simulator import (BLOCK_ELEMENTS, block_paths, bytes_per_path, CHUNK_BYTES, chunk_paths,
                        LOG_LIKELIHOOD_RATIO, MAX_BLOCK_PATHS, MIN_BLOCK_PATHS, simulate,
                        simulate_zoh, SimulationResult, Stopped)

__all__ = ['binomial_se', 'BLOCK_ELEMENTS', 'block_paths', 'BlockMoments', 'bytes_per_path',
           'chain_kl', 'CHUNK_BYTES', 'chunk_paths', 'continuous_drift', 'ellipsoid', 'Estimate',
           'halfspace', 'Histogram', 'HistogramRequest', 'initial_factor', 'interval',
           'LOG_LIKELIHOOD_RATIO', 'MAX_BLOCK_PATHS', 'mean_shift', 'MIN_BLOCK_PATHS',
           'noise_root', 'projection', 'RunningMoments', 'simulate', 'simulate_zoh',
           'SimulationResult',
           'Stopped', 'whitened_drift', 'zoh_drift']
