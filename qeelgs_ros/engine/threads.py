"""
BLAS threading of the engine's dense kernels.

The engine's matrices are small to medium (n up to a few hundred) and its
kernels alternate LAPACK calls with Python.  At that size OpenBLAS's worker
threads cost more than they give, and in the ROS node they compete with the
executor's threads: on 2 cores, n = 200 Gramians ran 4x slower with two BLAS
threads than with one (``docs/benchmarks.md``).  The kernels therefore run with
one BLAS thread; larger problems keep the library's setting.

OpenBLAS ignores a change of its thread count made from a thread other than
the one that started its pool, so the node and the command line, whose
kernels run on executor threads, call :func:`use_single_blas_thread` once
from the main thread at start-up; :func:`blas_threads_for` covers library use
from the main thread.  A process that has not loaded numpy yet can do better
with :func:`single_blas_thread_at_load`: OpenBLAS then starts no worker
threads at all (the command line's start-up).

This module imports neither numpy nor scipy itself: threadpoolctl takes its
inventory of thread pools on first use, after both BLAS copies are loaded.
"""

from contextlib import contextmanager, nullcontext
import os
import sys
import threading

try:
    from threadpoolctl import ThreadpoolController
except ImportError:  # pragma: no cover - threadpoolctl is a declared dependency
    ThreadpoolController = None

__all__ = ['blas_threads_for', 'single_blas_thread_at_load', 'SINGLE_THREAD_MAX_DIM',
           'use_single_blas_thread']

#: Largest state dimension whose kernels run with a single BLAS thread.
SINGLE_THREAD_MAX_DIM = 1000
#: Environment variables that choose OpenBLAS's thread count; an explicit one is respected.
THREAD_VARIABLES = ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS')

_lock = threading.Lock()
_state = {'controller': None, 'libraries': None, 'depth': 0, 'restore': ()}


@contextmanager
def _single_thread():
    # Reference-counted, so that overlapping uses from several threads set the limit
    # once and restore the original setting only when the last one leaves.  The
    # libraries' own calls, not threadpoolctl's limiter: that one collects every
    # library's full description on each entry, which costs more than the small
    # kernels it guards.
    with _lock:
        if _state['depth'] == 0:
            counts = [(library, library.get_num_threads()) for library in _libraries()]
            _state['restore'] = [(library, count) for library, count in counts
                                 if count is not None and count != 1]
            for library, _ in _state['restore']:
                library.set_num_threads(1)
        _state['depth'] += 1
    try:
        yield
    finally:
        with _lock:
            _state['depth'] -= 1
            if _state['depth'] == 0:
                for library, count in _state['restore']:
                    library.set_num_threads(count)
                _state['restore'] = ()


def _controller():
    if _state['controller'] is None:
        # Both BLAS copies (numpy's and scipy's) must be loaded before the controller
        # takes its inventory of thread pools.
        import numpy  # noqa: F401
        import scipy.linalg  # noqa: F401
        _state['controller'] = ThreadpoolController()
    return _state['controller']


def _libraries():
    """Return threadpoolctl's controllers of the BLAS libraries (the inventory is taken once)."""
    if _state['libraries'] is None:
        _state['libraries'] = _controller().select(user_api='blas').lib_controllers
    return _state['libraries']


def use_single_blas_thread():
    """
    Run BLAS single-threaded in this process from now on; call it from the main thread.

    Respects an explicit ``OPENBLAS_NUM_THREADS`` or ``OMP_NUM_THREADS``.
    """
    if ThreadpoolController is None or any(os.environ.get(name) for name in THREAD_VARIABLES):
        return
    with _lock:
        _controller().limit(limits=1, user_api='blas')


def single_blas_thread_at_load():
    """
    Have OpenBLAS start with one thread, if numpy is not loaded yet and nothing else is set.

    Sets ``OPENBLAS_NUM_THREADS=1`` unless one of :data:`THREAD_VARIABLES` is set or numpy
    (or scipy) is already loaded: OpenBLAS then creates no worker threads (which, idle,
    still take CPU from the start-up of a short process), and :func:`use_single_blas_thread`
    has nothing left to do.  Child processes inherit the setting.

    Returns
    -------
    bool
        Whether the variable was set.

    """
    if ('numpy' in sys.modules or 'scipy' in sys.modules
            or any(os.environ.get(name) for name in THREAD_VARIABLES)):
        return False
    os.environ['OPENBLAS_NUM_THREADS'] = '1'
    return True


def blas_threads_for(dimension):
    """
    Return a context manager running BLAS single-threaded for ``dimension`` <= the limit.

    Parameters
    ----------
    dimension : int
        State dimension n of the kernel.

    """
    if ThreadpoolController is None or dimension > SINGLE_THREAD_MAX_DIM:
        return nullcontext()
    return _single_thread()
