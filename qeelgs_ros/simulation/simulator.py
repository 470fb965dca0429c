"""
Monte Carlo simulation of the exact sampled-data chain, vectorized over paths in chunks.

The simulated chain is

    X_{k+1} = A_d X_k + d_k + xi_k,    xi_k ~ N(0, Sigma_d),    X_0 ~ N(x0, P0),

for ``k = 0 .. N-1`` with the deterministic increments d_k of :mod:`.drifts`.
Whole paths are never stored: each chunk of paths is propagated to ``X_N``,
where the requested statistics (:mod:`.events`) are evaluated and reduced to
running means (:mod:`.estimates`).

Girsanov for the chain: the per-step log-likelihood ratio of
``N(A_d x + d_k, Sigma_d)`` against ``N(A_d x, Sigma_d)`` at the observed
``X_{k+1}`` is ``d_k^T Sigma_d^-1 xi_k + 1/2 d_k^T Sigma_d^-1 d_k``; its mean
over paths is the chain's KL divergence (:func:`.drifts.chain_kl`).

Reproducibility: the paths are cut into fixed blocks of :func:`block_paths`
paths, each with its own ``PCG64`` stream from ``SeedSequence(seed)`` with the
block index appended to the spawn key, and block statistics are merged in
block order.  A seed therefore gives the same numbers bit for bit whatever
the chunk size (the number of blocks propagated together to bound memory).
"""

from dataclasses import dataclass, field
import math
from typing import Callable, Dict, List, Optional

import numpy as np

from .drifts import chain_kl, initial_factor, noise_root, whitened_drift, zoh_drift
from .estimates import BlockMoments, Estimate, Histogram, RunningMoments

__all__ = ['BLOCK_ELEMENTS', 'block_paths', 'bytes_per_path', 'CHUNK_BYTES', 'chunk_paths',
           'LOG_LIKELIHOOD_RATIO', 'MAX_BLOCK_PATHS', 'MIN_BLOCK_PATHS', 'simulate',
           'simulate_pieces', 'simulate_zoh', 'SimulationResult', 'Stopped']

#: Target of ``block_paths * n``: a block of paths is about 2 MB of doubles per buffer.
BLOCK_ELEMENTS = 1 << 18
#: Largest and smallest number of paths in one random-number block.
MAX_BLOCK_PATHS = 1 << 14
MIN_BLOCK_PATHS = 1 << 8
#: Default memory budget of one chunk [bytes]; the working set stays near it.
CHUNK_BYTES = 16 << 20
#: Name of the log-likelihood-ratio statistic in a :class:`SimulationResult`.
LOG_LIKELIHOOD_RATIO = 'log_likelihood_ratio'


def block_paths(state_dim):
    """
    Paths per random-number block for state dimension n (a function of n only).

    Returns
    -------
    int
        A power of two in [:data:`MIN_BLOCK_PATHS`, :data:`MAX_BLOCK_PATHS`],
        about ``BLOCK_ELEMENTS / n``.

    """
    size = 1 << max(0, int(math.floor(math.log2(BLOCK_ELEMENTS / max(1, state_dim)))))
    return int(min(MAX_BLOCK_PATHS, max(MIN_BLOCK_PATHS, size)))


def bytes_per_path(state_dim, statistics=1):
    """
    Working memory of one simulated path [bytes].

    Two ``(2n)``-vectors of state and noise (the step is computed from one into
    the other), the terminal state, and one double per statistic and for the
    log-likelihood ratio.
    """
    return 8 * (5 * state_dim + statistics + 2)


