"""
Goal callbacks of the two actions: a goal that cannot run is rejected when it arrives.

The checks are the engine's own (the same words as a refused service
request), without computing the plan, the feedback policy or simulating:
probabilities, ``w``, horizon, sample time, mode, plan size (the solver's
``max_plan_steps``), reachability and, for Validate, the number of
paths.  The reason is logged and kept as ``last_error`` of
``/diagnostics``; the goal is answered with ``GoalResponse.REJECT``.
"""

from rclpy.action import GoalResponse

from . import conversions
from .queries import INTERNAL_ERRORS
from ..engine import ModelError
from ..engine.model import request_horizon, request_sample_time, steps_for
from ..engine.solver import MAX_PLAN_VALUES, MODES

__all__ = ['EXECUTE_MODES', 'GoalCheckCallbacks', 'check_plan_goal', 'check_validate_goal']

#: The modes of ExecutePlan: the plan metrics, then the closed-loop modes.
EXECUTE_MODES = MODES + tuple(conversions.FEEDBACK_MODES)


def check_plan_goal(solver, kwargs):
    """
    Raise :class:`ModelError` when an ExecutePlan goal cannot run.

    The goal's plan (or, in a feedback mode, its policy) is not computed: the
    checks are the engine's, and a plan longer than the solver's
    ``max_plan_steps`` is refused by :meth:`Solver.plan` itself, before it
    computes anything.

    Parameters
    ----------
    solver : Solver
        The solver serving the goal, with the node's ``max_plan_steps``.
    kwargs : dict
        :func:`conversions.plan_kwargs` of the goal (any of :data:`EXECUTE_MODES`).

    """
    mode = kwargs['mode']
    if mode not in EXECUTE_MODES:
        raise ModelError('mode', f'must be one of {", ".join(EXECUTE_MODES)}, got {mode!r}')
    kwargs = dict(kwargs, mode=conversions.FEEDBACK_MODES.get(mode, mode))
    model = solver.model
    energy = solver.min_energy(**{key: kwargs[key] for key in
                                  ('p1', 'q1', 'p0', 'q0', 'w', 'horizon')})
    if not energy.feasible:
        raise ModelError('w', energy.reason)
    sample_time = request_sample_time(model, kwargs['sample_time'])
    if sample_time is None:
        raise ModelError('sample_time', 'no sample time is configured; give one')
    field = 'horizon' if kwargs['sample_time'] is None and kwargs['horizon'] else 'sample_time'
    steps = steps_for(request_horizon(model, kwargs['horizon']), sample_time, field)
    if steps > solver.max_plan_steps or steps * model.input_dim > MAX_PLAN_VALUES:
        solver.plan(**kwargs)  # refuses with its own words before computing anything
    if mode in conversions.FEEDBACK_MODES and energy.z_gap == 0.0:
        raise ModelError('p1', 'p1 equals p0: there is nothing to control (no feedback policy)')


def check_validate_goal(solver, goal, default_paths):
    """Raise :class:`ModelError` when ``validate_quick`` would refuse the goal."""
    # Imported on first use, as in the action itself (scipy.stats takes a while).
    from ..validation import MAX_PATHS, prepare
    paths = goal.paths or default_paths
    if not 1 <= paths <= MAX_PATHS:
        raise ModelError('paths', f'must be an integer in [1, {MAX_PATHS}], got {paths!r}')
    prepare(solver, **conversions.probability_request_kwargs(goal))


class GoalCheckCallbacks:
    """The goal callbacks of the qeelgs nodes (a mixin)."""

    def execute_plan_goal_callback(self, goal):
        """Goal callback of ``~/execute_plan``: accept the goal if it can be planned."""
        def check(solver):
            kwargs = conversions.plan_kwargs(goal, solver.model.state_dim)
            check_plan_goal(self.limited(solver), kwargs)
        return self._goal_response('execute_plan', check)

    def validate_goal_callback(self, goal):
        """Goal callback of ``~/validate``: accept the goal if it can be validated."""
        return self._goal_response(
            'validate', lambda solver: check_validate_goal(solver, goal, self.validate_paths))

    def _goal_response(self, action, check):
        reason = self.inactive_reason()
        if reason is None:
            try:
                check(self._solver)
                return GoalResponse.ACCEPT
            except ModelError as error:
                reason = str(error)
            except INTERNAL_ERRORS as error:
                reason = f'internal error: {type(error).__name__}: {error}'
        self.get_logger().warning(f'{action}: goal rejected: {reason}')
        self._stats.note(error=f'{action}: goal rejected: {reason}')
        return GoalResponse.REJECT
