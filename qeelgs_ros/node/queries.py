"""
The query services: request -> engine call -> response, refusals as ``success: false``.

``~/compute_min_energy`` with ``feedback: true`` adds the closed-loop figures
of :meth:`Solver.feedback`; ``~/compute_tradeoff`` is :meth:`Solver.tradeoff`.
Plans are computed by a solver that carries the node's ``max_plan_steps``, so
a refused plan has the solver's own message.
"""

import numpy as np
from qeelgs_interfaces.srv import (ComputeMinEnergy, ComputeProbability, ComputeSnr,
                                   ComputeTradeoff, PlanTrajectory)

from . import conversions
from ..engine import ModelError
from ..engine.results import FEEDBACK_ABSENT

__all__ = ['INTERNAL_ERRORS', 'QueryCallbacks', 'SCALAR_QUERIES']

#: What an engine call can raise besides ModelError (a bug, reported as an internal error).
INTERNAL_ERRORS = (ArithmeticError, np.linalg.LinAlgError, MemoryError, TypeError, ValueError,
                   IndexError, KeyError)

#: Scalar queries: service type, name, request -> kwargs, solver method.
SCALAR_QUERIES = {
    'compute_min_energy': (ComputeMinEnergy, conversions.energy_kwargs, 'min_energy'),
    'compute_snr': (ComputeSnr, conversions.snr_kwargs, 'snr'),
    'compute_probability': (ComputeProbability, conversions.probability_kwargs,
                            'probability_at_energy'),
}


class QueryCallbacks:
    """The service side of :class:`~qeelgs_ros.node.qeelgs_node.QeelgsNode` (a mixin)."""

    def inactive_reason(self):
        """Why the node does not answer now (None: it does; the lifecycle node overrides it)."""
        return None

    def _answer(self, service, response_type, compute):
        inactive = self.inactive_reason()
        if inactive is not None:
            return conversions.failure(response_type, inactive)
        solver = self._solver
        try:
            response = compute(solver)
        except ModelError as error:
            message = str(error)
            self.get_logger().warning(f'{service}: refused: {message}', throttle_duration_sec=1.0)
            self._stats.count(error=f'{service}: {message}')
            return conversions.failure(response_type, message)
        except INTERNAL_ERRORS as error:
            message = f'internal error: {type(error).__name__}: {error}'
            self.get_logger().error(f'{service}: {message}')
            self._stats.count(error=f'{service}: {message}', internal=True)
            return conversions.failure(response_type, message)
        self._stats.count()
        return response

    def _scalar_query(self, service, request, response):
        srv_type, to_kwargs, method = SCALAR_QUERIES[service]

        def compute(solver):
            kwargs = to_kwargs(request, solver.model.state_dim)
            return conversions.success(response, getattr(solver, method)(**kwargs))
        return self._answer(service, srv_type.Response, compute)

    def compute_min_energy_callback(self, request, response):
        """``~/compute_min_energy``: E_min and R_T^2 (``feedback``: the closed loop's too)."""
        if not request.feedback:
            return self._scalar_query('compute_min_energy', request, response)

        def compute(solver):
            kwargs = conversions.energy_kwargs(request, solver.model.state_dim)
            conversions.success(response, solver.min_energy(**kwargs))
            try:
                closed_loop = solver.feedback(**kwargs)
            except ModelError as error:
                # The open-loop answer stands; the message says why the closed loop is absent.
                response.message = f'{FEEDBACK_ABSENT}: {error}'
                return response
            return conversions.fill_feedback(response, closed_loop.result)
        return self._answer('compute_min_energy', ComputeMinEnergy.Response, compute)

    def compute_snr_callback(self, request, response):
        """``~/compute_snr``: R_T^2, w^T W_c w, w^T V w and reachability."""
        return self._scalar_query('compute_snr', request, response)

    def compute_probability_callback(self, request, response):
        """``~/compute_probability``: the probabilities an energy budget reaches."""
        return self._scalar_query('compute_probability', request, response)

    def compute_tradeoff_callback(self, request, response):
        """``~/compute_tradeoff``: open-loop and feedback energies of many targets (or budgets)."""
        def compute(solver):
            result = solver.tradeoff(**conversions.tradeoff_kwargs(request,
                                                                   solver.model.state_dim))
            return conversions.success(response, result)
        return self._answer('compute_tradeoff', ComputeTradeoff.Response, compute)

    def plan_trajectory_callback(self, request, response):
        """``~/plan_trajectory``: the optimal ZOH sequence (published when asked)."""
        def compute(solver):
            plan = self.plan(solver, conversions.plan_kwargs(request, solver.model.state_dim))
            response.trajectory = self.trajectory_msg(plan)
            if request.publish:
                self._trajectory_pub.publish(response.trajectory)
            response.success = True
            response.message = conversions.OK
            return response
        return self._answer('plan_trajectory', PlanTrajectory.Response, compute)

    def limited(self, solver):
        """Return ``solver`` with the node's ``max_plan_steps`` (itself when it has it already)."""
        if solver.max_plan_steps == self.max_plan_steps:
            return solver
        return solver.with_max_plan_steps(self.max_plan_steps)

    def plan(self, solver, kwargs):
        """Plan with the engine, within the node's ``max_plan_steps`` (the solver refuses more)."""
        return self.limited(solver).plan(**kwargs)

    def trajectory_msg(self, plan):
        """Return ``plan`` as a ControlTrajectory stamped now, in ``frame_id``."""
        return conversions.trajectory_msg(plan, self.get_clock().now().to_msg(), self.frame_id)
