"""
The Gramians of one plant, computed once per horizon and per sample time.

:class:`GramianCache` holds, for one (A, B, Sigma, R), the continuous
quantities of each horizon T (:class:`HorizonGramians`) and the sampled-data
quantities of each (T, dt) (:class:`SampledGramians`); the solver's queries
read them and never compute a Gramian themselves.
"""

from collections import OrderedDict
from dataclasses import dataclass
import threading

import numpy as np

from .control import effort_factor, EffortFactor
from .discretize import Discretization, discretize_zoh
from .errors import ModelError
from .gramians import discrete_gramians, doublings, gramians
from .model import steps_for
from .threads import blas_threads_for

__all__ = ['GramianCache', 'HorizonGramians', 'MAX_NORM_HORIZON', 'SampledGramians']

#: Largest ``||A||_1 * T`` accepted (about 40 doublings; beyond, the horizon is meaningless).
MAX_NORM_HORIZON = 1e12


@dataclass(frozen=True)
class HorizonGramians:
    """Continuous quantities on ``[0, T]``: ``e^{A T}``, ``V_T``, ``W_c``, ``lambda_max(W_c)``."""

    horizon: float
    transition: np.ndarray
    V: np.ndarray
    W: np.ndarray
    V_max: float
    W_max: float
    doublings: int


@dataclass(frozen=True)
class SampledGramians:
    """
    Sampled-data quantities for (T, dt): the chain, both metrics' Gramians and gains.

    ``W_zoh`` belongs to the continuous energy of ZOH inputs (``Q = B_d M^+ B_d^T / dt``),
    ``W_discrete`` to the chain's KL (``Q = B_d M_d^+ B_d^T``); ``V_N`` equals ``V_T``.
    """

    steps: int
    chain: Discretization
    chain_effort: EffortFactor
    gain_zoh: np.ndarray
    V_N: np.ndarray
    W_zoh: np.ndarray
    W_discrete: np.ndarray
    W_zoh_max: float
    W_discrete_max: float
    doublings: int


def _largest_eigenvalue(matrix):
    return float(np.linalg.eigvalsh(matrix)[-1]) if matrix.size else 0.0


class GramianCache:
    """
    Gramians of one plant (A, B, Sigma, R), computed once per horizon and sample time.

    Thread-safe; keeps the ``size`` most recently used entries of each kind.
    """

    def __init__(self, model, size=32):
        self.plant = model
        self.A = model.A
        self.B = model.B
        self.Sigma = model.Sigma
        self.effort = effort_factor(model.B, model.Sigma, model.R)
        self._size = size
        self._lock = threading.Lock()
        self._horizons = OrderedDict()
        self._sampled = OrderedDict()

    def _lookup(self, table, key, build):
        with self._lock:
            entry = table.get(key)
            if entry is None:
                with blas_threads_for(self.A.shape[0]):
                    entry = build()
                table[key] = entry
                if len(table) > self._size:
                    table.popitem(last=False)
            else:
                table.move_to_end(key)
            return entry

    def horizon(self, horizon):
        """:class:`HorizonGramians` for T (computed on first use)."""
        return self._lookup(self._horizons, horizon, lambda: self._build_horizon(horizon))

    def sampled(self, horizon, sample_time):
        """:class:`SampledGramians` for (T, dt) (computed on first use)."""
        return self._lookup(self._sampled, (horizon, sample_time),
                            lambda: self._build_sampled(horizon, sample_time))

    def _check_span(self, span):
        norm = float(np.abs(self.A).sum(axis=0).max())
        with np.errstate(over='ignore'):
            product = norm * span
        if not product <= MAX_NORM_HORIZON:
            # The configured horizon is fixed by the plant's file; a requested one by the caller.
            field = 'system.A' if span == self.plant.horizon else 'horizon'
            raise ModelError(field, f'||A||_1 * T = {product:.3g} exceeds {MAX_NORM_HORIZON:g} '
                             f'(T = {span!r}); rescale time or shorten the horizon')

    def _build_horizon(self, horizon):
        self._check_span(horizon)
        with np.errstate(over='ignore', invalid='ignore', under='ignore'):
            transition, (V, W) = gramians(self.A, [self.Sigma, self.effort.gram_weight], horizon)
        if not np.isfinite(transition).all():
            raise ModelError('horizon', f'e^(A T) exceeds the floating-point range for '
                             f'T = {horizon!r}; shorten the horizon')
        if not (np.isfinite(V).all() and np.isfinite(W).all()):
            if float(np.abs(transition).max()) > 1e10:
                raise ModelError('horizon', f'the Gramians on [0, {horizon!r}] exceed the '
                                 'floating-point range (growing modes of A); shorten the horizon')
            raise ModelError('system.Sigma', f'the Gramians on [0, {horizon!r}] exceed the '
                             'floating-point range (Sigma or B M^+ B^T is too large)')
        V_max = _largest_eigenvalue(V)
        if not V_max >= np.finfo(float).tiny:
            raise ModelError('horizon', f'{horizon!r} is too short: the terminal covariance '
                             'V_T underflows')
        return HorizonGramians(horizon=horizon, transition=transition, V=V, W=W,
                               V_max=V_max, W_max=_largest_eigenvalue(W),
                               doublings=doublings(self.A, horizon))

    def _build_sampled(self, horizon, sample_time):
        steps = steps_for(horizon, sample_time)
        self._check_span(horizon)
        with np.errstate(over='ignore', invalid='ignore', under='ignore'):
            # N dt equals T to 1e-9 only: the chain uses dt = T / N, so that V_N is V_T.
            return self._sampled_gramians(horizon / steps, steps)

    def _sampled_gramians(self, sample_time, steps):
        chain = discretize_zoh(self.A, self.B, self.Sigma, sample_time)
        if not all(np.isfinite(x).all() for x in (chain.A_d, chain.B_d, chain.Sigma_d)):
            raise ModelError('sample_time', 'the ZOH discretization exceeds the floating-point '
                             'range')
        chain_effort = effort_factor(chain.B_d, chain.Sigma_d, field='sample_time (Sigma_d)')
        gain_zoh = self.effort.pinv @ chain.B_d.T / sample_time
        q_zoh = chain.B_d @ gain_zoh
        _, (V_N, W_zoh, W_discrete) = discrete_gramians(
            chain.A_d, [chain.Sigma_d, 0.5 * (q_zoh + q_zoh.T), chain_effort.gram_weight], steps)
        if not all(np.isfinite(x).all() for x in (V_N, W_zoh, W_discrete)):
            raise ModelError('sample_time', 'the sampled Gramians overflow')
        return SampledGramians(steps=steps, chain=chain, chain_effort=chain_effort,
                               gain_zoh=gain_zoh,
                               V_N=V_N, W_zoh=W_zoh, W_discrete=W_discrete,
                               W_zoh_max=_largest_eigenvalue(W_zoh),
                               W_discrete_max=_largest_eigenvalue(W_discrete),
                               doublings=doublings(self.A, sample_time) + 2 * steps.bit_length())
