"""``~/validate``: checks 1-3 of the Monte Carlo validation on the current model, with feedback."""

import math
import time

from qeelgs_interfaces.action import Validate

from . import conversions
from .goals import stop_outcome, terminate
from .queries import INTERNAL_ERRORS
from ..engine import ModelError

__all__ = ['VALIDATE_FEEDBACK_PERIOD', 'ValidateCallbacks']

#: Shortest interval [s] between two Validate feedback messages (the last one always goes).
VALIDATE_FEEDBACK_PERIOD = 0.05


class ValidateCallbacks:
    """The Validate side of :class:`~qeelgs_ros.node.qeelgs_node.QeelgsNode` (a mixin)."""

    def validate_callback(self, goal_handle):
        """Execute callback of ``~/validate`` (one goal at a time, newer goals preempt)."""
        return self._execute(self._validate_slot, goal_handle, self._validation)

    def _validation(self, goal_handle, run):
        result = Validate.Result()
        if run.stop_reason is not None:
            return self._stopped_validation(goal_handle, run, result)
        goal = goal_handle.request
        solver = self._solver
        last = [-math.inf]

        def progress(fraction, estimate, se):
            now = time.monotonic()
            if fraction < 1.0 and now - last[0] < VALIDATE_FEEDBACK_PERIOD:
                return
            last[0] = now
            goal_handle.publish_feedback(Validate.Feedback(
                fraction_done=float(fraction), estimate=float(estimate), se=float(se)))

        def should_stop():
            if not self.context.ok():
                run.stop('shutdown')
            return run.stop_reason is not None

        # Imported on first use: the checks need scipy.stats, which takes a while to import.
        from ..validation import Stopped, validate_quick
        try:
            outcome = validate_quick(
                solver, **conversions.probability_request_kwargs(goal),
                paths=goal.paths or self.validate_paths, seed=goal.seed or self.validate_seed,
                progress=progress, should_stop=should_stop)
        except Stopped:
            return self._stopped_validation(goal_handle, run, result)
        except (ModelError,) + INTERNAL_ERRORS as error:
            return self._abort(goal_handle, result, 'validate', error)
        conversions.fill(result, outcome, skip=('success', 'message'))
        result.success = True
        failed = [name for name, ok in zip(outcome.check_names, outcome.check_passed) if not ok]
        result.message = ('all checks passed' if not failed
                          else f'{len(failed)} of {len(outcome.check_names)} checks failed: '
                               + ', '.join(failed))
        terminate(goal_handle, 'succeed', self.get_logger())
        return result

    def _stopped_validation(self, goal_handle, run, result):
        how, result.message = stop_outcome(run.stop_reason)
        result.success = False
        terminate(goal_handle, how, self.get_logger())
        return result
