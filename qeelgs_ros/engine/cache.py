"""
The Gramians of one plant, computed once per horizon and per sample time.

:class:`GramianCache` holds, for one (A, B, Sigma, R), the continuous
quantities of each horizon T (:class:`HorizonGramians`) and the sampled-data
quantities of each (T, dt) (:class:`SampledGramians`); the solver's queries
read them and never compute a Gramian themselves.
"""

from collections import OrderedDict
from dataclasses import dataclass, field
from functools import cached_property
import math
import threading
from typing import Callable, Optional

import numpy as np
import scipy.linalg
import scipy.linalg.lapack

from .control import effort_factor, EffortFactor, noise_factor
from .discretize import Discretization, discretize_zoh
from .errors import ModelError, NumericalLimitError
from .gramians import discrete_gramian_factors, doublings, Factor, gramian_factors
from .model import steps_for
from .threads import blas_threads_for

__all__ = ['GramianCache', 'HorizonGramians', 'MAX_NORM_HORIZON', 'PERTURBATION_RUNS',
           'SampledGramians']

#: Largest ``||A||_1 * T`` accepted (about 40 doublings; beyond, the horizon is meaningless).
MAX_NORM_HORIZON = 1e12
#: Runs of the perturbation experiments of :attr:`HorizonGramians.perturbed` and
#: :attr:`HorizonGramians.input_perturbed`.
PERTURBATION_RUNS = 3
_EPS = float(np.finfo(float).eps)


def _row_norms(matrix):
    return np.linalg.norm(matrix, axis=1) if matrix.size else np.zeros(matrix.shape[0])


def _dense(name, doc):
    """Return a cached property: the matrix of the factor attribute ``name``."""
    def matrix(self):
        return getattr(self, name).matrix
    matrix.__doc__ = doc
    return cached_property(matrix)


def _condition_squared(lower):
    """Return the square of LAPACK's 1-norm condition estimate of a triangular factor."""
    if not lower.size:
        return 1.0
    trcon = getattr(scipy.linalg.lapack, 'dtrcon', None)
    if trcon is not None:
        reciprocal, info = trcon(lower, norm='1', uplo='L')
    else:
        # scipy < 1.12 (Jazzy's 1.11) has no dtrcon: the exact 1-norm condition, O(n^3),
        # which is at least LAPACK's estimate.
        try:
            inverse = scipy.linalg.solve_triangular(lower, np.eye(lower.shape[0]), lower=True)
        except (np.linalg.LinAlgError, ValueError):
            return math.inf
        with np.errstate(over='ignore', invalid='ignore'):
            reciprocal = 1.0 / (np.linalg.norm(lower, 1) * np.linalg.norm(inverse, 1))
        info = 0
    if info != 0 or not reciprocal > 0.0:
        return math.inf
    return 1.0 / (reciprocal * reciprocal)


def _displaced(factor, generator):
    """Return ``factor`` with each row moved in a random direction by its error bound."""
    root = factor.root
    if not root.size:
        return factor
    noise = generator.standard_normal(root.shape) / math.sqrt(root.shape[1])
    return Factor(root + factor.row_error[:, None] * noise, factor.row_error)


@dataclass(frozen=True)
class HorizonGramians:
    """
    Continuous quantities on ``[0, T]``: ``e^{A T}`` and the factors of ``V_T`` and ``W_c``.

    ``V`` and ``W`` are formed from the factors on first use; the queries read
    the factors.  ``sigma_condition`` estimates the 2-norm condition number of
    Sigma (the square of its Cholesky factor's 1-norm condition estimate).
    """

    horizon: float
    transition: np.ndarray
    V_factor: Factor
    W_factor: Factor
    doublings: int
    W_factor_input: Optional[Factor] = None
    experiment: Callable[[], list] = field(default=list, repr=False, compare=False)
    input_experiment: Callable[[], list] = field(default=list, repr=False, compare=False)
    sigma_condition: float = 1.0

    @cached_property
    def perturbed(self):
        """``(V, W)`` factors recomputed with ``e^{A tau}`` perturbed at rounding level."""
        return self.experiment()

    @cached_property
    def input_perturbed(self):
        """
        ``(V, W)`` factors recomputed from B and Sigma moved by their backward errors.

        Empty with an effort weight R and when B has rank 0 or n.
        """
        return self.input_experiment()

    V = _dense('V_factor', '``V_T``, shape (n, n).')
    W = _dense('W_factor', '``W_c``, shape (n, n).')


