"""
The y-grid of the closed-loop solvers: exact Gaussian smoothing of piecewise-linear functions.

Both feedback solvers work with the predicted terminal statistic in normalized
units ``z = (y - a) / s0`` (``s0^2`` the terminal noise variance, so the
event is ``z_T >= 0`` and the uncontrolled ``z_T`` has unit variance).  A
function on the grid stands for its piecewise-linear interpolant, extended by
its end values; its expectation under a Gaussian step ``z + N(0, v)`` is then
the discrete convolution with the *hat kernel*

    k_v(j h) = int hat_h(j h - x) N(x; 0, v) dx
             = [G(jh + h) - 2 G(jh) + G(jh - h)] / h,   G(x) = x Phi(x / sd) + sd phi(x / sd),

which is exact for every v, however small against h: the only error of the
grid is the interpolation, ``O(h^2 f'')`` per step (the sampled dynamic
program uses it; its error is estimated by halving h).

The continuous solver needs no interpolation: its functions are smooth on the
scale of the grid, so :func:`spectral_smooth` multiplies their Fourier
transform by ``exp(-v omega^2 / 2)`` after removing a smooth ramp between the
end values (whose smoothing is known in closed form); the error is then
roundoff, and the time steps are the only discretization.
"""

from dataclasses import dataclass
import functools
import math

import numpy as np
import scipy.fft
from scipy.special import ndtr

#: Half-width of the hat kernel in standard deviations (its tail mass is below 1e-17).
KERNEL_WIDTH = 8.5
#: Half-width of the grid beyond the threshold and the start [normalized units].
GRID_MARGIN = 9.0
#: Standard deviations per grid step from which a step uses the sampled Gaussian kernel;
#: the sampled program's reference path (its grid of spacing 0.01) keeps the stricter
#: REFERENCE_RESOLUTION.
SAMPLED_RESOLUTION = 1.0
REFERENCE_RESOLUTION = 2.0
#: Default grid spacing [normalized units]; the solvers refine from it.
GRID_STEP = 0.02
_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)


@dataclass(frozen=True)
class Grid:
    """
    A uniform grid ``z_i = start + i * step``, ``i = 0 .. size - 1`` [normalized units].

    Attributes
    ----------
    start : float
    step : float
    size : int
    resolution : float
        Standard deviations per spacing from which a Gaussian step uses the sampled
        kernel (:func:`step_kernel`).

    """

    start: float
    step: float
    size: int
    resolution: float = SAMPLED_RESOLUTION

    @classmethod
    def covering(cls, low, high, step=GRID_STEP, margin=GRID_MARGIN, anchor=0.0):
        """
        Return the grid of spacing ``step`` covering ``[low - margin, high + margin]``.

        ``anchor`` (the start of the statistic) is a node, so that reading a value
        there needs no interpolation.
        """
        first = math.floor((low - margin - anchor) / step)
        last = math.ceil((high + margin - anchor) / step)
        return cls(start=anchor + first * step, step=step, size=last - first + 1)

    def refined(self, factor=2):
        """Return the grid with ``step / factor`` on the same interval (nested)."""
        return Grid(start=self.start, step=self.step / factor,
                    size=(self.size - 1) * factor + 1, resolution=self.resolution)

    @property
    def points(self):
        """Return the nodes, ndarray of shape (size,)."""
        return self.start + self.step * np.arange(self.size)

    def interpolate(self, values, z):
        """Piecewise-linear interpolant of ``values`` (last axis on the grid) at ``z``."""
        return np.interp(z, self.points, values)


def _antiderivative(x, sd):
    scaled = x / sd
    return x * ndtr(scaled) + sd * _INV_SQRT_2PI * np.exp(-0.5 * scaled * scaled)


def hat_kernel(variance, step):
    """
    Return the hat kernel of a Gaussian step of ``variance`` on a grid of ``step``.

    Returns
    -------
    ndarray, shape (2 J + 1,)
        ``k_v(j h)`` for ``j = -J .. J``, summing to 1.

    """
    if variance <= 0.0:
        return np.ones(1)
    sd = math.sqrt(variance)
    half = int(math.ceil(KERNEL_WIDTH * sd / step)) + 1
    offsets = step * np.arange(-half, half + 1)
    kernel = (_antiderivative(offsets + step, sd) - 2.0 * _antiderivative(offsets, sd)
              + _antiderivative(offsets - step, sd)) / step
    kernel = np.maximum(kernel, 0.0)
    return kernel / kernel.sum()


