"""
Coercion and checks of user input: numbers, vectors, matrices, probabilities.

Every function takes the name of the field it reads, so that the command line,
the ROS node and the library refuse a bad value with the same
:class:`~qeelgs_ros.engine.errors.ModelError` and the same words.
"""

import math

import numpy as np

from .errors import ModelError

__all__ = ['as_count', 'as_matrix', 'as_scalar', 'as_vector', 'direction', 'is_empty',
           'noise_covariance', 'numbers', 'positive_definite', 'positive_semidefinite',
           'probability', 'PSD_RTOL', 'symmetric', 'SYMMETRY_RTOL']

#: Relative tolerance for the symmetry of Sigma, R and P0.
SYMMETRY_RTOL = 1e-10
#: Relative eigenvalue tolerance below which P0 and Sigma count as PSD (-tol * ||X||).
PSD_RTOL = 1e-12


def _has_bool(values):
    if isinstance(values, (bool, np.bool_)):
        return True
    if isinstance(values, (list, tuple)):
        return any(_has_bool(item) for item in values)
    return isinstance(values, np.ndarray) and values.dtype == bool


def numbers(field, values):
    """
    Convert ``values`` to a float array of any shape, or raise :class:`ModelError`.

    Refuses None, text, booleans, ragged nesting and values beyond the float
    range, naming ``field``.
    """
    if values is None:
        raise ModelError(field, 'expected a list of numbers, got None (it is required)')
    if isinstance(values, (str, bytes)):
        raise ModelError(field, f'expected a list of numbers, got the text {values!r:.40}')
    if _has_bool(values):
        raise ModelError(field, 'expected numbers, got booleans')
    try:
        return np.asarray(values, dtype=float)
    except OverflowError:
        raise ModelError(field, 'a value exceeds the floating-point range') from None
    except (TypeError, ValueError):
        raise ModelError(field, 'expected a list of numbers (or equal-length rows)') from None


def is_empty(values):
    """Whether an optional array-like field is absent: None or of length 0."""
    if values is None:
        return True
    try:
        return len(values) == 0
    except TypeError:
        return False


def as_vector(field, values, length=None, allow_empty=False):
    """
    Return ``values`` as a finite float vector, or raise :class:`ModelError`.

    Parameters
    ----------
    field : str
        Name used in the error message.
    values : array_like
        Numbers (a scalar is refused; ``bool`` entries are refused).
    length : int, optional
        Required length.
    allow_empty : bool
        Whether an empty vector is acceptable.

    Returns
    -------
    numpy.ndarray, shape (length,)

    """
    array = numbers(field, values)
    if array.ndim != 1:
        if array.ndim == 2 and 1 in array.shape:
            array = array.ravel()
        else:
            raise ModelError(field, f'expected a flat list of numbers, got shape {array.shape}')
    if array.size == 0:
        if allow_empty:
            return array
        raise ModelError(field, 'must not be empty')
    if length is not None and array.size != length:
        raise ModelError(field, f'expected {length} numbers, got {array.size}')
    if not np.isfinite(array).all():
        bad = int(np.flatnonzero(~np.isfinite(array))[0])
        raise ModelError(field,
                         f'entry {bad} is {float(array[bad])!r}; every entry must be finite')
    return array


def as_matrix(field, values, rows, cols):
    """Return ``values`` (flat row-major or nested) as a finite ``rows x cols`` matrix."""
    array = numbers(field, values)
    if array.ndim == 2:
        if array.shape != (rows, cols):
            raise ModelError(
                field, f'expected a {rows}x{cols} matrix, got {array.shape[0]}x{array.shape[1]}')
        flat = array.ravel()
    else:
        flat = array.ravel() if array.ndim <= 1 else None
        if flat is None:
            raise ModelError(field, f'expected a flat row-major list, got shape {array.shape}')
        if flat.size != rows * cols:
            raise ModelError(field, f'expected {rows * cols} numbers ({rows}x{cols}, row-major), '
                             f'got {flat.size}')
    as_vector(field, flat)
    return flat.reshape(rows, cols).astype(float, copy=True)


