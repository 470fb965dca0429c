"""
The ``qeelgs`` ROS 2 node: the engine behind services, topics and actions.

Every answer comes from one :class:`qeelgs_ros.engine.Solver`, the same object
type the offline command line uses, so offline and online numbers agree bit
for bit.  The solver is immutable and is replaced as a whole (one reference
assignment) when the parameters or the state estimate change; a callback
reads ``self._solver`` once and uses that object throughout, so no answer
ever mixes two models.

Interfaces (``~`` is the node's name, ``/qeelgs`` by default)::

    services   ~/compute_min_energy  ~/compute_snr  ~/compute_probability  ~/plan_trajectory
    actions    ~/execute_plan  ~/validate
    publishes  ~/control_trajectory (reliable, transient local, depth 1)
               ~/control_command (std_msgs/Float64MultiArray, one per ZOH step)
               /diagnostics (diagnostic_msgs/DiagnosticArray)
    subscribes ~/state (qeelgs_interfaces/StateEstimate; best effort, depth 1)

This class wires the interfaces; the callbacks live in one module per job
(:mod:`.parameters`, :mod:`.queries`, :mod:`.execute`, :mod:`.validate_action`,
:mod:`.diagnostics`).  The three scalar queries are served by a hidden helper
node (``_<name>_queries``, same namespace, service names under this node's
name) spun by a SingleThreadedExecutor of its own; everything else runs on
the node's MultiThreadedExecutor.  See ``docs/node.md``.
"""

import threading

from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
from qeelgs_interfaces.action import ExecutePlan, Validate
from qeelgs_interfaces.msg import ControlTrajectory, StateEstimate
from qeelgs_interfaces.srv import PlanTrajectory
import rclpy
from rclpy.action import ActionServer, GoalResponse
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.qos import qos_profile_system_default
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory

from .diagnostics import DIAGNOSTIC_NAME, DiagnosticsCallbacks, Stats
from .execute import ExecuteCallbacks
from .goals import GoalSlot
from .parameters import INITIAL_STATE_PARAMETERS, ParameterCallbacks
from .queries import QueryCallbacks, SCALAR_QUERIES
from .spinning import Spinner
from .validate_action import ValidateCallbacks
from ..engine import ModelError

__all__ = ['DIAGNOSTIC_NAME', 'INITIAL_STATE_PARAMETERS', 'NODE_NAME', 'QeelgsNode',
           'SERVICE_QOS', 'Spinner', 'main']

#: Default node name.
NODE_NAME = 'qeelgs'
#: Services keep this many waiting requests: the default depth of 10 drops a burst from
#: several clients.
SERVICE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                         reliability=ReliabilityPolicy.RELIABLE)
_LATCHED = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)
_STATE_QOS = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                        reliability=ReliabilityPolicy.BEST_EFFORT)


