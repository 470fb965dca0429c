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
               ~/compute_tradeoff
    actions    ~/execute_plan  ~/validate
    publishes  ~/control_trajectory (reliable, transient local, depth 1)
               ~/control_command (std_msgs/Float64MultiArray, one per ZOH step)
               /diagnostics (diagnostic_msgs/DiagnosticArray)
    subscribes ~/state (qeelgs_interfaces/StateEstimate; reliable, keep last 10, and a
               best-effort twin for best-effort publishers)

This class wires the interfaces; the callbacks live in one module per job
(:mod:`.parameters`, :mod:`.queries`, :mod:`.goal_checks`, :mod:`.execute`,
:mod:`.validate_action`, :mod:`.state_estimate`, :mod:`.diagnostics`).  All of
them are this node's own; the three scalar queries are in
:attr:`QeelgsNode.query_group`, which a :class:`~.spinning.GroupExecutor` in a
thread of its own serves, everything else runs on the node's
MultiThreadedExecutor (see :func:`qeelgs_ros.node.main.run` and ``docs/node.md``).
"""

from diagnostic_msgs.msg import DiagnosticArray
from qeelgs_interfaces.action import ExecutePlan, Validate
from qeelgs_interfaces.msg import ControlTrajectory, StateEstimate
from qeelgs_interfaces.srv import ComputeTradeoff, PlanTrajectory
from rclpy.action import ActionServer
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.qos import qos_profile_system_default
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory

from .diagnostics import DiagnosticsCallbacks
from .execute import ExecuteCallbacks
from .goal_checks import GoalCheckCallbacks
from .goals import GoalSlot
from .lifetime import LifetimeCallbacks
from .parameters import INITIAL_STATE_PARAMETERS, ParameterCallbacks
from .queries import QueryCallbacks, SCALAR_QUERIES
from .spinning import DeadlineGate, Spinner, ThreadCallbackGroup
from .state_estimate import STATE_BEST_EFFORT_QOS, STATE_QOS, StateCallbacks
from .validate_action import ValidateCallbacks
from ..engine import ModelError

__all__ = ['INITIAL_STATE_PARAMETERS', 'NODE_NAME', 'QeelgsNode', 'SERVICE_QOS', 'Spinner',
           'main']

#: Default node name.
NODE_NAME = 'qeelgs'
#: Services keep this many waiting requests: the default depth of 10 drops a burst from
#: several clients.
SERVICE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                         reliability=ReliabilityPolicy.RELIABLE)
_LATCHED = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


class QeelgsNode(ParameterCallbacks, QueryCallbacks, GoalCheckCallbacks, ExecuteCallbacks,
                 ValidateCallbacks, StateCallbacks, DiagnosticsCallbacks, LifetimeCallbacks, Node):
    """
    Serve the engine: parameters -> model, services, plans, command stream, diagnostics.

    Spin it with a MultiThreadedExecutor and serve :attr:`query_group` (the
    services ``~/compute_min_energy``, ``~/compute_snr`` and
    ``~/compute_probability``) with a :class:`~.spinning.GroupExecutor`, as
    :func:`qeelgs_ros.node.main.run` does.

    Parameters
    ----------
    node_name : str
        Node name (``qeelgs``); the parameter file section must match it.
    **kwargs
        Passed to :class:`rclpy.node.Node`; ``allow_undeclared_parameters`` is
        True unless given, so that a run-time schedule may name new segments
        (the on-set callback refuses every other name it does not know).

    Raises
    ------
    ModelError
        When the parameters do not form a valid model (the message names the
        parameter and the reason); the node is destroyed before raising.

    """

    def __init__(self, node_name=NODE_NAME, **kwargs):
        kwargs.setdefault('allow_undeclared_parameters', True)
        super().__init__(node_name, **kwargs)
        self.init_node_state()
        try:
            self.declare_from_table()
            self.configure_solver()
        except ModelError:
            self.destroy_node()
            raise
        self._create_interfaces()
        model = self._solver.model
        self.get_logger().info(
            f'model ready: n = {model.state_dim}, m = {model.input_dim}, T = {model.horizon!r}, '
            f'dt = {model.sample_time!r}')

    def _create_interfaces(self):
        # The scalar queries read an immutable solver whose Gramian cache is thread-safe.
        # Their group is served by a GroupExecutor of its own (a wait set of four entities,
        # the answer computed in the thread that waited for the request).
        self.query_group = ThreadCallbackGroup()
        # Closed by the command stream around each deadline; the query thread waits at it.
        self.deadline_gate = DeadlineGate()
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

        self._query_services = [
            self.create_service(srv_type, f'~/{name}', getattr(self, f'{name}_callback'),
                                qos_profile=SERVICE_QOS, callback_group=self.query_group)
            for name, (srv_type, _, _) in SCALAR_QUERIES.items()]
        # Plans can be large (up to max_plan_steps rows) and a trade-off takes seconds the
        # first time: on the node's executor, so neither delays the scalar queries.
        self._plan_service = self.create_service(
            PlanTrajectory, '~/plan_trajectory', self.plan_trajectory_callback,
            qos_profile=SERVICE_QOS, callback_group=ReentrantCallbackGroup())
        self._tradeoff_service = self.create_service(
            ComputeTradeoff, '~/compute_tradeoff', self.compute_tradeoff_callback,
            qos_profile=SERVICE_QOS, callback_group=ReentrantCallbackGroup())

        self._plan_slot = GoalSlot()
        self._validate_slot = GoalSlot()
        self._execute_server = ActionServer(
            self, ExecutePlan, '~/execute_plan', execute_callback=self.execute_plan_callback,
            goal_callback=self.execute_plan_goal_callback,
            handle_accepted_callback=self._plan_slot.accept,
            cancel_callback=self._plan_slot.cancel, callback_group=self._plan_group)
        self._validate_server = ActionServer(
            self, Validate, '~/validate', execute_callback=self.validate_callback,
            goal_callback=self.validate_goal_callback,
            handle_accepted_callback=self._validate_slot.accept,
            cancel_callback=self._validate_slot.cancel, callback_group=self._validate_group)

        self.forget_latest_state()
        self._state_subs = [self.create_subscription(
            StateEstimate, '~/state', self.state_info_callback, qos,
            callback_group=self._background_group)
            for qos in (STATE_QOS, STATE_BEST_EFFORT_QOS)]
        self._diagnostics_timer = self.create_timer(
            self.get_parameter('diagnostics_period').value, self.diagnostics_timer_callback,
            callback_group=self._background_group)
        self.context.on_shutdown(self._on_context_shutdown)

    def destroy_node(self):
        """Destroy the action servers, then the node."""
        self.destroy_interfaces()
        return super().destroy_node()


def main(args=None):
    """Run the node (see :func:`qeelgs_ros.node.main.main`)."""
    from .main import main as run
    return run(args)
