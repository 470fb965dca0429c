"""
What ``~/execute_plan`` sends at each step: the rows of a plan, or the feedback policy's commands.

:class:`PlanCommands` (modes ``zoh``, ``discrete``) hands out the rows of
the plan, computed before the stream starts; :class:`FeedbackCommands`
(modes ``feedback``, ``feedback_discrete``) computes each step's command
from the state of that step (:class:`~.state_estimate.StatePredictor`) with
the solver's cached policy, ``U_k = policy.command(k, x_k)``, and reports the
predicted terminal statistic and the success probability under the policy.
Both clip to ``max_command`` and count what they changed.
"""

import math

import numpy as np

from ..engine import ModelError

__all__ = ['FeedbackCommands', 'OPEN_LOOP_FEEDBACK', 'PlanCommands', 'StepCommands']

#: Feedback fields that only the feedback modes fill (NaN in the open-loop modes).
OPEN_LOOP_FEEDBACK = {'y': math.nan, 'success_probability': math.nan,
                      'failure_probability': math.nan}


class StepCommands:
    """
    The length of a stream: ``steps`` commands of ``input_dim`` numbers, one every ``sample_time``.

    ``point_per_step``: each command is also published as a one-point JointTrajectory.
    """

    point_per_step = False

    def __init__(self, steps, sample_time, input_dim):
        self.steps = steps
        self.sample_time = sample_time
        self.input_dim = input_dim

    def ahead(self, k):
        """Return ``(row, feedback fields)`` of step k when known before its time, else None."""
        return None


class PlanCommands(StepCommands):
    """
    The open-loop stream: row k of the plan (clipped) at step k.

    Parameters
    ----------
    plan : PlanResult
    commands : ndarray, shape (steps, m)
        The rows after the ``max_command`` limits.
    clipped : int
        Rows the limits changed.
    expected_shift : float
        Terminal mean shift of the clipped rows (exact ZOH map).

    """

    def __init__(self, plan, commands, clipped, expected_shift):
        super().__init__(plan.steps, plan.sample_time, plan.input_dim)
        self.plan, self.commands = plan, commands
        self.clipped, self.expected_shift = clipped, expected_shift

    def step(self, k, now, send=True):
        """Return ``(row, feedback fields)`` of step k (None when not sent)."""
        return (self.commands[k], OPEN_LOOP_FEEDBACK) if send else (None, None)

    def ahead(self, k):
        """Return ``(row, feedback fields)`` of step k: the plan's row, known in advance."""
        return self.commands[k], OPEN_LOOP_FEEDBACK

    def fill(self, result):
        """Set the result's clipping and shift figures."""
        result.steps_clipped = self.clipped
        result.planned_shift = float(self.plan.shift)
        result.expected_shift = float(self.expected_shift)


class FeedbackCommands(StepCommands):
    """
    The closed-loop stream: ``policy.command(k, x_k)`` (limited) for the state of step k.

    Parameters
    ----------
    policy : FeedbackPolicy
        The solver's cached policy of the goal.
    predictor : StatePredictor
        The state of each step from the estimates on ``~/state``.
    latest : callable
        Returns the newest estimate (:class:`~.state_estimate.LatestEstimate`) or None.
    limits : ndarray, shape (m,), or None
        ``max_command``, handed to the policy (:meth:`FeedbackPolicy.with_max_command`).

    Attributes
    ----------
    clipped, predicted, stale : int
        Published steps whose command the limits changed, whose state was
        predicted, and (of those) whose newest estimate was too old.

    """

    #: Each command is also published as a one-point JointTrajectory ("now").
    point_per_step = True

    def __init__(self, policy, predictor, latest, limits):
        super().__init__(policy.steps, policy.sample_time, policy.directions.shape[1])
        # The limits go to the policy: its multiplier saturates so that the command stays
        # in the box along its direction, the policy whose effect the engine evaluates.
        self.free = policy.with_max_command(None)
        if limits is not None:
            policy = policy.with_max_command(limits)
        self.policy, self.predictor, self.latest, self.limits = policy, predictor, latest, limits
        self.clipped = self.predicted = self.stale = 0

    def step(self, k, now, send=True):
        """
        Return ``(command, feedback fields)`` of step k at time ``now`` [ns].

        The state of the step is taken (or predicted) even when the step is
        not sent (``send=False``: too late; ``(None, None)`` is returned), so
        that the prediction runs on.

        Raises
        ------
        ModelError
            ``state: ...`` when no state estimate has come to start from, or
            when the state (a prediction of an unstable plant) is not finite.

        """
        state, kind = self.predictor.advance(self.latest(), now)
        if not send:
            return None, None
        if not np.isfinite(state).all():  # a prediction beyond the floating-point range
            raise ModelError('state', f'the {kind} state of step {k} is not finite: no command')
        policy = self.policy
        command = policy.command(k, state)
        if policy.max_command is not None:
            self.clipped += bool((command != self.free.command(k, state)).any())
        self.predictor.hold(command)
        self.predicted += kind != 'measured'
        self.stale += kind == 'stale'
        success, failure = policy.success_probability(k, state)
        return command, {'y': float(policy.statistic_at(k, state)),
                         'success_probability': float(success),
                         'failure_probability': float(failure), 'estimate': kind,
                         'state': np.asarray(state, dtype=float).tolist()}

    def fill(self, result):
        """Set the result's clipping and estimate counts (no planned shift: NaN)."""
        result.steps_clipped = self.clipped
        result.planned_shift = result.expected_shift = math.nan
        result.estimates_predicted = self.predicted
        result.estimates_stale = self.stale