def gaussian_kernel(variance, step):
    """
    Return the sampled Gaussian kernel ``h N(j h; 0, v)``, normalized to sum 1.

    Smoothing with it is the trapezoidal rule of ``E f(z + xi)``, accurate to
    ``O(exp(-2 pi^2 v / h^2))`` for f smooth on the scale of the grid, and adds no
    numerical diffusion; below :data:`SAMPLED_RESOLUTION` standard deviations
    per step :func:`step_kernel` falls back to the hat kernel.
    """
    sd = math.sqrt(variance)
    half = int(math.ceil(KERNEL_WIDTH * sd / step)) + 1
    offsets = step * np.arange(-half, half + 1)
    kernel = np.exp(-0.5 * (offsets / sd) ** 2)
    return kernel / kernel.sum()


def step_kernel(variance, step, resolution=SAMPLED_RESOLUTION):
    """Return the kernel of one Gaussian step: sampled when it is resolved, else the hat kernel."""
    if variance >= (resolution * step) ** 2:
        return gaussian_kernel(variance, step)
    return hat_kernel(variance, step)


class Smoother:
    """
    :func:`smooth` with one kernel applied many times: its spectrum is computed once.

    Parameters
    ----------
    kernel : ndarray, shape (2 J + 1,)
        From :func:`step_kernel`, :func:`hat_kernel` or :func:`gaussian_kernel`.
    size : int
        Length of the grid functions it smooths.

    """

    def __init__(self, kernel, size):
        self.kernel = kernel
        self.size = size
        self.half = kernel.size // 2
        self.spectrum = None
        if kernel.size >= 32:
            self.length = scipy.fft.next_fast_len(size + 2 * self.half + kernel.size, real=True)
            self.spectrum = np.fft.rfft(kernel, n=self.length)

    def __call__(self, values):
        """Return ``E f(z_i + xi)`` for each row f of ``values``, shape (rows, size)."""
        values = np.atleast_2d(values)
        if self.kernel.size == 1:
            return values.copy()
        padded = _edge_pad(values, self.half, self.half)
        if self.spectrum is None:
            return np.stack([np.convolve(row, self.kernel, mode='valid') for row in padded])
        offset = self.kernel.size - 1
        smoothed = np.fft.irfft(np.fft.rfft(padded, n=self.length, axis=1) * self.spectrum,
                                n=self.length, axis=1)
        return smoothed[:, offset:offset + self.size]


def cubic(grid, values, z):
    """
    Four-point (Lagrange) cubic interpolant of grid functions at points ``z``.

    Parameters
    ----------
    grid : Grid
        The grid of ``values``.
    values : ndarray, shape (rows, size)
        Extended by their end values.
    z : ndarray, shape (size,)
        Where to interpolate.

    Returns
    -------
    ndarray, shape (rows, len(z))

    """
    values = np.atleast_2d(values)
    padded = _edge_pad(values, 2, 3)
    position = np.clip((z - grid.start) / grid.step, -1.0, grid.size)
    index = np.floor(position).astype(int)
    t = position - index
    tp, tm, tmm = t + 1.0, t - 1.0, t - 2.0
    weights = np.stack([-t * tm * tmm / 6.0, tp * tm * tmm / 2.0,
                        -tp * t * tmm / 2.0, tp * t * tm / 6.0])
    columns = index + np.arange(1, 5)[:, np.newaxis]
    return np.einsum('rks,ks->rs', padded[:, columns], weights)


def cubic_rows(grid, values, z):
    """
    :func:`cubic` with its own points for each row of a family.

    Parameters
    ----------
    grid : Grid
        The grid of ``values``.
    values : ndarray, shape (fields, rows, size)
        Grid functions; row l of every field is interpolated at ``z[l]``.
    z : ndarray, shape (rows, size)
        Where to interpolate, one row per row of the family.

    Returns
    -------
    ndarray, shape (fields, rows, size)

    """
    fields, rows, size = values.shape
    width = size + 5
    padded = np.empty((fields, rows, width))
    padded[..., 2:size + 2] = values
    padded[..., :2] = values[..., :1]
    padded[..., size + 2:] = values[..., -1:]
    position = np.clip((z - grid.start) / grid.step, -1.0, grid.size)
    index = np.floor(position)
    t = position - index
    tp, tm, tmm = t + 1.0, t - 1.0, t - 2.0
    weights = np.stack([-t * tm * tmm / 6.0, tp * tm * tmm / 2.0,
                        -tp * t * tmm / 2.0, tp * t * tm / 6.0])
    columns = (index.astype(np.intp) + (width * np.arange(rows) + 1)[:, np.newaxis]
               + np.arange(4)[:, np.newaxis, np.newaxis])
    gathered = np.take(padded.reshape(fields, rows * width), columns, axis=1)
    return (gathered[:, 0] * weights[0] + gathered[:, 1] * weights[1]
            + gathered[:, 2] * weights[2] + gathered[:, 3] * weights[3])


