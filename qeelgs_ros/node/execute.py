"""
``~/execute_plan``: plan, publish the trajectory, then one command per step on time.

The stream keeps three promises to a controller:

* **one command per step, never late**: row k is due at ``start + k dt`` of
  the node's clock; a row whose time has passed by more than
  ``late_tolerance`` (0: half a step) is skipped and counted, never sent late,
  and no step is ever sent twice;
* **one final command at every end** (success, cancel, preemption, abort,
  shutdown, deactivation: every path that stops a goal ends here), per
  ``final_command``: zeros, the last command again (``hold``) or nothing;
* **limits**: with ``max_command`` every command is clipped to
  ``|u_i| <= max_command[i]``; the result reports the rows clipped and the
  terminal mean shift the clipped commands give through the exact ZOH map.

With ``joints`` set, every plan is also published as a JointTrajectory on
``~/joint_trajectory``, and an early end publishes a one-point trajectory
with the final command, stamped zero ("now").

The feedback modes (``feedback``, ``feedback_discrete``) keep the same
promises; instead of a plan they compute each step's command from the state
of that step with the solver's policy (:mod:`.command_sources`), the state
being the newest estimate on ``~/state`` or, when none new has come or it is
older than ``state_timeout``, its prediction (:class:`~.state_estimate.StatePredictor`).
With ``joints`` each command is also a one-point JointTrajectory ("now").
"""

import threading
import time

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
import numpy as np
from qeelgs_interfaces.action import ExecutePlan
from rcl_interfaces.msg import SetParametersResult
from rclpy.exceptions import ParameterException
from rclpy.parameter import Parameter

from . import conversions
from .command_sources import FeedbackCommands, PlanCommands
from .execution_settings import clip_commands, execution_settings, terminal_shift
from .goals import stop_outcome, STOP_OUTCOMES, terminate
from .parameters import descriptor
from .queries import INTERNAL_ERRORS
from .spinning import GONE, QUERY_LEAD
from .state_estimate import StatePredictor
from ..engine import ModelError
from ..engine.model import request_sample_time
from ..params.table import EXECUTION_PARAMETERS

__all__ = ['ExecuteCallbacks', 'SIM_TIME_POLL']

#: Polling period [s] of the command stream while simulated time is active.
SIM_TIME_POLL = 0.002
#: Execution parameters that take a list: declared with dynamic typing (an empty default
#: would otherwise fix their type to a byte array).
_LIST_PARAMETERS = ('max_command', 'joints')


class _StreamStats:
    """Counters of the command stream for /diagnostics (thread-safe)."""

    def __init__(self):
        self._lock = threading.Lock()
        self.skipped_total = 0
        self.last_steps = 0
        self.last_skipped = 0
        self.last_clipped = 0

    def record(self, steps, skipped, clipped):
        with self._lock:
            self.skipped_total += skipped
            self.last_steps, self.last_skipped, self.last_clipped = steps, skipped, clipped

    def snapshot(self):
        with self._lock:
            return self.skipped_total, self.last_steps, self.last_skipped, self.last_clipped


