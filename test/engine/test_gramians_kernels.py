"""
The doubling kernels of the factored Gramians against their plain forms, bit for bit.

The doubling of a triangular factor shares the triangle's row norms between the
product's error bound and the compression, and keeps dtpqrt's R without
np.triu; the transitions form ``|P|`` and their norms on first use.  Each is
checked here against the general path it replaces (``_join`` of the factor and
its product, ``numpy.linalg.norm``, ``np.triu``), to the last bit.
"""

import numpy as np
import pytest
from qeelgs_ros.engine import gramians
from qeelgs_ros.engine.factors import _join, _norm, _Transition, Factor
from qeelgs_ros.engine.gramians import _doubled
import scipy.linalg


def _same(first, second):
    """Whether two factors agree to the last bit (root, row and shared errors, flag)."""
    arrays = [(first.root, second.root), (first.row_error, second.row_error)]
    if (first.shared_error is None) != (second.shared_error is None):
        return False
    if first.shared_error is not None:
        arrays.append((first.shared_error, second.shared_error))
    return first.lower == second.lower and all(
        a.shape == b.shape and np.array_equal(a.view(np.uint64), b.view(np.uint64))
        for a, b in arrays)


def _plant(n, seed):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n)) / np.sqrt(n) - 0.5 * np.eye(n)
    F = rng.standard_normal((n, max(1, n // 3)))
    return A, Factor(F, 4 * np.finfo(float).eps * np.linalg.norm(F, axis=1))


@pytest.mark.parametrize('n, seed', [(1, 0), (3, 1), (10, 2), (40, 3)])
def test_a_doubling_is_the_join_of_the_factor_and_its_product(n, seed):
    A, weight = _plant(n, seed)
    tau, count = gramians._base_interval(A, 8.0)
    step = _Transition.of(scipy.linalg.expm(A * tau))
    gram = gramians._base_factors(A, [weight], tau)[0]
    reference = gram
    for _ in range(max(count, 4)):
        gram = _doubled(gram, step)
        reference = _join(reference, step.apply(reference))
        assert _same(gram, reference)
        step = step.times(step)


@pytest.mark.parametrize('seed', range(4))
def test_compressed_factors_are_exactly_lower_triangular(seed):
    """Compressions keep exact zeros above the diagonal: dtpqrt leaves the rest of R alone."""
    A, weight = _plant(12, seed)
    _, (gram,) = gramians.gramian_factors(A, [weight], 50.0)
    assert gram.lower
    assert np.array_equal(gram.root, np.tril(gram.root))
    generator = np.random.default_rng(seed)
    _, (jittered,) = gramians.gramian_factors(A, [weight], 50.0, perturbation=generator)
    assert np.array_equal(jittered.root, np.tril(jittered.root))


def test_norms_and_lazy_transition_parts_are_numpys():
    rng = np.random.default_rng(7)
    for shape in [(0,), (1,), (17,), (5, 5), (6, 3)]:
        x = rng.standard_normal(shape)
        for array in (x, x.T, np.asfortranarray(x)):
            assert _norm(array) == float(np.linalg.norm(array))
    matrix = rng.standard_normal((6, 6))
    step = _Transition.of(matrix)
    assert step.norm == float(np.linalg.norm(matrix))
    assert step.absolute_error == np.finfo(float).eps * float(np.linalg.norm(matrix))
    assert np.array_equal(step.absolute, np.abs(matrix))
    assert np.array_equal(step.row_norms, np.sqrt(np.einsum('ij,ij->i', matrix, matrix)))
    product = step.times(step)
    assert np.array_equal(product.matrix, matrix @ matrix)
    assert product.norm == float(np.linalg.norm(matrix @ matrix))
