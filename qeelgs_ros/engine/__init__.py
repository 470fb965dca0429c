"""
ROS-free engine of the quantile-energy equality (numpy and scipy only).

Imports nothing from the rest of the package; the node and the command line
depend on it, never the reverse.  The errors are imported with the package;
the model and the solver on first use (``from qeelgs_ros.engine import Solver``),
so that a caller needing only :class:`ModelError` starts without numpy and scipy.
"""

import importlib

from .errors import InputError, ModelError, NumericalLimitError

__all__ = ['GramianCache', 'InputError', 'Model', 'ModelError', 'NumericalLimitError', 'Solver',
           'solver_for']

#: The module of each name imported on first use.
_LAZY = {'GramianCache': 'solver', 'Model': 'model', 'Solver': 'solver', 'solver_for': 'solver'}


def __getattr__(name):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f'module {__name__!r} has no attribute {name!r}')
    value = getattr(importlib.import_module(f'{__name__}.{module}'), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
