"""
Monte Carlo simulation of the exact sampled-data chain, vectorized over paths in chunks.

The simulated chain is

    X_{k+1} = A_d X_k + d_k + xi_k,    xi_k ~ N(0, Sigma_d),    X_0 ~ N(x0, P0),

for ``k = 0 .. N-1``, where the deterministic per-step increment is
``d_k = B_d U_k`` for a zero-order-hold input (:func:`zoh_drift`) or the exact
response of one step to a continuous input (:func:`continuous_drift`).  Whole
paths are never stored: each chunk of paths is propagated to ``X_N``, where
the requested statistics are evaluated and reduced to running means.

Girsanov for the chain: the per-step log-likelihood ratio of
``N(A_d x + d_k, Sigma_d)`` against ``N(A_d x, Sigma_d)`` at the observed
``X_{k+1}`` is ``d_k^T Sigma_d^-1 xi_k + 1/2 d_k^T Sigma_d^-1 d_k``; its mean
over paths is the chain's KL divergence ``1/2 sum_k d_k^T Sigma_d^-1 d_k``
(:func:`chain_kl`).

Reproducibility: the paths are cut into fixed blocks of :func:`block_paths`
paths, each with its own ``PCG64`` stream from ``SeedSequence(seed)`` with the
block index appended to the spawn key, and block statistics are merged in
block order.  A seed therefore gives the same numbers bit for bit whatever
the chunk size (the number of blocks propagated together to bound memory).
"""

from dataclasses import dataclass, field
import math
from typing import Callable, Dict, Optional

import numpy as np
import scipy.linalg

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


def binomial_se(successes, trials):
    """Return the standard error ``sqrt(p (1 - p) / N)`` of ``p = successes / N``."""
    if trials < 1:
        raise ValueError('trials must be >= 1')
    p = successes / trials
    return math.sqrt(max(p * (1.0 - p), 0.0) / trials)


@dataclass(frozen=True)
class Estimate:
    """
    A Monte Carlo estimate with its standard error.

    Attributes
    ----------
    value : float
        Sample mean (a proportion for an event indicator).
    se : float
        Standard error: ``sqrt(p (1 - p) / N)`` for a proportion, ``s / sqrt(N)``
        with the sample standard deviation s otherwise.
    paths : int
        Number of paths N.
    kind : str
        'proportion' or 'mean'.

    """

    value: float
    se: float
    paths: int
    kind: str = 'mean'

    def z(self, expected):
        """Return ``(value - expected) / se`` (infinite when se is 0 and they differ)."""
        delta = self.value - expected
        if self.se > 0:
            return delta / self.se
        return 0.0 if delta == 0 else math.copysign(math.inf, delta)


class _Moments:
    """Count, mean and centred sum of squares, merged block by block (Chan et al.)."""

    __slots__ = ('count', 'mean', 'm2', 'kind')

    def __init__(self, kind):
        self.count = 0
        self.mean = 0.0
        self.m2 = 0.0
        self.kind = kind

    def merge(self, count, mean, m2):
        total = self.count + count
        delta = mean - self.mean
        self.mean += delta * count / total
        self.m2 += m2 + delta * delta * self.count * count / total
        self.count = total

    def estimate(self):
        if self.count == 0:
            return Estimate(math.nan, math.nan, 0, self.kind)
        if self.kind == 'proportion':
            return Estimate(self.mean, binomial_se(self.mean * self.count, self.count), self.count,
                            self.kind)
        variance = self.m2 / (self.count - 1) if self.count > 1 else 0.0
        se = math.sqrt(max(variance, 0.0) / self.count)
        return Estimate(self.mean, se, self.count, self.kind)


@dataclass(frozen=True)
class Histogram:
    """
    Counts of a scalar statistic in fixed bins.

    Attributes
    ----------
    edges : ndarray, shape (bins + 1,)
    counts : ndarray of int, shape (bins,)
    below, above : int
        Paths left and right of the range.

    """

    edges: np.ndarray
    counts: np.ndarray
    below: int
    above: int

    @property
    def total(self):
        """All counted paths, in range or not."""
        return int(self.counts.sum()) + self.below + self.above

    def density(self):
        """Return counts / (total * bin width): integrates to the in-range fraction."""
        return self.counts / (max(self.total, 1) * np.diff(self.edges))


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


# -- statistics of the terminal state ------------------------------------------------------


def projection(w):
    """``X_T -> w^T X_T`` for terminal states of shape (P, n)."""
    w = np.asarray(w, dtype=float)
    return lambda terminal: terminal @ w


def halfspace(w, threshold):
    """Return the indicator of the halfspace event ``{w^T X_T >= threshold}``."""
    w = np.asarray(w, dtype=float)
    return lambda terminal: terminal @ w >= threshold


def interval(w, lower, upper, complement=False):
    """Return the indicator of ``{lower <= w^T X_T <= upper}`` (or of its complement)."""
    w = np.asarray(w, dtype=float)

    def indicator(terminal):
        value = terminal @ w
        inside = (value >= lower) & (value <= upper)
        return ~inside if complement else inside
    return indicator