class QeelgsNode(ParameterCallbacks, QueryCallbacks, ExecuteCallbacks, ValidateCallbacks,
                 DiagnosticsCallbacks, Node):
    """
    Serve the engine: parameters -> model, services, plans, command stream, diagnostics.

    Spin it with a MultiThreadedExecutor and spin :attr:`query_node` (the helper
    node of ``~/compute_min_energy``, ``~/compute_snr`` and
    ``~/compute_probability``) too, as :func:`qeelgs_ros.node.main.main` does.

    Parameters
    ----------
    node_name : str
        Node name (``qeelgs``); the parameter file section must match it.
    **kwargs
        Passed to :class:`rclpy.node.Node`.

    Raises
    ------
    ModelError
        When the parameters do not form a valid model (the message names the
        parameter and the reason); the node is destroyed before raising.

    """

    def __init__(self, node_name=NODE_NAME, **kwargs):
        super().__init__(node_name, **kwargs)
        self._lock = threading.Lock()
        self._stats = Stats()
        self._staged = None
        self._state_estimate = None
        self._state_generation = 0
        self._snr_cache = (None, None)
        try:
            self._solver = self.declare_from_table()
        except ModelError:
            self.destroy_node()
            raise
        self._create_interfaces()
        model = self._solver.model
        self.get_logger().info(
            f'model ready: n = {model.state_dim}, m = {model.input_dim}, T = {model.horizon!r}, '
            f'dt = {model.sample_time!r}')

    def _create_interfaces(self):
        # Queries read an immutable solver whose Gramian cache is thread-safe: reentrant
        # (the query executor is single-threaded, but any executor may spin query_node).
        self._query_group = ReentrantCallbackGroup()
        # Goal, cancel and result requests of the actions; the goals themselves run as
        # executor tasks outside any group, one at a time per action (GoalSlot).
        self._plan_group = MutuallyExclusiveCallbackGroup()
        self._validate_group = MutuallyExclusiveCallbackGroup()
        # State estimates and diagnostics: short, one at a time.
        self._background_group = MutuallyExclusiveCallbackGroup()

        self._trajectory_pub = self.create_publisher(
            ControlTrajectory, '~/control_trajectory', _LATCHED)
        self._command_pub = self.create_publisher(Float64MultiArray, '~/control_command', 10)
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        # ros2_control: plans as JointTrajectory when `joints` is set; the execution
        # parameters (final command, deadlines, limits, joints) are the stream's own.
        self._joint_trajectory_pub = self.create_publisher(
            JointTrajectory, '~/joint_trajectory', qos_profile_system_default)
        self.declare_execution_parameters()

        # The scalar queries live on a helper node with its own executor (see main()): its
        # wait set is four entities, and the answer is computed in the thread that waited
        # for the request.  Their names are this node's (~/compute_min_energy, ...).
        self.query_node = rclpy.create_node(
            f'_{self.get_name()}_queries', namespace=self.get_namespace(), context=self.context,
            start_parameter_services=False, enable_rosout=False, use_global_arguments=False)
        base = self.get_fully_qualified_name()
        self._query_services = [
            self.query_node.create_service(
                srv_type, f'{base}/{name}', getattr(self, f'{name}_callback'),
                qos_profile=SERVICE_QOS, callback_group=self._query_group)
            for name, (srv_type, _, _) in SCALAR_QUERIES.items()]
        # Plans can be large (up to max_plan_steps rows): on this node's executor, so a big
        # plan never delays the scalar queries.
        self._plan_service = self.create_service(
            PlanTrajectory, '~/plan_trajectory', self.plan_trajectory_callback,
            qos_profile=SERVICE_QOS, callback_group=ReentrantCallbackGroup())

        self._plan_slot = GoalSlot()
        self._validate_slot = GoalSlot()
        self._busy = threading.Condition()
        self._busy_count = 0
        self._execute_server = ActionServer(
            self, ExecutePlan, '~/execute_plan', execute_callback=self.execute_plan_callback,
            goal_callback=lambda goal: GoalResponse.ACCEPT,
            handle_accepted_callback=self._plan_slot.accept,
            cancel_callback=self._plan_slot.cancel, callback_group=self._plan_group)
        self._validate_server = ActionServer(
            self, Validate, '~/validate', execute_callback=self.validate_callback,
            goal_callback=lambda goal: GoalResponse.ACCEPT,
            handle_accepted_callback=self._validate_slot.accept,
            cancel_callback=self._validate_slot.cancel, callback_group=self._validate_group)

        self._state_sub = self.create_subscription(
            StateEstimate, '~/state', self.state_callback, _STATE_QOS,
            callback_group=self._background_group)
        self._diagnostics_timer = self.create_timer(
            self.get_parameter('diagnostics_period').value, self.diagnostics_timer_callback,
            callback_group=self._background_group)
        self.context.on_shutdown(self._on_context_shutdown)

    # -- state estimate ----------------------------------------------------------------

    def state_callback(self, msg):
        """
        Take x0 (and P0, when the covariance is not empty) from a state estimate.

        The new solver keeps the Gramians (same plant).  The estimate outlives
        parameter updates that leave ``initial_state.*`` alone.
        """
        try:
            with self._lock:
                solver = self._solver
                n = solver.model.state_dim
                if len(msg.mean) != n:
                    raise ModelError('mean', f'expected {n} numbers, got {len(msg.mean)}')
                if len(msg.covariance) not in (0, n * n):
                    raise ModelError('covariance', f'expected 0 or {n * n} numbers ({n}x{n} '
                                                   f'row-major), got {len(msg.covariance)}')
                estimate = {'x0': np.asarray(msg.mean, dtype=float)}
                if len(msg.covariance):
                    estimate['P0'] = np.asarray(msg.covariance, dtype=float)
                try:
                    model = solver.model.replace(**estimate)
                except ModelError as error:
                    field = {'initial_state.x0': 'mean',
                             'initial_state.P0': 'covariance'}.get(error.field, error.field)
                    raise ModelError(field, error.reason) from None
                self._solver = solver.with_model(model)
                self._state_estimate = {'x0': model.x0}
                if 'P0' in estimate:
                    self._state_estimate['P0'] = model.P0
                self._state_generation += 1
        except ModelError as error:
            self.get_logger().warning(f'~/state: ignored: {error}', throttle_duration_sec=1.0)
            self._stats.note(error=f'state: {error}')

    # -- shutdown and lifetime ---------------------------------------------------------

    def stop_plans(self, timeout=5.0):
        """Stop every running goal and wait (up to ``timeout`` s) for their callbacks to end."""
        self._on_context_shutdown()
        with self._busy:
            return self._busy.wait_for(lambda: self._busy_count == 0, timeout)

    def _on_context_shutdown(self):
        self._plan_slot.stop_all('shutdown')
        self._validate_slot.stop_all('shutdown')

    def destroy_node(self):
        """
        Destroy the action servers, the helper node of the queries, then this node.

        ``Node.destroy_node`` leaves waitables such as action servers alone; left
        to the garbage collector they could be finalized after the context.
        """
        for name in ('_execute_server', '_validate_server'):
            server = getattr(self, name, None)
            if server is not None:
                server.destroy()
                setattr(self, name, None)
        query_node = getattr(self, 'query_node', None)
        if query_node is not None:
            query_node.destroy_node()
            self.query_node = None
        return super().destroy_node()

    @property
    def solver(self):
        """Solver currently serving (immutable; replaced as a whole on updates)."""
        return self._solver


def main(args=None):
    """Run the node (see :func:`qeelgs_ros.node.main.main`)."""
    from .main import main as run
    return run(args)