@dataclass(frozen=True)
class SampledGramians:
    """
    Sampled-data quantities for (T, dt): the chain, both metrics' Gramian factors and gains.

    ``W_zoh`` belongs to the continuous energy of ZOH inputs (``Q = B_d M^+ B_d^T / dt``),
    ``W_discrete`` to the chain's KL (``Q = B_d M_d^+ B_d^T``); ``V_N`` equals ``V_T``.
    """

    steps: int
    chain: Discretization
    chain_effort: EffortFactor
    gain_zoh: np.ndarray
    V_N_factor: Factor
    W_zoh_factor: Factor
    W_discrete_factor: Factor
    doublings: int

    V_N = _dense('V_N_factor', '``V_N``, shape (n, n).')
    W_zoh = _dense('W_zoh_factor', '``W_zoh``, shape (n, n).')
    W_discrete = _dense('W_discrete_factor', '``W_discrete``, shape (n, n).')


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
        self.sigma_root = noise_factor(model.Sigma)
        self.effort = effort_factor(model.B, model.Sigma, model.R, sigma_root=self.sigma_root)
        self.sigma_condition = _condition_squared(self.sigma_root.root)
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
            transition, (V, W) = gramian_factors(self.A, [self.sigma_root, self.effort.root],
                                                 horizon)
        if not np.isfinite(transition).all():
            raise NumericalLimitError('horizon', f'e^(A T) overflows for T = {horizon!r}; '
                                      'shorten the horizon')
        with np.errstate(over='ignore', invalid='ignore'):
            squares = [float(np.linalg.norm(gram.root)) ** 2 for gram in (V, W)]
        if not all(math.isfinite(square) for square in squares):
            if float(np.abs(transition).max()) > 1e10:
                raise NumericalLimitError(
                    'horizon', f'the Gramians on [0, {horizon!r}] overflow (growing modes '
                    'of A); shorten the horizon')
            raise NumericalLimitError('system.Sigma', f'the Gramians on [0, {horizon!r}] '
                                      'overflow (Sigma or B M^+ B^T is too large)')
        grams = HorizonGramians(horizon=horizon, transition=transition, V_factor=V,
                                W_factor=W, doublings=doublings(self.A, horizon),
                                W_factor_input=self.effort.root,
                                experiment=lambda: self._experiment(horizon),
                                input_experiment=lambda: self._input_experiment(horizon),
                                sigma_condition=self.sigma_condition)
        if not np.abs(V.root).max() >= math.sqrt(np.finfo(float).tiny):
            raise NumericalLimitError('horizon', f'{horizon!r} is too short: the terminal '
                                      'covariance V_T underflows')
        return grams

    def _experiment(self, horizon):
        """Return the Gramian factors of :data:`PERTURBATION_RUNS` perturbed runs (seeded)."""
        generator = np.random.default_rng(PERTURBATION_RUNS)
        runs = []
        with blas_threads_for(self.A.shape[0]), np.errstate(all='ignore'):
            for _ in range(PERTURBATION_RUNS):
                # The weights' factors move by their own error bounds, every step by eps.
                weights = [_displaced(factor, generator)
                           for factor in (self.sigma_root, self.effort.root)]
                _, pair = gramian_factors(self.A, weights, horizon, perturbation=generator)
                runs.append(pair)
        return runs

    def _input_experiment(self, horizon):
        """
        Return the Gramian factors of :data:`PERTURBATION_RUNS` runs from moved inputs (seeded).

        Each run moves B by a random matrix of 2-norm ``eps ||B||_2`` (the backward error
        of the SVD that decides range(B)) and Sigma by a random symmetric matrix bounded by
        ``eps |L| |L|^T`` (the backward error of its Cholesky factorization), then recomputes
        the effort factor and both Gramians (every step moved by eps as in
        :meth:`_experiment`).  The rounding of a nearly dependent B is one such
        perturbation: how far it moves this direction's forms is what the runs measure,
        where the effort factor's row bounds hold for the worst direction.
        """
        if self.plant.R is not None or self.effort.rank in (0, self.A.shape[0]):
            # With R the runs would not find R's own error; with rank n, B M^+ B^T = Sigma.
            return []
        generator = np.random.default_rng(PERTURBATION_RUNS + 1)
        scale = _EPS * float(np.linalg.norm(self.B, 2))
        lower = np.abs(self.sigma_root.root)
        bound = 0.5 * _EPS * (lower @ lower.T)
        runs = []
        with blas_threads_for(self.A.shape[0]), np.errstate(all='ignore'):
            for _ in range(PERTURBATION_RUNS):
                noise = generator.standard_normal(self.B.shape)
                moved = self.B + scale * noise / float(np.linalg.norm(noise, 2))
                half = generator.standard_normal(self.Sigma.shape)
                try:
                    sigma = noise_factor(self.Sigma + bound * (half + half.T))
                    effort = effort_factor(moved, None, sigma_root=sigma)
                except (ModelError, NumericalLimitError):
                    return []
                if effort.rank != self.effort.rank:
                    return []
                _, pair = gramian_factors(self.A, [sigma, effort.root], horizon,
                                          perturbation=generator)
                runs.append(pair)
        return runs

    def _build_sampled(self, horizon, sample_time):
        steps = steps_for(horizon, sample_time)
        self._check_span(horizon)
        with np.errstate(over='ignore', invalid='ignore', under='ignore', divide='ignore'):
            # N dt equals T to 1e-9 only: the chain uses dt = T / N, so that V_N is V_T.
            return self._sampled_gramians(horizon / steps, steps)

    def _sampled_gramians(self, sample_time, steps):
        chain = discretize_zoh(self.A, self.B, self.Sigma, sample_time, self.sigma_root)
        parts = (chain.A_d, chain.B_d, chain.Sigma_d_factor.root)
        if not all(np.isfinite(x).all() for x in parts):
            raise NumericalLimitError('sample_time', 'the ZOH discretization overflows')
        try:
            chain_effort = effort_factor(chain.B_d, None, field='sample_time (Sigma_d)',
                                         sigma_root=chain.Sigma_d_factor,
                                         input_error=chain.B_d_error)
        except NumericalLimitError as error:
            raise NumericalLimitError('sample_time', error.reason) from None
        # B_d M^+ B_d^T = Gamma (B M^+ B^T) Gamma^T: the factor is Gamma times the continuous
        # one, with no 1 / sigma(B) amplification for nearly dependent inputs.
        gamma = chain.input_map
        mapped = gamma @ self.effort.input_root
        gain_zoh = self.effort.pinv_root @ mapped.T / sample_time
        root = self.effort.root
        zoh_root = gamma @ root.root / math.sqrt(sample_time)
        absolute = np.abs(gamma)
        zoh_error = (absolute @ root.row_error + chain.input_map_error * float(
            np.linalg.norm(root.root)) + _EPS * (absolute @ _row_norms(root.root))) / math.sqrt(
                sample_time)
        _, (V_N, W_zoh, W_discrete) = discrete_gramian_factors(
            chain.A_d, [chain.Sigma_d_factor, Factor(zoh_root, zoh_error), chain_effort.root],
            steps)
        if not all(np.isfinite(x.root).all() for x in (V_N, W_zoh, W_discrete)):
            raise NumericalLimitError('sample_time', 'the sampled Gramians overflow')
        return SampledGramians(steps=steps, chain=chain, chain_effort=chain_effort,
                               gain_zoh=gain_zoh, V_N_factor=V_N, W_zoh_factor=W_zoh,
                               W_discrete_factor=W_discrete,
                               doublings=doublings(self.A, sample_time) + 2 * steps.bit_length())