def ellipsoid(center, factor, radius, complement=False):
    """
    Return the indicator of ``{|F^-1 (X_T - c)| <= r}`` (or of its complement).

    Parameters
    ----------
    center : array_like, shape (n,)
        c, in state units.
    factor : array_like, shape (n, n)
        Lower-triangular F; with ``F F^T = V_T`` the event is a ball in the
        whitened coordinates of the terminal law.
    radius : float
        r, in whitened units.
    complement : bool
        Indicate the outside of the ellipsoid instead.

    """
    center = np.asarray(center, dtype=float)
    factor = np.asarray(factor, dtype=float)

    def indicator(terminal):
        whitened = scipy.linalg.solve_triangular(factor, (terminal - center).T, lower=True)
        inside = np.einsum('ij,ij->j', whitened, whitened) <= radius * radius
        return ~inside if complement else inside
    return indicator


# -- deterministic parts ---------------------------------------------------------------------


def zoh_drift(B_d, inputs):
    """
    Return the per-step increments ``d_k = B_d U_k`` of a zero-order-hold sequence.

    Parameters
    ----------
    B_d : ndarray, shape (n, m)
        ZOH input matrix.
    inputs : ndarray, shape (N, m)
        ``U_k``, row k held on ``[k dt, (k + 1) dt)``.

    Returns
    -------
    ndarray, shape (N, n)

    """
    return np.asarray(inputs, dtype=float) @ np.asarray(B_d, dtype=float).T


def continuous_drift(input_at, A, B, transition, horizon, steps):
    """
    Per-step response ``d_k = int_0^h e^{A (h - s)} B u(t_k + s) ds`` to a continuous input.

    Simpson's rule on each step ``[t_k, t_k + h]``, ``h = T / N``:
    ``d_k ~ h/6 (e^{A h} B u(t_k) + 4 e^{A h/2} B u(t_k + h/2) + B u(t_k + h))``;
    the error is O(h^4) per unit time for a smooth u.

    Parameters
    ----------
    input_at : callable
        ``input_at(times)`` returns u at the times, shape (len(times), m).
    A : ndarray, shape (n, n)
        Drift matrix [1/s].
    B : ndarray, shape (n, m)
        Input matrix.
    transition : ndarray, shape (n, n)
        ``e^{A h}`` (the fine chain's ``A_d``).
    horizon : float
        T [s].
    steps : int
        N.

    Returns
    -------
    ndarray, shape (N, n)

    """
    h = horizon / steps
    times = np.linspace(0.0, horizon, 2 * steps + 1)
    forced = np.asarray(input_at(times), dtype=float) @ np.asarray(B, dtype=float).T
    half = scipy.linalg.expm(np.asarray(A, dtype=float) * (0.5 * h))
    return (h / 6.0) * (forced[0:-1:2] @ transition.T + 4.0 * (forced[1::2] @ half.T)
                        + forced[2::2])


def mean_shift(transition, drift):
    """
    Terminal mean displacement ``sum_k A_d^{N-1-k} d_k`` by the forward recursion.

    Returns
    -------
    ndarray, shape (n,)

    """
    mean = np.zeros(np.asarray(transition).shape[0])
    for increment in np.asarray(drift, dtype=float):
        mean = transition @ mean + increment
    return mean


def whitened_drift(noise_cov, drift):
    """
    Rows ``L^-1 d_k`` with ``Sigma_d = L L^T`` (lower Cholesky factor).

    Returns
    -------
    ndarray, shape (N, n)

    """
    lower = np.linalg.cholesky(np.asarray(noise_cov, dtype=float))
    return scipy.linalg.solve_triangular(lower, np.asarray(drift, dtype=float).T, lower=True).T


def chain_kl(noise_cov, drift):
    """
    KL divergence of the chain with increments d_k from the one without.

    ``D_KL = 1/2 sum_k d_k^T Sigma_d^-1 d_k`` (dimensionless).
    """
    white = whitened_drift(noise_cov, drift)
    return 0.5 * float(np.einsum('ki,ki->', white, white))


def initial_factor(P0, n):
    """Return F with ``F F^T = P0`` for a PSD P0 (eigenvalues clipped at 0), or None."""
    if P0 is None:
        return None
    values, vectors = np.linalg.eigh(np.asarray(P0, dtype=float).reshape(n, n))
    return vectors * np.sqrt(np.clip(values, 0.0, None))


# -- the simulation --------------------------------------------------------------------------


def _block_generator(root, index):
    sequence = np.random.SeedSequence(root.entropy, spawn_key=tuple(root.spawn_key) + (index,),
                                      pool_size=root.pool_size)
    return np.random.Generator(np.random.PCG64(sequence))


class _Stepper:
    """Everything one chunk needs: the stacked step matrix and the per-step increments."""

    def __init__(self, transition, noise_cov, drift, x0, P0, log_likelihood):
        self.n = transition.shape[0]
        self.steps = drift.shape[0]
        lower = np.linalg.cholesky(noise_cov)
        # One product [A_d  L] [X; z] per step gives A_d X + xi.
        self.step = np.hstack([transition, lower])
        self.drift = drift
        self.x0 = x0
        self.initial = initial_factor(P0, self.n)
        self.white = whitened_drift(noise_cov, drift) if log_likelihood else None


