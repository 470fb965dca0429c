"""
The minimization step of the sampled closed loop's Bellman recursion.

At every grid node ``z_i`` the recursion needs
``min_z (z - z_i)^2 / (2 b) + W(z)`` for a tabulated expected value W that need
not be convex.  The discrete minimum over nodes is global: a window search
when the control's reach is a few nodes (local jumps first, the full window
only where a bound on farther nodes fails), repeated bisection on the
monotone minimizer when the reach is wide; a parabola through the minimum and
its neighbours refines it (:func:`minimize`).
"""

import functools
import math

import numpy as np
import scipy.ndimage

__all__ = ['LOCAL_RADIUS', 'minimize', 'WINDOW_LIMIT']

#: Largest number of ``grid x window`` entries formed at once in the minimization.
_BLOCK = 1 << 21
#: Widest window of the direct search; a wider reach uses repeated bisection.
WINDOW_LIMIT = 97
#: Jumps searched at every node before the bound on farther ones is checked.
LOCAL_RADIUS = 3


@functools.lru_cache(maxsize=16)
def _bisection_levels(size):
    """
    Return the nodes of a grid in the order of repeated bisection, level by level.

    Returns
    -------
    tuple of (middle, left, right)
        Per level: the middle nodes of its segments and the nodes bounding each
        segment (computed on earlier levels; -1 beyond the grid's ends).

    """
    levels = []
    segments = [(0, size - 1)]
    while segments:
        middle = np.array([(low + high) // 2 for low, high in segments], dtype=np.intp)
        left = np.array([low - 1 for low, _ in segments], dtype=np.intp)
        right = np.array([high + 1 if high + 1 < size else -1 for _, high in segments],
                         dtype=np.intp)
        levels.append((middle, left, right))
        segments = [part for (low, high), mid in zip(segments, middle)
                    for part in ((low, mid - 1), (mid + 1, high)) if part[0] <= part[1]]
    return tuple(levels)


def _monotone_argmin(expected, step, gain):
    """
    Leftmost ``argmin_j (z_j - z_i)^2 / (2 b) + W_j`` over all nodes, for every node i.

    The quadratic coupling makes the cost a Monge array, so the leftmost minimizer
    does not decrease with i: repeated bisection (each node's search confined
    between the minimizers of the nodes that bound its segment) costs
    ``O(size log size)`` per row whatever the reach of the control, against
    ``O(size * radius)`` for the window search.
    """
    rows, size = expected.shape
    best = np.empty((rows, size), dtype=np.intp)
    flat_values = expected.ravel()
    for middle, left, right in _bisection_levels(size):
        count = middle.size
        low = np.where(left >= 0, best[:, np.maximum(left, 0)], 0)
        high = np.where(right >= 0, best[:, np.maximum(right, 0)], size - 1)
        lengths = (high - low + 1).ravel()
        offsets = np.concatenate([[0], np.cumsum(lengths)[:-1]])
        total = int(lengths.sum())
        within = np.arange(total) - np.repeat(offsets, lengths)
        candidates = np.repeat(low.ravel(), lengths) + within
        nodes = np.repeat(np.tile(middle, rows), lengths)
        row_start = np.repeat(np.repeat(np.arange(rows) * size, count), lengths)
        cost = flat_values[row_start + candidates] + (
            (candidates - nodes) * step) ** 2 / (2.0 * gain)
        minima = np.minimum.reduceat(cost, offsets)
        hits = np.flatnonzero(cost <= np.repeat(minima, lengths))
        first = hits[np.searchsorted(hits, offsets)]
        best[:, middle] = candidates[first].reshape(rows, count)
    return best


def _window_argmin(padded, radius, size, step, gain):
    """
    Leftmost ``argmin_{|j| <= radius} (j h)^2 / (2 b) + W_{i + j}`` (the jump j) at every node.

    ``padded`` holds W extended by ``radius`` end values on each side.  The jumps
    within :data:`LOCAL_RADIUS` are searched first; a node whose local minimum lies
    below a bound of every farther candidate (on rings ``r < |j| <= 2 r + 1``: the
    least W within the outer radius plus ``((r + 1) h)^2 / (2 b)``) has its global
    minimizer there; the others search the whole window.  The result is that of
    the whole-window search.
    """
    local = min(radius, LOCAL_RADIUS)
    offsets = np.arange(-local, local + 1)
    quadratic = (offsets * step) ** 2 / (2.0 * gain)
    # The leftmost of the least: a later offset replaces the best only when strictly less.
    first = radius - local
    lowest = padded[:, first:first + size] + quadratic[0]
    jump = np.full(lowest.shape, -local)
    for offset, cost in zip(offsets[1:], quadratic[1:]):
        candidate = padded[:, first + offset + local:first + offset + local + size] + cost
        better = candidate < lowest
        np.copyto(lowest, candidate, where=better)
        np.copyto(jump, offset, where=better)
    if local == radius:
        return jump
    # Rings local < |j| <= outer of doubling width: every candidate of a ring is at least
    # the least W within its outer radius plus the quadratic at its inner radius.
    bound = np.full(lowest.shape, np.inf)
    inner = local
    while inner < radius:
        outer = min(2 * inner + 1, radius)
        least = scipy.ndimage.minimum_filter1d(padded, 2 * outer + 1, axis=1, mode='nearest')
        np.minimum(bound, least[:, radius:radius + size]
                   + ((inner + 1) * step) ** 2 / (2.0 * gain), out=bound)
        inner = outer
    row, node = np.nonzero(lowest >= bound)
    if row.size:
        offsets = np.arange(-radius, radius + 1)
        quadratic = (offsets * step) ** 2 / (2.0 * gain)
        block = max(1, _BLOCK // offsets.size)
        for first in range(0, row.size, block):
            rows_, nodes = row[first:first + block], node[first:first + block]
            values = padded[rows_[:, np.newaxis], nodes[:, np.newaxis] + np.arange(
                offsets.size)] + quadratic
            jump[rows_, nodes] = np.argmin(values, axis=1) - radius
    return jump


def minimize(grid, expected, gain):
    """
    Return ``(value, alpha)`` of ``min_z (z - z_i)^2 / (2 b) + W(z)`` at every node.

    ``expected`` holds one W per row (shape (rows, size)).  The discrete minimum
    over nodes is global (W need not be convex): a window search when the
    control's reach is a few nodes, repeated bisection on the monotone
    minimizer (:func:`_monotone_argmin`) when it is wide; a parabola through
    the minimum and its neighbours refines it, written so that b -> 0 stays
    exact (``alpha -> -W'``).
    """
    step = grid.step
    rows, size = expected.shape
    span = float((expected.max(axis=1) - expected.min(axis=1)).max())
    radius = int(math.ceil(math.sqrt(2.0 * gain * span) / step)) + 1
    wide = 2 * radius + 1 > WINDOW_LIMIT
    if wide:
        jump = _monotone_argmin(expected, step, gain) - np.arange(size)
        radius = 1
    width = size + 2 * radius
    # Extended by the end values: a node beyond an end (the end's value, farther away)
    # never wins, so i + jump lies on the grid and its neighbours are in the padding.
    padded = np.empty((rows, width))
    padded[:, radius:radius + size] = expected
    padded[:, :radius] = expected[:, :1]
    padded[:, radius + size:] = expected[:, -1:]
    if not wide:
        jump = _window_argmin(padded, radius, size, step, gain)
    centre = (jump + (np.arange(size) + radius)) + (width * np.arange(rows))[:, np.newaxis]
    flat = padded.ravel()
    below, middle, above = np.take(flat, centre - 1), np.take(flat, centre), np.take(
        flat, centre + 1)
    curvature = below - 2.0 * middle + above
    slope = below - above
    distance = jump * step
    denominator = gain * curvature + step * step
    alpha = (distance * curvature + 0.5 * step * slope) / denominator
    # Vertex of the parabola through the three values of the objective.
    objective_slope = slope - 2.0 * distance * step / gain
    objective_curvature = curvature + step * step / gain
    value = middle + distance * distance / (2.0 * gain) - objective_slope ** 2 / (
        8.0 * objective_curvature)
    return value, alpha