class ExecuteCallbacks:
    """The ExecutePlan side of :class:`~qeelgs_ros.node.qeelgs_node.QeelgsNode` (a mixin)."""

    # -- parameters --------------------------------------------------------------------

    def declare_execution_parameters(self):
        """
        Declare the execution parameters and check them; register their on-set check.

        Raises
        ------
        ModelError
            When a value given at start-up is refused (the message names it).

        """
        for spec in EXECUTION_PARAMETERS:
            described = descriptor(spec)
            described.dynamic_typing = spec.name in _LIST_PARAMETERS
            try:
                self.declare_parameter(spec.name, spec.default, described)
            except ParameterException as error:
                raise ModelError(spec.name, f'expected a {spec.kind} ({error})') from None
        self._stream_stats = _StreamStats()
        if self._solver is not None:  # else checked when configured (lifecycle)
            self.execution_settings(self._solver.model.input_dim)
        self.add_on_set_parameters_callback(self.execution_parameters_callback)

    def _execution_values(self, overrides=()):
        values = {spec.name: self.get_parameter(spec.name).value for spec in EXECUTION_PARAMETERS}
        for parameter in overrides:
            if parameter.name in values:
                values[parameter.name] = (
                    [] if parameter.type_ == Parameter.Type.NOT_SET else parameter.value)
        return values

    def execution_settings(self, input_dim):
        """Return the current :class:`ExecutionSettings` for ``input_dim`` inputs."""
        return execution_settings(self._execution_values(), input_dim)

    def execution_parameters_callback(self, parameters):
        """On-set callback: refuse execution parameters that do not fit the model."""
        names = {spec.name for spec in EXECUTION_PARAMETERS}
        if not any(parameter.name in names for parameter in parameters):
            return SetParametersResult(successful=True)
        staged = getattr(self, '_staged', None)
        solver = staged.solver if staged is not None else self._solver
        if solver is None:
            return SetParametersResult(successful=True)  # checked when configured
        try:
            execution_settings(self._execution_values(parameters), solver.model.input_dim)
        except ModelError as error:
            self._stats.note(error=f'parameters: {error}')
            return SetParametersResult(successful=False, reason=str(error))
        return SetParametersResult(successful=True)

    # -- goals -------------------------------------------------------------------------

    def execute_plan_callback(self, goal_handle):
        """Execute callback of ``~/execute_plan`` (one goal at a time, newer goals preempt)."""
        return self._execute(self._plan_slot, goal_handle, self._stream)

    def _execute(self, slot, goal_handle, body):
        self._enter()
        try:
            run = slot.run_of(goal_handle)
            with slot.execute_lock:
                return body(goal_handle, run)
        finally:
            slot.release(goal_handle)
            self._leave()

    def _enter(self):
        with self._busy:
            self._busy_count += 1

    def _leave(self):
        with self._busy:
            self._busy_count -= 1
            self._busy.notify_all()

    def _abort(self, goal_handle, result, action, error):
        """Abort a goal whose engine call failed, with the reason; the node keeps serving."""
        if isinstance(error, ModelError):
            result.message = str(error)
        else:
            result.message = f'internal error: {type(error).__name__}: {error}'
            self.get_logger().error(f'{action}: {result.message}')
        self._stats.note(error=f'{action}: {result.message}')
        terminate(goal_handle, 'abort', self.get_logger())
        return result

    def _prepare(self, goal_handle):
        """Return ``(settings, commands)`` of a goal: a :class:`PlanCommands` or a feedback one."""
        solver = self.limited(self._solver)
        model = solver.model
        settings = self.execution_settings(model.input_dim)
        goal = goal_handle.request
        if (goal.mode or conversions.DEFAULT_MODE) in conversions.FEEDBACK_MODES:
            return settings, self._feedback_commands(solver, settings, goal)
        plan = self.plan(solver, conversions.plan_kwargs(goal, model.state_dim))
        commands, clipped = clip_commands(plan.u, settings.max_command)
        expected = plan.shift
        if clipped:
            chain = solver.cache.sampled(plan.horizon, plan.sample_time).chain
            expected = terminal_shift(chain.A_d, chain.B_d, commands, plan.w)
            self.get_logger().warning(
                f'execute_plan: max_command clips {clipped} of {plan.steps} steps; expected '
                f'shift {expected:.6g} instead of {plan.shift:.6g}')
        return settings, PlanCommands(plan, commands, clipped, expected)

    def _feedback_commands(self, solver, settings, goal):
        """Return the commands of a feedback goal: its policy (cached) and state predictor."""
        kwargs = conversions.feedback_kwargs(goal, solver.model.state_dim)
        closed_loop = solver.feedback(**kwargs)
        policy = closed_loop.policy
        if policy is None:
            raise ModelError('mode', 'no feedback policy: '
                                     f'{closed_loop.result.reason or "p1 equals p0"}')
        dt = request_sample_time(solver.model, kwargs['sample_time'])
        chain = solver.cache.sampled(closed_loop.result.horizon, dt).chain
        timeout = int(round(settings.estimate_timeout(policy.sample_time) * 1e9))
        return FeedbackCommands(policy, StatePredictor(chain.A_d, chain.B_d, timeout),
                                lambda: self.latest_state, settings.max_command)

    def _stream(self, goal_handle, run):
        result = ExecutePlan.Result()
        if run.stop_reason is not None:
            return self._finish(goal_handle, run, result, 0)
        try:
            settings, source = self._prepare(goal_handle)
        except (ModelError,) + INTERNAL_ERRORS as error:
            return self._abort(goal_handle, result, 'execute_plan', error)
        dt = source.sample_time
        tolerance = int(round(settings.tolerance(dt) * 1e9))
        # The queries keep clear from the lead before a deadline until the command is out,
        # for a step at most if the stream is stalled.
        lead = int(round(min(QUERY_LEAD, 0.25 * dt) * 1e9))
        hold = min(tolerance, int(round(dt * 1e9)))
        clock = self.get_clock()
        last = None
        skipped = 0
        refused = None
        try:
            with self.deadline_gate.streaming() as gate:
                # Built before the start (a long plan takes a while): step 0 is due then.
                plan_messages = (self._plan_messages(settings, source)
                                 if isinstance(source, PlanCommands) else [])
                start = clock.now()
                self._publish_plan(plan_messages, start)
                for k in range(source.steps + 1):
                    deadline = start.nanoseconds + int(round(k * dt * 1e9))
                    # An open-loop row is known before its time: its message is ready then.
                    ahead = source.ahead(k) if k < source.steps else None
                    message = None if ahead is None else conversions.command_msg(ahead[0])
                    if not self._wait_until(deadline, run, gate, lead, hold):
                        break
                    if k == source.steps:
                        break  # the last row has been held until T
                    now = clock.now().nanoseconds
                    late = now - deadline > tolerance  # its time has passed: never sent late
                    row, fields = ahead if ahead is not None else source.step(
                        k, now, send=not late)
                    if late:
                        gate.passed()
                        skipped += 1
                        continue
                    if message is None:
                        message = conversions.command_msg(row)
                    self._command_pub.publish(message)
                    gate.passed()
                    if settings.joints and source.point_per_step:
                        self._joint_trajectory_pub.publish(conversions.joint_trajectory_msg(
                            row.reshape(1, -1), settings.joints, settings.trajectory_field,
                            0.0))
                    last = row
                    result.steps_published += 1
                    goal_handle.publish_feedback(ExecutePlan.Feedback(
                        step=k, time_from_start=k * dt, command=message.data,
                        steps_skipped=skipped, **fields))
        except ModelError as error:  # a feedback goal without a usable state
            refused = error
        except GONE as error:  # the context went down mid-step
            run.stop('shutdown' if not self.context.ok()
                     else f'internal error: {type(error).__name__}: {error}')
        source.fill(result)
        result.steps_skipped = skipped
        self._stream_stats.record(source.steps, skipped, result.steps_clipped)
        self._stats.count_estimates(result.estimates_predicted, result.estimates_stale)
        if refused is not None:
            self.get_logger().warning(f'execute_plan: aborted: {refused}')
            if not result.steps_published:  # nothing was sent: nothing to stop
                return self._abort(goal_handle, result, 'execute_plan', refused)
            self._stats.note(error=f'execute_plan: {refused}')
            run.stop(str(refused))  # the final command follows, as at any other end
        result.final_command = self._send_final(
            settings, last, source.input_dim,
            early=run.stop_reason is not None or source.point_per_step)
        return self._finish(goal_handle, run, result, source.steps)

    def _plan_messages(self, settings, source):
        """Return ``[(publisher, message)]`` of an open-loop plan: its trajectory messages."""
        messages = []
        if self.publish_on_execute:
            messages.append((self._trajectory_pub, self.trajectory_msg(source.plan)))
        if settings.joints:
            messages.append((self._joint_trajectory_pub, conversions.joint_trajectory_msg(
                source.commands, settings.joints, settings.trajectory_field,
                source.sample_time, final_row=self._final_row(settings, source.commands[-1]))))
        return messages

    def _publish_plan(self, messages, start):
        """Publish the plan's messages; the JointTrajectory stamped with the planned ``start``."""
        for publisher, message in messages:
            if publisher is self._joint_trajectory_pub:
                message.header.stamp = start.to_msg()
            publisher.publish(message)

    @staticmethod
    def _final_row(settings, last):
        """Return the final command after ``last``: zeros, ``last`` itself (hold), or None."""
        if settings.final_command == 'zero':
            return np.zeros(len(last))
        if settings.final_command == 'hold':
            return np.asarray(last, dtype=float)
        return None

    def _send_final(self, settings, last, input_dim, early):
        """
        Publish the final command on ``~/control_command`` (and ``~/joint_trajectory``).

        ``hold`` repeats the last command sent (nothing when none was sent).  An
        early end with ``joints`` set replaces the controller's trajectory by one
        point at ``time_from_start = 0``, stamped zero ("now").  Returns the
        ``final_command`` word of the result ("" when ``hold`` had nothing to repeat
        or the context was already down).
        """
        base = np.zeros(input_dim) if last is None else last
        row = None if settings.final_command == 'hold' and last is None else (
            self._final_row(settings, base))
        if row is None:
            return settings.final_command if settings.final_command == 'none' else ''
        try:
            self._command_pub.publish(conversions.command_msg(row))
            if settings.joints and early:
                self._joint_trajectory_pub.publish(conversions.joint_trajectory_msg(
                    row.reshape(1, -1), settings.joints, settings.trajectory_field, 0.0))
        except GONE as error:  # the context is already down: nobody to tell
            self.get_logger().warning(f'execute_plan: final command not sent: {error}')
            return ''
        return settings.final_command

    def _wait_until(self, deadline, run, gate, lead, hold):
        """
        Wait until ``deadline`` [ns] on the node's clock; False when the goal must stop.

        With system time the wait is one timed wait on the goal's event (a cancel
        or a preemption wakes it at once), and ``gate`` is closed from ``lead``
        [ns] before the deadline to ``hold`` [ns] after it (:class:`DeadlineGate`);
        with simulated time (``use_sim_time``) the clock is polled every
        :data:`SIM_TIME_POLL` seconds.
        """
        clock = self.get_clock()
        announced = False
        while True:
            if run.stop_reason is not None:
                return False
            if not self.context.ok():
                run.stop('shutdown')
                return False
            remaining = deadline - clock.now().nanoseconds
            if remaining <= 0:
                return True
            if clock.ros_time_is_active:
                run.wake.wait(min(remaining * 1e-9, SIM_TIME_POLL))
                continue
            if not announced:
                gate.expect(time.monotonic_ns() + remaining, lead, hold)
                announced = True
            run.wake.wait(remaining * 1e-9)

    def _finish(self, goal_handle, run, result, steps):
        published = result.steps_published
        skipped = f', {result.steps_skipped} skipped (late)' if result.steps_skipped else ''
        if result.estimates_predicted:
            skipped += f', {result.estimates_predicted} states predicted'
            skipped += f' ({result.estimates_stale} stale)' if result.estimates_stale else ''
        reason = run.stop_reason
        if reason is None:
            result.success = True
            result.message = f'published {published} of {steps} steps{skipped}'
            self._stats.note(plan_done=True)
            terminate(goal_handle, 'succeed', self.get_logger())
            return result
        result.success = False
        how, words = stop_outcome(reason)
        result.message = f'{words} after {published} of {steps} steps{skipped}'
        if reason not in STOP_OUTCOMES:
            self.get_logger().error(f'execute_plan: {result.message}')
        terminate(goal_handle, how, self.get_logger())
        return result

    # -- diagnostics -------------------------------------------------------------------

    def diagnostic_status(self):
        """Return the node's status with the stream's figures (WARN when too many were late)."""
        status = super().diagnostic_status()
        total, steps, skipped, clipped = self._stream_stats.snapshot()
        fraction = skipped / steps if steps else 0.0
        limit = self.get_parameter('skipped_warn_fraction').value
        if fraction > limit and status.level == DiagnosticStatus.OK:
            status.level = DiagnosticStatus.WARN
            status.message = (f'the last execution skipped {skipped} of {steps} steps (late), '
                              f'more than skipped_warn_fraction = {limit:g}')
        status.values.extend(KeyValue(key=key, value=str(value)) for key, value in (
            ('steps_skipped', total), ('last_plan_steps', steps),
            ('last_plan_skipped', skipped), ('last_plan_clipped', clipped),
            ('final_command', self.get_parameter('final_command').value)))
        return status
