"""
The lifecycle variant of the node, ``qeelgs_lifecycle_node`` (``rclpy.lifecycle``).

It has every interface of :class:`~.qeelgs_node.QeelgsNode` from the start
(so ``ros2 node info`` and remaps are the same) plus the standard
``~/change_state``, ``~/get_state``, ... services; what the state decides is
whether they answer:

* **unconfigured** (start, after ``cleanup``): no model.  Parameter updates are
  only type-checked, queries answer ``success: false`` (``inactive: not
  configured``, or the reason the last ``configure`` failed), goals are rejected.
* **configure** validates the parameters and builds the warmed solver; on a bad
  model it returns FAILURE, the node stays unconfigured, and the reason is
  logged and published on ``/diagnostics``.  Fix the parameters and configure again.
* **active** answers and publishes exactly as the plain node.
* **deactivate** stops a running plan or validation through the goals' stop
  path (the goal ends ABORTED) and waits for it; queries then answer
  ``success: false, message: inactive`` and goals are rejected.
* **cleanup** and **shutdown** release the model, its solver (the Gramians)
  and the state estimate.
"""

from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn

from .diagnostics import DiagnosticsCallbacks
from .execute import ExecuteCallbacks
from .goal_checks import GoalCheckCallbacks
from .lifetime import LifetimeCallbacks
from .parameters import ParameterCallbacks
from .qeelgs_node import NODE_NAME, QeelgsNode
from .queries import INTERNAL_ERRORS, QueryCallbacks
from .state_estimate import StateCallbacks
from .validate_action import ValidateCallbacks
from ..engine import ModelError

__all__ = ['DEACTIVATED', 'INACTIVE', 'QeelgsLifecycleNode', 'main']

#: Message of a query refused while the node is inactive.
INACTIVE = 'inactive'
#: Stop reason of the goals a ``deactivate`` ends.
DEACTIVATED = 'deactivated'
#: Longest wait [s] in ``deactivate``/``shutdown`` for running goals to end.
GOAL_STOP_TIMEOUT = 5.0


class QeelgsLifecycleNode(ParameterCallbacks, QueryCallbacks, GoalCheckCallbacks,
                          ExecuteCallbacks, ValidateCallbacks, StateCallbacks,
                          DiagnosticsCallbacks, LifetimeCallbacks, LifecycleNode):
    """
    The qeelgs node as a managed (lifecycle) node; it starts unconfigured.

    Parameters
    ----------
    node_name : str
        Node name (``qeelgs``); the parameter file section must match it.
    **kwargs
        Passed to :class:`rclpy.lifecycle.LifecycleNode`.

    """

    def __init__(self, node_name=NODE_NAME, **kwargs):
        super().__init__(node_name, **kwargs)
        self.init_node_state()
        self._active = False
        self._finalized = False
        self.declare_from_table(tolerant=True)
        for reason in self._declaration_errors.values():
            self.get_logger().error(f'{reason} (declared with its default; configure fails '
                                    'until it is set)')
        # The same interfaces as the plain node, created once.
        QeelgsNode._create_interfaces(self)
        self.get_logger().info('unconfigured: waiting for configure')

    # -- state ------------------------------------------------------------------------

    def inactive_reason(self):
        """Why queries are refused now (None when active)."""
        if self._active:
            return None
        if self._finalized:
            return f'{INACTIVE}: finalized'
        if self._solver is not None:
            return INACTIVE
        if self._configure_error is not None:
            return f'{INACTIVE}: configure failed: {self._configure_error}'
        return f'{INACTIVE}: not configured'

    def lifecycle_state(self):
        """Lifecycle state label for /diagnostics."""
        if self._active:
            return 'active'
        if self._finalized:
            return 'finalized'
        return 'inactive' if self._solver is not None else 'unconfigured'

    # -- transitions ------------------------------------------------------------------

    def on_configure(self, state):
        """Validate the parameters and build the warmed solver; FAILURE keeps it unconfigured."""
        try:
            solver = self.configure_solver()
        except ModelError as error:
            reason = str(error)
        except INTERNAL_ERRORS as error:
            reason = f'internal error: {type(error).__name__}: {error}'
        else:
            self._configure_error = None
            model = solver.model
            self.get_logger().info(
                f'configured: n = {model.state_dim}, m = {model.input_dim}, '
                f'T = {model.horizon!r}, dt = {model.sample_time!r}')
            return super().on_configure(state)
        self._configure_error = reason
        self.get_logger().error(f'configure failed: {reason}')
        self._stats.note(error=f'configure: {reason}')
        self.diagnostics_timer_callback()
        return TransitionCallbackReturn.FAILURE

    def on_activate(self, state):
        """Start answering queries and accepting goals."""
        self._active = True
        self.get_logger().info('active')
        return super().on_activate(state)

    def on_deactivate(self, state):
        """Stop running goals (they end ABORTED) and refuse queries with ``inactive``."""
        self._active = False
        if not self.stop_plans(GOAL_STOP_TIMEOUT, DEACTIVATED):
            self.get_logger().warning('deactivate: a goal did not stop in time')
        self.get_logger().info('inactive')
        return super().on_deactivate(state)

    def on_cleanup(self, state):
        """Release the model, its solver and the state estimate."""
        self.release_solver()
        self.forget_latest_state()
        self.get_logger().info('unconfigured')
        return super().on_cleanup(state)

    def on_shutdown(self, state):
        """Stop running goals and release everything; the node is finalized."""
        self._active = False
        self._finalized = True
        self.stop_plans(GOAL_STOP_TIMEOUT, 'shutdown')
        self.release_solver()
        self.forget_latest_state()
        self.get_logger().info('finalized')
        return super().on_shutdown(state)

    def destroy_node(self):
        """Destroy the action servers, then the node."""
        self.destroy_interfaces()
        return super().destroy_node()


def main(args=None):
    """Run the lifecycle node (see :func:`qeelgs_ros.node.main.lifecycle_main`)."""
    from .main import lifecycle_main
    return lifecycle_main(args)
