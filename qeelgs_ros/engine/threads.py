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
from the main thread.
"""

from contextlib import contextmanager, nullcontext
import os
import threading

# Both BLAS copies (numpy's and scipy's) must be loaded before the controller takes
# its inventory of thread pools.
import numpy  # noqa: F401
import scipy.linalg  # noqa: F401

try:
    from threadpoolctl import ThreadpoolController
except ImportError:  # pragma: no cover - threadpoolctl is a declared dependency
    ThreadpoolController = None

__all__ = ['blas_threads_for', 'SINGLE_THREAD_MAX_DIM', 'use_single_blas_thread']

#: Largest state dimension whose kernels run with a single BLAS thread.
SINGLE_THREAD_MAX_DIM = 1000

_lock = threading.Lock()
_state = {'controller': None, 'depth': 0, 'limiter': None}


@contextmanager
def _single_thread():
    # Reference-counted, so that overlapping uses from several threads set the limit
    # once and restore the original setting only when the last one leaves.
    with _lock:
        if _state['depth'] == 0:
            _state['limiter'] = _controller().limit(limits=1, user_api='blas')
        _state['depth'] += 1
    try:
        yield
    finally:
        with _lock:
            _state['depth'] -= 1
            if _state['depth'] == 0:
                _state['limiter'].restore_original_limits()
                _state['limiter'] = None


def _controller():
    if _state['controller'] is None:
        _state['controller'] = ThreadpoolController()
    return _state['controller']


def use_single_blas_thread():
    """
    Run BLAS single-threaded in this process from now on; call it from the main thread.

    Respects an explicit ``OPENBLAS_NUM_THREADS`` or ``OMP_NUM_THREADS``.
    """
    if ThreadpoolController is None or any(
            os.environ.get(name) for name in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS')):
        return
    with _lock:
        _controller().limit(limits=1, user_api='blas')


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
