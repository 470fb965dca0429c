"""
The ``qeelgs_plant`` node: a simulated plant on the topics of the ``qeelgs`` node.

It reads the model from the same parameter file as the ``qeelgs`` node (the
section of ``plant.model_node``, ``/**`` or ``/ns/qeelgs``), steps the exact
ZOH chain with process noise (:class:`~qeelgs_ros.simulation.plant.ZohPlant`)
on a timer of period ``sample_time / plant.rate_scale``, and publishes the
true state after every step::

    subscribes plant.command_topic  (std_msgs/Float64MultiArray; default qeelgs/control_command)
    publishes  plant.state_topic    (qeelgs_interfaces/StateEstimate; default qeelgs/state)
               ~/status             (diagnostic_msgs/DiagnosticStatus, one per step)

Both topics are reliable, volatile, keep-last 10 (nothing is lost once
matched).  The command applied on a step is the newest one received before
the step.  With ``plant.wait_for_command`` (default) the plant stays at step 0,
publishing x_0 and its status every period, until the first command arrives; its steps then
come half a period after each command of a stream published every period, so
step k + 1 applies command k however the two clocks are phased.
"""

import math

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from qeelgs_interfaces.msg import StateEstimate
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.duration import Duration
from rclpy.exceptions import NameValidationException, ParameterException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray

from .spinning import GONE
from ..engine import ModelError
from ..params.model_parameters import model_from_parameters
from ..params.parameter_file import node_sections, read_document
from ..simulation.plant import ZohPlant

__all__ = ['PLANT_NAME', 'PLANT_PARAMETERS', 'PLANT_QOS', 'PlantNode', 'model_from_files']

