"""The four query services: request -> engine call -> response, refusals as ``success: false``."""

import numpy as np
from qeelgs_interfaces.srv import ComputeMinEnergy, ComputeProbability, ComputeSnr, PlanTrajectory

from . import conversions
from ..engine import ModelError
from ..params.model_parameters import check_plan_steps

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
        """``~/compute_min_energy``: E_min and R_T^2 from p0 to p1."""
        return self._scalar_query('compute_min_energy', request, response)

    def compute_snr_callback(self, request, response):
        """``~/compute_snr``: R_T^2, w^T W_c w, w^T V w and reachability."""
        return self._scalar_query('compute_snr', request, response)

    def compute_probability_callback(self, request, response):
        """``~/compute_probability``: the probabilities an energy budget reaches."""
        return self._scalar_query('compute_probability', request, response)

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

    def plan(self, solver, kwargs):
        """Check the plan's size against ``max_plan_steps``, then plan with the engine."""
        check_plan_steps(solver.model, kwargs['horizon'], kwargs['sample_time'],
                         self.max_plan_steps)
        return solver.plan(**kwargs)

    def trajectory_msg(self, plan):
        """Return ``plan`` as a ControlTrajectory stamped now, in ``frame_id``."""
        return conversions.trajectory_msg(plan, self.get_clock().now().to_msg(), self.frame_id)
