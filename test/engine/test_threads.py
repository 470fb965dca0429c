"""The engine's single-threaded BLAS section: limits inside, restores after, nests, threads."""

import threading

from qeelgs_ros.engine.threads import blas_threads_for, SINGLE_THREAD_MAX_DIM
from threadpoolctl import threadpool_info


def blas_threads():
    return [info['num_threads'] for info in threadpool_info() if info['user_api'] == 'blas']


def test_limit_inside_and_restore_after():
    before = blas_threads()
    with blas_threads_for(10):
        assert set(blas_threads()) == {1}
        with blas_threads_for(10):
            assert set(blas_threads()) == {1}
        assert set(blas_threads()) == {1}
    assert blas_threads() == before


def test_large_problems_keep_the_library_setting():
    before = blas_threads()
    with blas_threads_for(SINGLE_THREAD_MAX_DIM + 1):
        assert blas_threads() == before


def test_overlapping_threads_leave_the_setting_as_it_was():
    before = blas_threads()
    entered, release = threading.Barrier(3), threading.Event()

    def work():
        with blas_threads_for(5):
            entered.wait(timeout=10)
            release.wait(timeout=10)

    with blas_threads_for(5):
        workers = [threading.Thread(target=work) for _ in range(2)]
        for worker in workers:
            worker.start()
        entered.wait(timeout=10)
        assert set(blas_threads()) == {1}
        release.set()
        for worker in workers:
            worker.join(timeout=10)
        assert set(blas_threads()) == {1}
    assert blas_threads() == before
