"""
Estimates of a Monte Carlo run: means with standard errors, and histograms.

A proportion (the mean of an event indicator) carries the binomial standard
error ``sqrt(p (1 - p) / N)``; any other mean ``s / sqrt(N)`` with the sample
standard deviation s.  :class:`RunningMoments` merges per-block reductions in
block order (Chan et al.), so the numbers do not depend on how blocks are
grouped into chunks.
"""

from dataclasses import dataclass
import math

import numpy as np

__all__ = ['binomial_se', 'BlockMoments', 'Estimate', 'Histogram', 'HistogramRequest',
           'RunningMoments']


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


@dataclass(frozen=True)
class BlockMoments:
    """
    Reduction of one statistic over one block of paths.

    Attributes
    ----------
    kind : str
        'proportion' (boolean statistic) or 'mean'.
    count : int
        Paths in the block.
    mean : float
    m2 : float
        Centred sum of squares ``sum (x - mean)^2``.

    """

    kind: str
    count: int
    mean: float
    m2: float

    @classmethod
    def of(cls, values):
        """Reduce one block's values, shape (P,) (booleans count as a proportion)."""
        values = np.asarray(values)
        kind = 'proportion' if values.dtype == bool else 'mean'
        row = values.astype(float)
        mean = float(row.sum()) / row.size
        return cls(kind, int(row.size), mean, float(np.square(row - mean).sum()))


class RunningMoments:
    """Count, mean and centred sum of squares, merged block by block (Chan et al.)."""

    __slots__ = ('count', 'mean', 'm2', 'kind')

    def __init__(self, kind='mean'):
        self.count = 0
        self.mean = 0.0
        self.m2 = 0.0
        self.kind = kind

    def merge(self, block):
        """Add a :class:`BlockMoments`."""
        total = self.count + block.count
        delta = block.mean - self.mean
        self.mean += delta * block.count / total
        self.m2 += block.m2 + delta * delta * self.count * block.count / total
        self.count = total
        self.kind = block.kind

    def estimate(self):
        """Return the :class:`Estimate` of everything merged so far (NaN when empty)."""
        if self.count == 0:
            return Estimate(math.nan, math.nan, 0, self.kind)
        if self.kind == 'proportion':
            return Estimate(self.mean, binomial_se(self.mean * self.count, self.count), self.count,
                            self.kind)
        variance = self.m2 / (self.count - 1) if self.count > 1 else 0.0
        se = math.sqrt(max(variance, 0.0) / self.count)
        return Estimate(self.mean, se, self.count, self.kind)


@dataclass(frozen=True)
class HistogramRequest:
    """
    A scalar statistic to count in fixed bins.

    ``statistic(terminal)`` maps terminal states of shape (P, n) to shape (P,);
    ``edges``, shape (bins + 1,), are the increasing bin edges.
    """

    statistic: object
    edges: np.ndarray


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

    @classmethod
    def empty(cls, edges):
        """No paths counted yet."""
        edges = np.asarray(edges, dtype=float)
        return cls(edges, np.zeros(len(edges) - 1, dtype=np.int64), 0, 0)

    @classmethod
    def of(cls, sample, edges):
        """Count ``sample`` (shape (P,)) in the bins of ``edges``."""
        sample = np.asarray(sample, dtype=float)
        edges = np.asarray(edges, dtype=float)
        inside, _ = np.histogram(sample, bins=edges)
        return cls(edges, inside, int(np.count_nonzero(sample < edges[0])),
                   int(np.count_nonzero(sample > edges[-1])))

    def __add__(self, other):
        """Return the counts of both (the same bins)."""
        return Histogram(self.edges, self.counts + other.counts, self.below + other.below,
                         self.above + other.above)

    @property
    def total(self):
        """All counted paths, in range or not."""
        return int(self.counts.sum()) + self.below + self.above

    def density(self):
        """Return counts / (total * bin width): integrates to the in-range fraction."""
        return self.counts / (max(self.total, 1) * np.diff(self.edges))
