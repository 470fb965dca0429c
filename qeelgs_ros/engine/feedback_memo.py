"""
Memo of the closed-loop quantities that depend on the plant alone, not on the target.

The kappa range, the HJB slice profile, the chain of the predicted statistic
and the trade-off curves of a baseline are functions of the arrays of the plant
(and of p0 for the curves); a query for another target reuses them.  Entries
are keyed on the exact bytes of those arrays, so a changed plant is a new entry;
the least recently used entry goes when the memo is full.
"""

from collections import OrderedDict
import threading

import numpy as np

__all__ = ['Memo', 'array_key']


def array_key(*parts):
    """Return a hashable key of arrays (exact bytes, shape, dtype) and scalars."""
    key = []
    for part in parts:
        if isinstance(part, np.ndarray):
            key.append((part.shape, part.dtype.str, part.tobytes()))
        else:
            key.append(part)
    return tuple(key)


class Memo:
    """
    A bounded least-recently-used map from keys to computed values (thread-safe).

    Parameters
    ----------
    size : int
        Largest number of entries kept.

    """

    def __init__(self, size=32):
        self._size = size
        self._entries = OrderedDict()
        self._lock = threading.Lock()

    def get(self, key, build):
        """Return the value of ``key``, calling ``build()`` once when it is missing."""
        with self._lock:
            if key in self._entries:
                self._entries.move_to_end(key)
                return self._entries[key]
        value = build()
        with self._lock:
            self._entries[key] = value
            while len(self._entries) > self._size:
                self._entries.popitem(last=False)
        return value

    def put(self, key, value):
        """Store ``value`` under ``key``."""
        with self._lock:
            self._entries[key] = value
            self._entries.move_to_end(key)
            while len(self._entries) > self._size:
                self._entries.popitem(last=False)

    def peek(self, key):
        """Return the value of ``key`` or None (no build)."""
        with self._lock:
            return self._entries.get(key)

    def clear(self):
        """Drop every entry."""
        with self._lock:
            self._entries.clear()
