"""
Progress of a validation: successive simulations mapped onto one ``[0, 1]`` scale.

A callback ``progress(fraction_done, running_estimate, running_se)`` receives
the fraction of the whole job and the running estimate of its headline figure.
A :class:`Tracker` splits the job by cost (path-steps); a simulation that is
not the primary one shows the last primary estimate instead of its own.
"""

from ..simulation import Stopped

__all__ = ['stop_requested', 'Tracker']


class Tracker:
    """
    Maps the progress of successive simulations onto one ``[0, 1]`` scale.

    Parameters
    ----------
    callback : callable or None
        ``callback(fraction_done, running_estimate, running_se)``; None disables tracking.
    total : float
        Cost of the whole job (path-steps, or any unit shared with :meth:`simulation`).

    Attributes
    ----------
    held : (float, float) or None
        The last estimate and SE reported by a primary simulation.

    """

    def __init__(self, callback, total):
        self.callback = callback
        self.total = max(float(total), 1.0)
        self.done = 0.0
        self.held = None

    def simulation(self, cost, primary=True):
        """Return the callback for the next part of the job, of ``cost``; None when untracked."""
        if self.callback is None:
            return None
        start = self.done

        def report(fraction, estimate, se):
            if primary:
                self.held = (estimate, se)
            shown = (estimate, se) if primary or self.held is None else self.held
            self.callback(min(1.0, (start + fraction * cost) / self.total), *shown)
        return report

    def advance(self, cost):
        """Mark a part of the job of ``cost`` as done."""
        self.done += cost


def stop_requested(should_stop):
    """Raise :class:`Stopped` (without a partial result) when ``should_stop()`` is True."""
    if should_stop is not None and should_stop():
        raise Stopped(None)
