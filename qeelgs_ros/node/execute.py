"""``~/execute_plan``: plan, publish the trajectory, then one command per step on time."""

from qeelgs_interfaces.action import ExecutePlan
from rclpy.duration import Duration

from . import conversions
from .goals import stop_outcome, STOP_OUTCOMES, terminate
from .queries import INTERNAL_ERRORS
from .spinning import GONE
from ..engine import ModelError

__all__ = ['ExecuteCallbacks', 'SIM_TIME_POLL']

#: Polling period [s] of the command stream while simulated time is active.
SIM_TIME_POLL = 0.002


class ExecuteCallbacks:
    """The ExecutePlan side of :class:`~qeelgs_ros.node.qeelgs_node.QeelgsNode` (a mixin)."""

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

    def _stream(self, goal_handle, run):
        result = ExecutePlan.Result()
        if run.stop_reason is not None:
            return self._finish(goal_handle, run, result, 0, 0)
        solver = self._solver
        try:
            plan = self.plan(solver, conversions.plan_kwargs(goal_handle.request,
                                                             solver.model.state_dim))
        except (ModelError,) + INTERNAL_ERRORS as error:
            return self._abort(goal_handle, result, 'execute_plan', error)
        if self.publish_on_execute:
            self._trajectory_pub.publish(self.trajectory_msg(plan))
        start = self.get_clock().now()
        published = 0
        try:
            for k in range(plan.steps + 1):
                if not self._wait_until(start, k * plan.sample_time, run):
                    break
                if k == plan.steps:
                    break  # the last row has been held until T
                command = conversions.command_msg(plan.u[k])
                self._command_pub.publish(command)
                published = k + 1
                goal_handle.publish_feedback(ExecutePlan.Feedback(
                    step=k, time_from_start=k * plan.sample_time, command=command.data))
        except GONE as error:  # the context went down mid-step
            run.stop('shutdown' if not self.context.ok()
                     else f'internal error: {type(error).__name__}: {error}')
        return self._finish(goal_handle, run, result, published, plan.steps)

    def _wait_until(self, start, offset, run):
        """
        Wait until ``start + offset`` on the node's clock; False when the goal must stop.

        With system time the wait is one timed wait on the goal's event (a cancel
        or a preemption wakes it at once); with simulated time (``use_sim_time``)
        the clock is polled every :data:`SIM_TIME_POLL` seconds.
        """
        clock = self.get_clock()
        deadline = start + Duration(nanoseconds=int(round(offset * 1e9)))
        while True:
            if run.stop_reason is not None:
                return False
            if not self.context.ok():
                run.stop('shutdown')
                return False
            remaining = (deadline - clock.now()).nanoseconds * 1e-9
            if remaining <= 0.0:
                return True
            if clock.ros_time_is_active:
                remaining = min(remaining, SIM_TIME_POLL)
            run.wake.wait(remaining)

    def _finish(self, goal_handle, run, result, published, steps):
        result.steps_published = published
        reason = run.stop_reason
        if reason is None:
            result.success = True
            result.message = f'published {published} of {steps} steps'
            self._stats.note(plan_done=True)
            terminate(goal_handle, 'succeed', self.get_logger())
            return result
        result.success = False
        how, words = stop_outcome(reason)
        result.message = f'{words} after {published} of {steps} steps'
        if reason not in STOP_OUTCOMES:
            self.get_logger().error(f'execute_plan: {result.message}')
        terminate(goal_handle, how, self.get_logger())
        return result
