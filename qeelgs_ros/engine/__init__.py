"""
ROS-free engine of the quantile-energy equality (numpy and scipy only).

Imports nothing from the rest of the package; the node and the command line
depend on it, never the reverse.
"""

from .errors import InputError, ModelError, NumericalLimitError
from .model import Model
from .solver import GramianCache, Solver, solver_for

__all__ = ['GramianCache', 'InputError', 'Model', 'ModelError', 'NumericalLimitError', 'Solver',
           'solver_for']
