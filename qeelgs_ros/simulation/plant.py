"""
A simulated plant: the exact zero-order-hold chain, stepped one sample at a time.

One step of sample time dt takes

    x_{k+1} = A_d x_k + B_d u_k + xi_k,    xi_k ~ N(0, Sigma_d),

with the engine's exact discretization (:func:`~qeelgs_ros.engine.discretize.discretize_zoh`
at ``dt = T / N``, the chain the solver plans on).  The initial state is
``x0``, or a draw from ``N(x0, P0)`` when the model has a ``P0``.  The command
``u_k`` is held between steps: a new one replaces it, a command of the wrong
length or with a NaN or infinity is refused (and counted) and the previous
one stays.  The energy used is the ZOH energy ``1/2 sum_k dt u_k^T W u_k``
with the model's effort weight ``W`` (``M = B^T Sigma^-1 B``, or ``R``).

:class:`ZohPlant` steps one state, or ``paths`` independent states at once
(one command for all), from one ``PCG64`` stream: a seed gives the same states
bit for bit.
"""

import numpy as np

from .drifts import initial_factor
from ..engine.control import effort_factor
from ..engine.discretize import discretize_zoh
from ..engine.errors import ModelError
from ..engine.inputs import as_scalar
from ..engine.model import steps_for

__all__ = ['ZohPlant']


class ZohPlant:
    """
    The sampled plant of a :class:`~qeelgs_ros.engine.Model`, with process noise.

    Parameters
    ----------
    model : Model
        The plant, its event ``{w^T x >= threshold}``, ``x0`` and ``P0``.
    sample_time : float, optional
        dt [s]; the model's by default.  It must divide the horizon T (the
        chain uses ``dt = T / N``, as the solver does).
    seed : int, optional
        Seed of the noise and of the initial draw (``SeedSequence(seed)``).
    paths : int, optional
        Number of independent states stepped together; None (default) for one
        state of shape (n,), else states of shape (paths, n).

    Raises
    ------
    ModelError
        No sample time, a sample time that does not divide the horizon, or a
        discretization outside the floating-point range.

    Attributes
    ----------
    chain : Discretization
        ``A_d`` (n x n), ``B_d`` (n x m), ``Sigma_d`` (n x n) and dt.
    steps : int
        Steps N to the horizon.
    step : int
        Steps taken so far k.
    command : ndarray, shape (m,)
        The command held now (zeros until one is accepted).
    applied : ndarray, shape (m,) or None
        The command of the last step taken (None before the first).
    energy : float
        ``1/2 sum dt u^T W u`` over the steps taken.
    rejected : int
        Commands refused so far.

    """

    def __init__(self, model, sample_time=None, seed=0, paths=None):
        dt = model.sample_time if sample_time is None else as_scalar(
            'sample_time', sample_time, positive=True, allow_zero=False)
        if dt is None:
            raise ModelError('sample_time', 'the plant needs a sample time > 0')
        self.model = model
        self.steps = steps_for(model.horizon, dt)
        with np.errstate(over='ignore', invalid='ignore', under='ignore'):
            self.chain = discretize_zoh(model.A, model.B, model.Sigma, model.horizon / self.steps)
        if not all(np.isfinite(x).all() for x in (self.chain.A_d, self.chain.B_d,
                                                  self.chain.Sigma_d)):
            raise ModelError('sample_time', 'the ZOH discretization exceeds the floating-point '
                             'range')
        self.weight = effort_factor(model.B, model.Sigma, model.R).weight
        # Sigma_d can be PSD only (a pure integrator over a tiny dt): eigenvalues clipped at 0.
        self._noise = initial_factor(self.chain.Sigma_d, model.state_dim)
        self._shape = (model.state_dim,) if paths is None else (int(paths), model.state_dim)
        self._random = np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed)))
        state = np.broadcast_to(model.x0, self._shape).copy()
        start = initial_factor(model.P0, model.state_dim)
        if start is not None:
            state += self._random.standard_normal(self._shape) @ start.T
        self._state = state
        self.step = 0
        self.command = np.zeros(model.input_dim)
        self.applied = None
        self.energy = 0.0
        self.rejected = 0

    @property
    def sample_time(self):
        """Return dt [s] (``T / N``)."""
        return self.chain.sample_time

    @property
    def time(self):
        """Return the plant's time ``k dt`` [s]."""
        return self.step * self.chain.sample_time

    @property
    def state(self):
        """Return a copy of the state x_k, shape (n,) or (paths, n)."""
        return self._state.copy()

    def hold(self, command):
        """
        Hold ``command`` (m numbers) from now on.

        Raises
        ------
        ModelError
            ``command: ...`` for the wrong length or a NaN or infinity; the
            command is counted in :attr:`rejected` and the previous one is kept.

        """
        values = np.asarray(command, dtype=float).ravel()
        m = self.model.input_dim
        if values.size != m:
            self.rejected += 1
            raise ModelError('command', f'expected {m} numbers, got {values.size}')
        if not np.isfinite(values).all():
            self.rejected += 1
            index = int(np.flatnonzero(~np.isfinite(values))[0])
            raise ModelError('command', f'entry {index} is {float(values[index])!r}')
        self.command = values

    def advance(self):
        """
        Take one step with the held command; return the new state (a copy).

        ``x <- A_d x + B_d u + xi``, ``xi ~ N(0, Sigma_d)``; the energy grows by
        ``1/2 dt u^T W u``.
        """
        chain, u = self.chain, self.command
        noise = self._random.standard_normal(self._shape) @ self._noise.T
        self._state = self._state @ chain.A_d.T + chain.B_d @ u + noise
        self.energy += 0.5 * chain.sample_time * float(u @ self.weight @ u)
        self.applied = u
        self.step += 1
        return self.state

    def event_statistic(self):
        """Return ``w^T x_k - threshold``: a float, or shape (paths,)."""
        value = self._state @ self.model.w - self.model.threshold
        return float(value) if value.ndim == 0 else value

    def event_occurred(self):
        """Whether ``w^T x_k >= threshold``: a bool, or booleans of shape (paths,)."""
        value = self.event_statistic()
        return value >= 0.0 if isinstance(value, np.ndarray) else bool(value >= 0.0)

    def __repr__(self):
        """Return the plant's dimensions and progress."""
        n, m = self.model.state_dim, self.model.input_dim
        return (f'ZohPlant(n={n}, m={m}, dt={self.sample_time!r}, step={self.step}/{self.steps}, '
                f'energy={self.energy!r})')
