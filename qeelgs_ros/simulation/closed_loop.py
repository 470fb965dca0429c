"""
Paths of the exact sampled chain under a state-feedback policy, in bounded memory.

``X_{k+1} = A_d X_k + B_d U_k + xi_k`` with ``U_k = policy(k, X_k)`` evaluated
for all paths of a chunk at once.  Paths are drawn in blocks with their own
streams (as in :func:`.simulator.simulate`), so the numbers depend on the seed
and the number of paths, never on the chunk size.  Each path's energy
``1/2 sum_k U_k^T W U_k`` (W the policy's per-step weight) is estimated with
the terminal statistics.
"""

import numpy as np

from .drifts import initial_factor, noise_root
from .estimates import BlockMoments, RunningMoments
from .simulator import (_block_generator, _plan_chunks, block_paths, bytes_per_path,
                        CHUNK_BYTES, SimulationResult, Stopped)

__all__ = ['ENERGY', 'feedback_chunk_paths', 'simulate_feedback']

#: Name of the per-path energy estimate in the result.
ENERGY = 'energy'


def feedback_chunk_paths(state_dim, input_dim, statistics=1, budget=CHUNK_BYTES):
    """
    Paths propagated together so that one chunk needs about ``budget`` bytes.

    Per path: the state, its successor and the noise (3n), the command and its
    weighted copy (2m), the energy and the statistics.

    Returns
    -------
    int
        A positive multiple of :func:`.simulator.block_paths`.

    """
    block = block_paths(state_dim)
    per_path = bytes_per_path(state_dim, statistics) + 8 * (2 * input_dim + 1)
    return max(1, int(budget // (block * per_path))) * block


def simulate_feedback(chain, policy, paths, seed=0, statistics=None, x0=None, P0=None,
                      chunk=None, progress=None, should_stop=None):
    """
    Simulate ``paths`` closed-loop paths and estimate the statistics and the energy.

    Parameters
    ----------
    chain : Discretization
        ``A_d`` (n, n), ``B_d`` (n, m), ``Sigma_d`` (n, n) of the sample time.
    policy : object
        ``policy.steps`` (N), ``policy.commands(k, states)`` mapping states
        (P, n) at step k to commands (P, m), and ``policy.weight`` (m, m): the
        per-step energy weight (``dt M`` for the ZOH metric).
    paths : int
        Number of paths (>= 1).
    seed : int or numpy.random.SeedSequence
        Root of the per-block streams.
    statistics : mapping of str to callable, optional
        ``f(terminal)`` of the terminal states (P, n), returning (P,) booleans or numbers.
    x0 : array_like, shape (n,), optional
        Initial mean (zeros by default).
    P0 : array_like, shape (n, n), optional
        Initial covariance; deterministic ``X_0 = x0`` when None.
    chunk : int, optional
        Paths per chunk (rounded up to whole blocks); :func:`feedback_chunk_paths`
        by default.  Affects memory and speed only.
    progress : callable, optional
        ``progress(fraction_done, running_estimate, running_se)`` after each chunk,
        for the first statistic (the energy when there is none).
    should_stop : callable, optional
        Checked before each chunk; when it returns True, :class:`Stopped` is
        raised carrying the partial result.

    Returns
    -------
    SimulationResult
        Estimates of every statistic and :data:`ENERGY` (dimensionless).

    """
    A_d = np.asarray(chain.A_d, dtype=float)
    B_d = np.asarray(chain.B_d, dtype=float)
    n, m = B_d.shape
    paths = int(paths)
    if paths < 1:
        raise ValueError('paths must be >= 1')
    statistics = dict(statistics or {})
    x0 = np.zeros(n) if x0 is None else np.asarray(x0, dtype=float).reshape(n)
    initial = initial_factor(P0, n)
    lower = noise_root(chain.Sigma_d)
    weight = np.asarray(policy.weight, dtype=float)
    steps = int(policy.steps)
    root = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
    block = block_paths(n)
    per_chunk = max(1, -(-int(chunk or feedback_chunk_paths(n, m, len(statistics) + 1))
                         // block))
    names = list(statistics) + [ENERGY]
    moments = {name: RunningMoments() for name in names}
    done = 0

    def result(complete):
        return SimulationResult(paths=done, requested=paths, steps=steps,
                                estimates={name: moment.estimate()
                                           for name, moment in moments.items()},
                                chain_kl=float('nan'), complete=complete)

    for piece in _plan_chunks(paths, block, per_chunk):
        if should_stop is not None and should_stop():
            raise Stopped(result(False))
        generators = [_block_generator(root, piece.first + b) for b in range(piece.blocks)]
        size = piece.blocks * piece.size
        noise = np.empty((size, n))

        def draw():
            for b, generator in enumerate(generators):
                generator.standard_normal(out=noise[b * piece.size:(b + 1) * piece.size])
            return noise
        state = np.tile(x0, (size, 1))
        if initial is not None:
            state += draw() @ initial.T
        energy = np.zeros(size)
        for k in range(steps):
            command = policy.commands(k, state)
            energy += 0.5 * np.einsum('pi,pi->p', command @ weight, command)
            state = state @ A_d.T + command @ B_d.T + draw() @ lower.T
        values = {name: np.asarray(function(state)).reshape(size)
                  for name, function in statistics.items()}
        values[ENERGY] = energy
        # Per block, so that the merged numbers do not depend on the chunk size.
        for b in range(piece.blocks):
            rows = slice(b * piece.size, (b + 1) * piece.size)
            for name, value in values.items():
                moments[name].merge(BlockMoments.of(value[rows]))
        done += size
        if progress is not None:
            running = moments[names[0]].estimate()
            progress(done / paths, running.value, running.se)
    return result(True)