#: Default node name.
PLANT_NAME = 'qeelgs_plant'
#: QoS of the state, status and command topics: reliable, volatile, keep-last 10.
PLANT_QOS = QoSProfile(depth=10, history=HistoryPolicy.KEEP_LAST,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
#: The plant's own parameters: name -> (default, description).
PLANT_PARAMETERS = {
    'plant.seed': (0, 'Seed of the process noise and of the initial draw from N(x0, P0).'),
    'plant.state_topic': ('qeelgs/state', 'Topic of the published StateEstimate.'),
    'plant.command_topic': ('qeelgs/control_command', 'Topic of the commands to hold.'),
    'plant.model_node': ('qeelgs', 'Node name whose section of the parameter file is the model.'),
    'plant.rate_scale': (1.0, 'Steps run rate_scale times faster than real time (> 0).'),
    'plant.stop_at_horizon': (True, 'Stop (exit 0) after the step that reaches the horizon.'),
    'plant.wait_for_command': (True, 'Stay at step 0 until the first command arrives.'),
}
#: Shortest step period accepted [s].
MIN_PERIOD = 1e-4
#: Seconds to wait at the horizon for the last messages to be acknowledged.
ACK_TIMEOUT = 10.0


def model_from_files(paths, node_name='qeelgs'):
    """
    Return the model of the node ``node_name`` from ROS 2 parameter files (read in order).

    Files without a section for the node are skipped as long as one has one.

    Raises
    ------
    ModelError
        No file given, a file unreadable or not YAML, no section for the node in
        any of them, or an invalid model (the field is named).

    """
    if not paths:
        raise ModelError('params', 'give the parameter file with --ros-args --params-file FILE')
    params, missing = {}, None
    for path in paths:
        try:
            params.update(node_sections(read_document(path), node_name, path))
        except ModelError as error:
            if 'no section for node' not in error.reason:
                raise
            missing = missing or error
    if not params and missing is not None:
        raise missing
    return model_from_parameters(params)


_TYPE_WORDS = {bool: 'a boolean', int: 'an integer', float: 'a number', str: 'a string'}


def _typed(name, value, default):
    """Return ``value`` with the type of ``default`` (an integer is taken for a double)."""
    kind = type(default)
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if type(value) is not kind:
        raise ModelError(name, f'expected {_TYPE_WORDS[kind]}, got {value!r}')
    return value


def _text(value):
    return repr(float(value))


class PlantNode(Node):
    """
    Step a simulated plant on a timer and publish its true state.

    Parameters
    ----------
    params_files : sequence of str
        The parameter files of the model (those given with ``--params-file``).
    node_name : str
        Node name (``qeelgs_plant``).
    **kwargs
        Passed to :class:`rclpy.node.Node`.

    Raises
    ------
    ModelError
        A plant parameter or the model is invalid (the field is named); the
        node is destroyed before raising.

    Attributes
    ----------
    plant : ZohPlant
        The simulated plant.
    finished : bool
        The horizon was reached with ``plant.stop_at_horizon``.

    """

    def __init__(self, params_files, node_name=PLANT_NAME, **kwargs):
        super().__init__(node_name, **kwargs)
        self.finished = False
        self.horizon_event = None
        self._timer = None
        self._waiting = False
        try:
            self._declare()
            model = model_from_files(params_files, self._values['plant.model_node'])
            self.plant = ZohPlant(model, seed=self._values['plant.seed'])
            self._create_interfaces()
        except ModelError:
            self.destroy_node()
            raise
        self.period = self.plant.sample_time / self._values['plant.rate_scale']
        if not self.period >= MIN_PERIOD:
            self.destroy_node()
            raise ModelError('plant.rate_scale', f'the step period sample_time / rate_scale = '
                             f'{self.period:.3g} s is below {MIN_PERIOD:g} s')
        self._waiting = self._values['plant.wait_for_command']
        if self._waiting:
            self._timer = self.create_timer(self.period, self.idle_timer_callback)
        else:
            self._timer = self.create_timer(self.period, self.step_timer_callback)
        self.publish_state()
        self.get_logger().info(
            f'plant ready: n = {model.state_dim}, m = {model.input_dim}, '
            f'dt = {self.plant.sample_time!r}, {self.plant.steps} steps to the horizon, '
            f'seed = {self._values["plant.seed"]}, state on {self._state_pub.topic_name}, '
            f'commands from {self._command_sub.topic_name}')

    def _declare(self):
        self._values = {}
        for name, (default, description) in PLANT_PARAMETERS.items():
            # Dynamic typing: an integer is accepted for a double; the type is checked here.
            try:
                value = self.declare_parameter(name, default, ParameterDescriptor(
                    description=description, dynamic_typing=True)).value
            except ParameterException as error:
                raise ModelError(name, str(error).split('Reason: ', 1)[-1]) from None
            self._values[name] = _typed(name, value, default)
        if self._values['plant.seed'] < 0:
            raise ModelError('plant.seed', f'must be >= 0, got {self._values["plant.seed"]}')
        scale = self._values['plant.rate_scale']
        if not (math.isfinite(scale) and scale > 0.0):
            raise ModelError('plant.rate_scale', f'must be finite and > 0, got {scale!r}')

    def _create_interfaces(self):
        try:
            self._state_pub = self.create_publisher(
                StateEstimate, self._values['plant.state_topic'], PLANT_QOS)
        except (NameValidationException,) + GONE as error:
            raise ModelError('plant.state_topic', str(error).splitlines()[0]) from None
        self._status_pub = self.create_publisher(DiagnosticStatus, '~/status', PLANT_QOS)
        try:
            self._command_sub = self.create_subscription(
                Float64MultiArray, self._values['plant.command_topic'], self.command_callback,
                PLANT_QOS)
        except (NameValidationException,) + GONE as error:
            raise ModelError('plant.command_topic', str(error).splitlines()[0]) from None

    # -- callbacks -----------------------------------------------------------------------

    def command_callback(self, msg):
        """Hold a new command; refuse (and count) a malformed one, keeping the previous."""
        try:
            self.plant.hold(msg.data)
        except ModelError as error:
            self.get_logger().warning(f'command refused ({self.plant.rejected} so far): {error}',
                                      throttle_duration_sec=1.0)
            return
        if self._waiting:
            self._waiting = False
            # The first step comes half a period after this command, the next ones a period
            # apart: midway between the commands of a stream published every period.
            self.destroy_timer(self._timer)
            self._timer = self.create_timer(0.5 * self.period, self._first_step_callback)

    def idle_timer_callback(self):
        """Publish x_0 and the status again while waiting for the first command."""
        self.publish_state()
        self._status_pub.publish(self.status_msg())

    def _first_step_callback(self):
        self.destroy_timer(self._timer)
        self._timer = self.create_timer(self.period, self.step_timer_callback)
        self.step_timer_callback()

    def step_timer_callback(self):
        """Take one step with the held command; publish the state and the status."""
        if self.finished:
            return
        self.plant.advance()
        self.publish_state()
        self._status_pub.publish(self.status_msg())
        if self.plant.step == self.plant.steps:
            self.horizon_event = (self.plant.event_occurred(), self.plant.event_statistic())
            self.get_logger().info(f'horizon reached: {self.summary()}')
            if self._values['plant.stop_at_horizon']:
                self.destroy_timer(self._timer)
                self._timer = None
                self.finished = True

    def publish_state(self):
        """Publish the true state x_k (covariance empty), stamped now."""
        msg = StateEstimate(mean=self.plant.state.tolist())
        msg.header.stamp = self.get_clock().now().to_msg()
        self._state_pub.publish(msg)

    # -- reports -------------------------------------------------------------------------

    def status_msg(self):
        """
        Return the status of the last step: step, time, energy, command, state, w^T x - a.

        Numbers are ``repr`` of doubles (they parse back bit for bit); ``applied``
        (the command of the last step) and ``state`` (x_k) are comma-separated.
        """
        plant = self.plant
        values = {
            'step': str(plant.step),
            'steps': str(plant.steps),
            'time': _text(plant.time),
            'energy': _text(plant.energy),
            'applied': ','.join(_text(u) for u in (plant.applied if plant.applied is not None
                                                   else ())),
            'state': ','.join(_text(x) for x in plant.state),
            'rejected': str(plant.rejected),
            'event_statistic': _text(plant.event_statistic()),
        }
        level = DiagnosticStatus.WARN if plant.rejected else DiagnosticStatus.OK
        return DiagnosticStatus(
            level=level, name=self.get_fully_qualified_name(), hardware_id='simulated',
            message=f'step {plant.step} of {plant.steps}',
            values=[KeyValue(key=key, value=value) for key, value in values.items()])

    def summary(self):
        """Return one line: steps, energy, refused commands and the event at the horizon."""
        plant = self.plant
        text = (f'{plant.step} steps of {plant.steps}, energy {plant.energy!r}, '
                f'{plant.rejected} commands refused; ')
        if self.horizon_event is None:
            return text + 'horizon not reached'
        occurred, statistic = self.horizon_event
        return text + (f'event w^T x >= a at the horizon: {"occurred" if occurred else "missed"} '
                       f'(w^T x(T) - a = {statistic!r})')

    def wait_for_delivery(self, timeout=ACK_TIMEOUT):
        """Wait until the matched subscribers acknowledged the state and status messages."""
        wait = Duration(seconds=timeout)
        return all(pub.wait_for_all_acked(wait) for pub in (self._state_pub, self._status_pub))