def _simulate_chunk(stepper, root, first_block, blocks, size, statistics, histograms):
    """Propagate ``blocks`` blocks of ``size`` paths; return the per-block reductions."""
    n = stepper.n
    generators = [_block_generator(root, first_block + b) for b in range(blocks)]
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
        np.matmul(stepper.step, state, out=spare[:, :n, :])
        spare[:, :n, :] += stepper.drift[k][:, None]
        state, spare = spare, state
    terminal = np.ascontiguousarray(state[:, :n, :].transpose(0, 2, 1)).reshape(blocks * size, n)
    values = {name: np.asarray(function(terminal)).reshape(blocks, size)
              for name, function in statistics.items()}
    if llr is not None:
        values[LOG_LIKELIHOOD_RATIO] = llr
    kinds = {name: 'proportion' if value.dtype == bool else 'mean'
             for name, value in values.items()}
    reductions = []
    for b in range(blocks):
        block = {}
        for name, value in values.items():
            # Per block, so that the merged numbers do not depend on the chunk size.
            row = value[b].astype(float)
            mean = float(row.sum()) / size
            block[name] = (kinds[name], size, mean, float(np.square(row - mean).sum()))
        reductions.append(block)
    counts = {}
    for name, (function, edges) in histograms.items():
        sample = np.asarray(function(terminal), dtype=float)
        inside, _ = np.histogram(sample, bins=edges)
        counts[name] = (inside, int(np.count_nonzero(sample < edges[0])),
                        int(np.count_nonzero(sample > edges[-1])))
    return reductions, counts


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
    histograms : mapping of str to (callable, ndarray), optional
        A scalar statistic as above and fixed bin edges.
    x0 : array_like, shape (n,), optional
        Initial mean (zeros by default).
    P0 : array_like, shape (n, n), optional
        Initial covariance (PSD); deterministic ``X_0 = x0`` when None.
    log_likelihood : bool
        Also estimate the mean of the Girsanov log-likelihood ratio
        ``sum_k [d_k^T Sigma_d^-1 xi_k + 1/2 d_k^T Sigma_d^-1 d_k]``, whose exact
        mean is :func:`chain_kl`.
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
    paths = int(paths)
    if paths < 1:
        raise ValueError('paths must be >= 1')
    statistics = dict(statistics or {})
    histograms = dict(histograms or {})
    x0 = np.zeros(n) if x0 is None else np.asarray(x0, dtype=float).reshape(n)
    root = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
    stepper = _Stepper(transition, noise_cov, drift, x0, P0, log_likelihood)
    kl = chain_kl(noise_cov, drift) if drift.size else 0.0

    block = block_paths(n)
    per_chunk = max(1, -(-int(chunk or chunk_paths(n, len(statistics) + 1)) // block))
    full_blocks, remainder = divmod(paths, block)
    # Chunks of whole blocks, then the partial block alone (its size is part of its stream).
    plan = [(first, min(per_chunk, full_blocks - first), block)
            for first in range(0, full_blocks, per_chunk)]
    if remainder:
        plan.append((full_blocks, 1, remainder))

    names = list(statistics) + ([LOG_LIKELIHOOD_RATIO] if log_likelihood else [])
    moments = {name: _Moments('mean') for name in names}
    counts = {name: [np.zeros(len(edges) - 1, dtype=np.int64), 0, 0]
              for name, (_, edges) in histograms.items()}
    done = 0

    def result(complete):
        estimates = {name: moment.estimate() for name, moment in moments.items()}
        if log_likelihood:
            # The chain KL is added here: the stepper accumulates only the martingale part.
            llr = estimates[LOG_LIKELIHOOD_RATIO]
            estimates[LOG_LIKELIHOOD_RATIO] = Estimate(llr.value + kl, llr.se, llr.paths)
        return SimulationResult(
            paths=done, requested=paths, steps=drift.shape[0], estimates=estimates,
            histograms={name: Histogram(np.asarray(histograms[name][1], dtype=float), c[0].copy(),
                                        c[1], c[2]) for name, c in counts.items()},
            chain_kl=kl, complete=complete)

    for first, blocks, size in plan:
        if should_stop is not None and should_stop():
            raise Stopped(result(False))
        reductions, chunk_counts = _simulate_chunk(stepper, root, first, blocks, size, statistics,
                                                   histograms)
        for reduction in reductions:
            for name, (kind, count, mean, m2) in reduction.items():
                moments[name].kind = kind
                moments[name].merge(count, mean, m2)
            done += size
        for name, (inside, below, above) in chunk_counts.items():
            counts[name][0] += inside
            counts[name][1] += below
            counts[name][2] += above
        if progress is not None and names:
            running = result(False).estimates[names[0]]
            progress(done / paths, running.value, running.se)
    return result(True)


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
