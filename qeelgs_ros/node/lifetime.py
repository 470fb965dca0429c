"""The state the qeelgs nodes share, stopping their goals, and destroying their interfaces."""

import threading

from .diagnostics import Stats
from .state_estimate import recent_states

__all__ = ['LifetimeCallbacks']


class LifetimeCallbacks:
    """Shared state, goal stopping and destruction of the qeelgs nodes (a mixin)."""

    def init_node_state(self):
        """Create the locks, counters and empty model slots (before anything is declared)."""
        self._lock = threading.Lock()
        self._stats = Stats()
        self._staged = None
        self._configured = None
        self._solver = None
        self._state_estimate = None
        self._state_generation = 0
        self._recent_states = recent_states()
        self._snr_cache = (None, None)
        self._configure_error = None
        self._busy = threading.Condition()
        self._busy_count = 0

    @property
    def solver(self):
        """Solver currently serving (immutable; replaced as a whole on updates), or None."""
        return self._solver

    @property
    def goals_running(self):
        """Whether an ExecutePlan or Validate goal is still executing."""
        with self._busy:
            return self._busy_count > 0

    def stop_goals(self, reason='shutdown'):
        """Stop every running goal (through the goals' own stop path, with ``reason``)."""
        for name in ('_plan_slot', '_validate_slot'):
            slot = getattr(self, name, None)
            if slot is not None:
                slot.stop_all(reason)

    def stop_plans(self, timeout=5.0, reason='shutdown'):
        """Stop every running goal and wait (up to ``timeout`` s) for their callbacks to end."""
        self.stop_goals(reason)
        with self._busy:
            return self._busy.wait_for(lambda: self._busy_count == 0, timeout)

    def _on_context_shutdown(self):
        self.stop_goals('shutdown')

    def destroy_interfaces(self):
        """
        Destroy the action servers (``Node.destroy_node`` leaves them alone).

        Left to the garbage collector they could be finalized after the context.
        """
        for name in ('_execute_server', '_validate_server'):
            server = getattr(self, name, None)
            if server is not None:
                server.destroy()
                setattr(self, name, None)