def _edge_pad(values, left, right):
    rows, size = values.shape
    padded = np.empty((rows, left + size + right))
    padded[:, :left] = values[:, :1]
    padded[:, left:left + size] = values
    padded[:, left + size:] = values[:, -1:]
    return padded


def smooth(values, kernel):
    """
    Return ``E f(z_i + xi)`` for each row f of ``values`` (grid functions extended by their ends).

    Parameters
    ----------
    values : ndarray, shape (rows, size)
        Grid functions.
    kernel : ndarray, shape (2 J + 1,)
        From :func:`step_kernel`, :func:`hat_kernel` or :func:`gaussian_kernel`.

    Returns
    -------
    ndarray, shape (rows, size)

    """
    values = np.atleast_2d(values)
    if kernel.size == 1:
        return values.copy()
    half = kernel.size // 2
    size = values.shape[1]
    padded = _edge_pad(values, half, half)
    if kernel.size < 32:
        return np.stack([np.convolve(row, kernel, mode='valid') for row in padded])
    length = scipy.fft.next_fast_len(padded.shape[1] + kernel.size, real=True)
    spectrum = np.fft.rfft(padded, n=length, axis=1) * np.fft.rfft(kernel, n=length)
    return np.fft.irfft(spectrum, n=length, axis=1)[:, kernel.size - 1:kernel.size - 1 + size]


def spectral_smooth(values, grid, variance):
    """
    Return ``E f(z_i + xi)``, ``xi ~ N(0, variance)``, for smooth rows f of ``values``.

    The ramp ``f_L + (f_R - f_L) Phi((z - c) / L)`` between the end values is
    smoothed exactly (``L`` becomes ``sqrt(L^2 + v)``), the rest, which vanishes
    at both ends, by the Fourier multiplier on a zero-padded grid.

    Parameters
    ----------
    values : ndarray, shape (rows, size)
        Grid functions, smooth on the scale of the grid.
    grid : Grid
        Their grid.
    variance : float
        v >= 0 [normalized units squared].

    Returns
    -------
    ndarray, shape (rows, size)

    """
    values = np.atleast_2d(values)
    if variance <= 0.0:
        return values.copy()
    ramp, smoothed_ramp, multiplier, length = _spectral_parts(grid.start, grid.step, grid.size,
                                                              float(variance))
    left, right = values[:, :1], values[:, -1:]
    rest = values - (left + (right - left) * ramp)
    padded = np.zeros((values.shape[0], length))
    padded[:, :grid.size] = rest
    smoothed = np.fft.irfft(np.fft.rfft(padded, axis=1) * multiplier,
                            n=length, axis=1)[:, :grid.size]
    return smoothed + left + (right - left) * smoothed_ramp


@functools.lru_cache(maxsize=1024)
def _spectral_parts(start, step, size, variance):
    """Return the ramp before and after smoothing, the Fourier multiplier, the padded length."""
    points = Grid(start=start, step=step, size=size).points
    centre = 0.5 * (points[0] + points[-1])
    width = (points[-1] - points[0]) / (2.0 * KERNEL_WIDTH)
    pad = int(math.ceil(KERNEL_WIDTH * math.sqrt(variance) / step)) + 1
    length = scipy.fft.next_fast_len(size + 2 * pad, real=True)
    omega = 2.0 * math.pi * np.fft.rfftfreq(length, d=step)
    parts = (ndtr((points - centre) / width),
             ndtr((points - centre) / math.sqrt(width * width + variance)),
             np.exp(-0.5 * variance * omega * omega))
    for part in parts:
        part.flags.writeable = False
    return parts + (length,)