def as_scalar(field, value, positive=False, allow_zero=True):
    """Return ``value`` as a finite float, or raise :class:`ModelError`."""
    if isinstance(value, (bool, np.bool_, str, bytes)) or value is None:
        raise ModelError(field, f'expected a number, got {value!r:.40}')
    try:
        number = float(value)
    except OverflowError:
        raise ModelError(field, 'exceeds the floating-point range') from None
    except (TypeError, ValueError):
        raise ModelError(field, f'expected a number, got {value!r:.40}') from None
    if not math.isfinite(number):
        raise ModelError(field, f'must be finite, got {number!r}')
    if positive and not (number > 0 or (allow_zero and number == 0)):
        raise ModelError(field, f'must be > 0, got {number!r}')
    return number


def symmetric(field, matrix):
    """Check symmetry to :data:`SYMMETRY_RTOL` and return the symmetrized matrix."""
    scale = float(np.abs(matrix).max())
    if scale == 0.0:
        return matrix.copy()
    unit = matrix / scale  # scaled first so that huge entries do not overflow
    asym = float(np.abs(unit - unit.T).max())
    if asym > SYMMETRY_RTOL:
        raise ModelError(field, f'must be symmetric (max |X - X^T| = {asym * scale:.3g})')
    return (0.5 * (unit + unit.T)) * scale


def positive_definite(field, matrix):
    """Check that a symmetric matrix is positive definite (Cholesky succeeds)."""
    matrix = symmetric(field, matrix)
    try:
        np.linalg.cholesky(matrix)
    except np.linalg.LinAlgError:
        smallest = float(np.linalg.eigvalsh(matrix)[0])
        raise ModelError(
            field, f'must be positive definite (smallest eigenvalue {smallest:.3g})') from None
    return matrix


def noise_covariance(field, matrix):
    """
    Check that a symmetric noise covariance is positive definite or semidefinite.

    Cholesky first (the common, positive definite case costs nothing more); otherwise
    the smallest eigenvalue must be at least ``-PSD_RTOL`` times the largest, as for P0.
    Whether a semidefinite Sigma suits the plant's B is decided with the model
    (``Model.create``).
    """
    matrix = symmetric(field, matrix)
    try:
        np.linalg.cholesky(matrix)
        return matrix
    except np.linalg.LinAlgError:
        pass
    eigenvalues = np.linalg.eigvalsh(matrix)
    if eigenvalues[0] < -PSD_RTOL * max(abs(eigenvalues[-1]), np.finfo(float).tiny):
        raise ModelError(field, 'must be positive definite or semidefinite (smallest '
                         f'eigenvalue {eigenvalues[0]:.3g})')
    return matrix


def positive_semidefinite(field, matrix):
    """Check that a symmetric matrix is positive semidefinite to :data:`PSD_RTOL`."""
    matrix = symmetric(field, matrix)
    eigenvalues = np.linalg.eigvalsh(matrix)
    if eigenvalues[0] < -PSD_RTOL * max(abs(eigenvalues[-1]), np.finfo(float).tiny):
        raise ModelError(
            field, f'must be positive semidefinite (smallest eigenvalue {eigenvalues[0]:.3g})')
    return matrix


def direction(field, w, n):
    """Return the event normal ``w`` as a nonzero finite vector of length ``n``."""
    w = as_vector(field, w, length=n)
    if not w.any():
        raise ModelError(field, 'must not be the zero vector')
    return w


def probability(field, value):
    """Check ``0 < value < 1`` for a probability or a complement."""
    value = as_scalar(field, value)
    if not 0.0 < value < 1.0:
        raise ModelError(field, f'must lie strictly between 0 and 1, got {value!r}')
    return value


def as_count(field, value, largest=None):
    """
    Return ``value`` as a positive integer (an integral float is fine), or raise ModelError.

    Refuses booleans, text, non-integral and non-finite numbers, values below 1
    and, when ``largest`` is given, values above it.
    """
    integral = isinstance(value, (int, float, np.integer, np.floating)) and not (
        isinstance(value, (bool, np.bool_)))
    if not integral or not math.isfinite(value) or value < 1 or not float(value).is_integer():
        raise ModelError(field, f'must be a positive integer, got {value!r:.40}')
    if largest is not None and value > largest:
        raise ModelError(field, f'{value!r:.40} exceeds the limit of {largest}')
    return int(value)
