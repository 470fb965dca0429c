"""
ROS-free engine of the quantile-energy equality (numpy and scipy only).

Imports nothing from the rest of the package; the node and the command line
depend on it, never the reverse.
"""

from .model import Model, ModelError
from .solver import GramianCache, Solver, solver_for

__all__ = ['GramianCache', 'Model', 'ModelError', 'Solver', 'solver_for']