def chunk_paths(state_dim, statistics=1, budget=CHUNK_BYTES):
    """
    Paths propagated together so that one chunk needs about ``budget`` bytes.

    Returns
    -------
    int
        A positive multiple of :func:`block_paths` (at least one block).

    """
    block = block_paths(state_dim)
    blocks = max(1, int(budget // (block * bytes_per_path(state_dim, statistics))))
    return blocks * block


@dataclass(frozen=True)
class SimulationResult:
    """
    What a simulation measured.

    Attributes
    ----------
    paths : int
        Paths simulated (fewer than requested when stopped).
    requested : int
        Paths requested.
    steps : int
        Steps per path N.
    estimates : dict of str to Estimate
        One per statistic, and :data:`LOG_LIKELIHOOD_RATIO` when requested.
    histograms : dict of str to Histogram
    chain_kl : float
        ``1/2 sum_k d_k^T Sigma_d^-1 d_k``: the exact mean of the log-likelihood ratio.
    complete : bool
        False for the partial result carried by :class:`Stopped`.

    """

    paths: int
    requested: int
    steps: int
    estimates: Dict[str, Estimate]
    histograms: Dict[str, Histogram] = field(default_factory=dict)
    chain_kl: float = 0.0
    complete: bool = True

    def __getitem__(self, name):
        """Return the :class:`Estimate` of one statistic."""
        return self.estimates[name]


class Stopped(Exception):
    """
    A simulation was stopped by ``should_stop()`` between two chunks.

    Attributes
    ----------
    partial : SimulationResult or None
        What was measured before the stop (``complete`` is False).

    """

    def __init__(self, partial=None, message='stopped on request'):
        super().__init__(message)
        self.partial = partial


def _block_generator(root, index):
    sequence = np.random.SeedSequence(root.entropy, spawn_key=tuple(root.spawn_key) + (index,),
                                      pool_size=root.pool_size)
    return np.random.Generator(np.random.PCG64(sequence))


class _Stepper:
    """Everything one chunk needs: the stacked step matrices and the per-step increments."""

    def __init__(self, pieces, drift, x0, P0, log_likelihood):
        self.n = pieces[0][0].shape[0]
        self.steps = drift.shape[0]
        roots = [noise_root(noise_cov) for _, noise_cov, _ in pieces]
        # One product [A_d  L] [X; z] per step gives A_d X + xi.
        self.matrices = [np.hstack([transition, lower])
                         for (transition, _, _), lower in zip(pieces, roots)]
        self.piece = np.repeat(np.arange(len(pieces)), [count for _, _, count in pieces])
        self.drift = drift
        self.x0 = x0
        self.initial = initial_factor(P0, self.n)
        self.white = None
        if log_likelihood:
            bounds = np.cumsum([0] + [count for _, _, count in pieces])
            self.white = np.vstack([
                whitened_drift(noise_cov, drift[start:stop])
                for (_, noise_cov, _), start, stop in zip(pieces, bounds[:-1], bounds[1:])])


@dataclass(frozen=True)
class _ChunkSlice:
    """Blocks ``first .. first + blocks - 1``, each of ``size`` paths."""

    first: int
    blocks: int
    size: int


@dataclass(frozen=True)
class _ChunkReduction:
    """Per block: the moments of every statistic; over the chunk: the histogram counts."""

    blocks: List[Dict[str, BlockMoments]]
    histograms: Dict[str, Histogram]


def _simulate_chunk(stepper, root, chunk, statistics, histograms):
    """Propagate the blocks of one :class:`_ChunkSlice`; return a :class:`_ChunkReduction`."""
    n, blocks, size = stepper.n, chunk.blocks, chunk.size
    generators = [_block_generator(root, chunk.first + b) for b in range(blocks)]
    state = np.empty((blocks, 2 * n, size))
    spare = np.empty_like(state)
    state[:, :n, :] = stepper.x0[:, None]
    if stepper.initial is not None:
        noise = np.empty((n, size))
        for b, generator in enumerate(generators):
            generator.standard_normal(out=noise)
            state[b, :n, :] += stepper.initial @ noise
    llr = np.zeros((blocks, size)) if stepper.white is not None else None
    for k in range(stepper.steps):
        for b, generator in enumerate(generators):
            generator.standard_normal(out=state[b, n:, :])
        if llr is not None:
            llr += np.matmul(stepper.white[k], state[:, n:, :])
        np.matmul(stepper.matrices[stepper.piece[k]], state, out=spare[:, :n, :])
        spare[:, :n, :] += stepper.drift[k][:, None]
        state, spare = spare, state
    terminal = np.ascontiguousarray(state[:, :n, :].transpose(0, 2, 1)).reshape(blocks * size, n)
    values = {name: np.asarray(function(terminal)).reshape(blocks, size)
              for name, function in statistics.items()}
    if llr is not None:
        values[LOG_LIKELIHOOD_RATIO] = llr
    # Per block, so that the merged numbers do not depend on the chunk size.
    reductions = [{name: BlockMoments.of(value[b]) for name, value in values.items()}
                  for b in range(blocks)]
    counts = {name: Histogram.of(request.statistic(terminal), request.edges)
              for name, request in histograms.items()}
    return _ChunkReduction(reductions, counts)


def _plan_chunks(paths, block, per_chunk):
    """Chunks of whole blocks, then the partial block alone (its size is part of its stream)."""
    full_blocks, remainder = divmod(paths, block)
    plan = [_ChunkSlice(first, min(per_chunk, full_blocks - first), block)
            for first in range(0, full_blocks, per_chunk)]
    if remainder:
        plan.append(_ChunkSlice(full_blocks, 1, remainder))
    return plan


def simulate(transition, noise_cov, drift, paths, seed=0, statistics=None, histograms=None,
             x0=None, P0=None, log_likelihood=False, chunk=None,
             progress: Optional[Callable[[float, float, float], None]] = None,
             should_stop: Optional[Callable[[], bool]] = None):
    """
    Simulate ``paths`` paths of the chain and estimate the mean of each statistic.

    ``X_{k+1} = A_d X_k + d_k + L z_k`` with ``z_k ~ N(0, I)`` and ``L L^T = Sigma_d``;
    ``X_0 = x0 + F z`` with ``F F^T = P0``.

    Parameters
    ----------
    transition : ndarray, shape (n, n)
        ``A_d``.
    noise_cov : ndarray, shape (n, n)
        ``Sigma_d``, SPD.
    drift : ndarray, shape (N, n)
        Deterministic per-step increments ``d_k`` (N >= 0 steps).
    paths : int
        Number of paths (>= 1).
    seed : int or numpy.random.SeedSequence
        Root of the per-block streams; equal seeds give equal results.
    statistics : mapping of str to callable, optional
        ``f(terminal)`` with terminal states of shape (P, n), returning shape (P,):
        booleans (estimated as a proportion with the binomial SE) or numbers.
    histograms : mapping of str to HistogramRequest, optional
        A scalar statistic as above and fixed bin edges.
    x0 : array_like, shape (n,), optional
        Initial mean (zeros by default).
    P0 : array_like, shape (n, n), optional
        Initial covariance (PSD); deterministic ``X_0 = x0`` when None.
    log_likelihood : bool
        Also estimate the mean of the Girsanov log-likelihood ratio
        ``sum_k [d_k^T Sigma_d^-1 xi_k + 1/2 d_k^T Sigma_d^-1 d_k]``, whose exact
        mean is :func:`.drifts.chain_kl`.
    chunk : int, optional
        Paths per chunk (rounded up to whole blocks); :func:`chunk_paths` by default.
        Affects memory and speed only, never the numbers.
    progress : callable, optional
        ``progress(fraction_done, running_estimate, running_se)`` after each chunk,
        for the first statistic (or the log-likelihood ratio when there is none).
    should_stop : callable, optional
        Checked before each chunk; when it returns True, :class:`Stopped` is raised
        carrying the partial result.

    Returns
    -------
    SimulationResult

    """
    transition = np.atleast_2d(np.asarray(transition, dtype=float))
    n = transition.shape[0]
    noise_cov = np.asarray(noise_cov, dtype=float).reshape(n, n)
    drift = np.asarray(drift, dtype=float).reshape(-1, n)
    return simulate_pieces([(transition, noise_cov, drift.shape[0])], drift, paths, seed=seed,
                           statistics=statistics, histograms=histograms, x0=x0, P0=P0,
                           log_likelihood=log_likelihood, chunk=chunk, progress=progress,
                           should_stop=should_stop)


def simulate_pieces(pieces, drift, paths, seed=0, statistics=None, histograms=None, x0=None,
                    P0=None, log_likelihood=False, chunk=None,
                    progress: Optional[Callable[[float, float, float], None]] = None,
                    should_stop: Optional[Callable[[], bool]] = None):
    """
    Simulate a time-varying chain: ``count`` steps of each ``(A_d, Sigma_d)`` piece in turn.

    ``X_{k+1} = A_{d,k} X_k + d_k + L_k z_k`` with the piece of step k; the rest
    as :func:`simulate` (which is this function with one piece), the chain KL
    summed over the pieces with each one's ``Sigma_d``.

    Parameters
    ----------
    pieces : sequence of (ndarray (n, n), ndarray (n, n), int)
        ``(A_d, Sigma_d, count)`` in time order; the counts add up to N.
    drift : ndarray, shape (N, n)
        Deterministic per-step increments ``d_k``.
    paths, seed, statistics, histograms, x0, P0, log_likelihood, chunk, progress, should_stop
        As for :func:`simulate`.

    Returns
    -------
    SimulationResult

    """
    pieces = [(np.atleast_2d(np.asarray(transition, dtype=float)),
               np.asarray(noise_cov, dtype=float), int(count))
              for transition, noise_cov, count in pieces]
    n = pieces[0][0].shape[0]
    pieces = [(transition, noise_cov.reshape(n, n), count)
              for transition, noise_cov, count in pieces]
    drift = np.asarray(drift, dtype=float).reshape(-1, n)
    if sum(count for _, _, count in pieces) != drift.shape[0]:
        raise ValueError('the piece counts must add up to the number of drift rows')
    paths = int(paths)
    if paths < 1:
        raise ValueError('paths must be >= 1')
    statistics = dict(statistics or {})
    histograms = dict(histograms or {})
    x0 = np.zeros(n) if x0 is None else np.asarray(x0, dtype=float).reshape(n)
    root = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
    stepper = _Stepper(pieces, drift, x0, P0, log_likelihood)
    kl = _pieces_kl(pieces, drift) if drift.size else 0.0

    block = block_paths(n)
    per_chunk = max(1, -(-int(chunk or chunk_paths(n, len(statistics) + 1)) // block))
    names = list(statistics) + ([LOG_LIKELIHOOD_RATIO] if log_likelihood else [])
    moments = {name: RunningMoments() for name in names}
    counts = {name: Histogram.empty(request.edges) for name, request in histograms.items()}
    done = 0

    def result(complete):
        estimates = {name: moment.estimate() for name, moment in moments.items()}
        if log_likelihood:
            # The chain KL is added here: the stepper accumulates only the martingale part.
            llr = estimates[LOG_LIKELIHOOD_RATIO]
            estimates[LOG_LIKELIHOOD_RATIO] = Estimate(llr.value + kl, llr.se, llr.paths)
        return SimulationResult(paths=done, requested=paths, steps=drift.shape[0],
                                estimates=estimates, histograms=dict(counts), chain_kl=kl,
                                complete=complete)

    for chunk_slice in _plan_chunks(paths, block, per_chunk):
        if should_stop is not None and should_stop():
            raise Stopped(result(False))
        reduction = _simulate_chunk(stepper, root, chunk_slice, statistics, histograms)
        for block_moments in reduction.blocks:
            for name, moment in block_moments.items():
                moments[name].merge(moment)
            done += chunk_slice.size
        for name, histogram in reduction.histograms.items():
            counts[name] = counts[name] + histogram
        if progress is not None and names:
            running = result(False).estimates[names[0]]
            progress(done / paths, running.value, running.se)
    return result(True)


def _pieces_kl(pieces, drift):
    """Return the chain KL ``1/2 sum_k d_k^T Sigma_{d,k}^-1 d_k`` over the pieces."""
    if len(pieces) == 1:
        return chain_kl(pieces[0][1], drift)
    parts, start = [], 0
    for _, noise_cov, count in pieces:
        parts.append(chain_kl(noise_cov, drift[start:start + count]) if count else 0.0)
        start += count
    return math.fsum(parts)


def simulate_zoh(chain, inputs, paths, seed=0, statistics=None, **options):
    """
    Simulate a zero-order-hold sequence on a :class:`Discretization`; see :func:`simulate`.

    Parameters
    ----------
    chain : Discretization
        ``A_d``, ``B_d``, ``Sigma_d`` of the sample time.
    inputs : ndarray, shape (N, m)
        ``U_k``, row k held on ``[k dt, (k + 1) dt)``.
    paths : int
        Number of paths.
    seed : int or numpy.random.SeedSequence
        Root of the per-block streams.
    statistics : mapping of str to callable, optional
        As for :func:`simulate`.
    **options
        Passed to :func:`simulate`.

    """
    return simulate(chain.A_d, chain.Sigma_d, zoh_drift(chain.B_d, inputs), paths, seed=seed,
                    statistics=statistics, **options)
