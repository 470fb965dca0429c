"""The node's counters and its ``/diagnostics`` status."""

import threading

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from .spinning import GONE
from ..engine import ModelError

__all__ = ['DiagnosticsCallbacks', 'Stats', 'diagnostic_name']


def diagnostic_name(node_name):
    """Status name of a node on /diagnostics: its full name, then ``: model``."""
    return f'{node_name}: model'


class Stats:
    """Counters and the last error, shared by all callbacks."""

    def __init__(self):
        self._lock = threading.Lock()
        self.requests = 0
        self.refused = 0
        self.internal_errors = 0
        self.plans_executed = 0
        self.estimates_predicted = 0
        self.estimates_stale = 0
        self.last_error = ''

    def count(self, error=None, internal=False):
        """Count one answered request (refused when ``error`` is given)."""
        with self._lock:
            self.requests += 1
            if error is not None:
                self.refused += 1
                self.last_error = error
                self.internal_errors += internal

    def count_estimates(self, predicted, stale):
        """Count the predicted (and, of those, stale) states of a feedback execution."""
        with self._lock:
            self.estimates_predicted += predicted
            self.estimates_stale += stale

    def note(self, error=None, plan_done=False):
        """Remember an error that is not a request's, or count an executed plan."""
        with self._lock:
            if error is not None:
                self.last_error = error
            self.plans_executed += plan_done


class DiagnosticsCallbacks:
    """The diagnostics side of :class:`~qeelgs_ros.node.qeelgs_node.QeelgsNode` (a mixin)."""

    def _configured_snr(self, solver):
        cached_solver, snr = self._snr_cache
        if cached_solver is not solver:
            snr = solver.snr()
            self._snr_cache = (solver, snr)
        return snr

    def lifecycle_state(self):
        """Lifecycle state label for /diagnostics (``active`` for the plain node)."""
        return 'active'

    def diagnostic_status(self):
        """Return the node's DiagnosticStatus: dimensions, reachability, counters, last error."""
        solver = self._solver
        stats = self._stats
        name = self.get_fully_qualified_name()
        status = DiagnosticStatus(name=diagnostic_name(name), hardware_id=name)
        inactive = self.inactive_reason()
        values = {'lifecycle_state': self.lifecycle_state()}
        if solver is None:
            failed = self._configure_error is not None
            status.level = DiagnosticStatus.ERROR if failed else DiagnosticStatus.WARN
            status.message = inactive or 'no model'
        else:
            model = solver.model
            try:
                snr = self._configured_snr(solver)
                reachable, r2 = snr.reachable, snr.r2
            except ModelError as error:
                reachable, r2 = False, 0.0
                stats.note(error=f'diagnostics: {error}')
            if stats.internal_errors:
                status.level = DiagnosticStatus.ERROR
                status.message = (f'{stats.internal_errors} internal error(s); '
                                  f'last: {stats.last_error}')
            elif not reachable:
                status.level = DiagnosticStatus.WARN
                status.message = 'the configured direction event.w is not reachable'
            else:
                status.level = DiagnosticStatus.OK
                status.message = 'model loaded' + (f' ({inactive})' if inactive else '')
            values.update({
                'state_dim': model.state_dim,
                'input_dim': model.input_dim,
                'horizon': model.horizon,
                'sample_time': model.sample_time or 0.0,
                'steps': model.steps or 0,
                'reachable': str(reachable).lower(),
                'r2': r2,
                'x0_source': 'state topic' if self._state_estimate is not None else 'parameters',
            })
        values.update({
            'last_error': stats.last_error,
            'requests_served': stats.requests,
            'requests_refused': stats.refused,
            'plans_executed': stats.plans_executed,
            'estimates_predicted': stats.estimates_predicted,
            'estimates_stale': stats.estimates_stale,
            'plan_active': str(self._plan_slot.busy).lower(),
            'validation_active': str(self._validate_slot.busy).lower(),
        })
        status.values = [KeyValue(key=key, value=repr(value) if isinstance(value, float)
                                  else str(value)) for key, value in values.items()]
        return status

    def diagnostics_timer_callback(self):
        """Timer callback: publish :meth:`diagnostic_status` on ``/diagnostics``."""
        try:
            msg = DiagnosticArray()
            msg.header.stamp = self.get_clock().now().to_msg()
            msg.status = [self.diagnostic_status()]
            self._diagnostics_pub.publish(msg)
        except GONE as error:  # the context is going down
            self.get_logger().debug(f'diagnostics: {type(error).__name__}: {error}')
