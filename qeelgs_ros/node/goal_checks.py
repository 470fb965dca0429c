"""
Goal callbacks of the two actions: a goal that cannot run is rejected when it arrives.

The checks are the engine's own (the same words as a refused service
request), without computing the plan or simulating: probabilities, ``w``,
horizon, sample time, mode, plan size, reachability and, for Validate, the
number of paths.  The reason is logged and kept as ``last_error`` of
``/diagnostics``; the goal is answered with ``GoalResponse.REJECT``.
"""

from rclpy.action import GoalResponse

from . import conversions
from .queries import INTERNAL_ERRORS
from ..engine import ModelError
from ..engine.model import request_horizon, request_sample_time, steps_for
from ..engine.solver import MODES
from ..params.model_parameters import check_plan_steps

__all__ = ['GoalCheckCallbacks', 'check_plan_goal', 'check_validate_goal']


def check_plan_goal(solver, kwargs, max_plan_steps):
    """
    Raise :class:`ModelError` when :meth:`Solver.plan` would refuse ``kwargs``.

    Parameters
    ----------
    solver : Solver
        The solver serving the goal.
    kwargs : dict
        :func:`conversions.plan_kwargs` of the goal.
    max_plan_steps : int
        The node's limit.

    """
    mode = kwargs['mode']
    if mode not in MODES:
        raise ModelError('mode', f'must be one of {", ".join(MODES)}, got {mode!r}')
    model = solver.model
    check_plan_steps(model, kwargs['horizon'], kwargs['sample_time'], max_plan_steps)
    energy = solver.min_energy(**{key: kwargs[key] for key in
                                  ('p1', 'q1', 'p0', 'q0', 'w', 'horizon')})
    if not energy.feasible:
        raise ModelError('w', energy.reason)
    sample_time = request_sample_time(model, kwargs['sample_time'])
    if sample_time is None:
        raise ModelError('sample_time', 'no sample time is configured; give one')
    field = 'horizon' if kwargs['sample_time'] is None and kwargs['horizon'] else 'sample_time'
    steps_for(request_horizon(model, kwargs['horizon']), sample_time, field)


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
            check_plan_goal(solver, kwargs, self.max_plan_steps)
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
