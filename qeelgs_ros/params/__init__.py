"""Parameters: the one table, the parameter-file reader and the model they build."""

from .model_parameters import (check_plan_steps, model_from_parameters, parameters_from_model,
                               plan_step_limit)
from .parameter_file import load_model, load_parameter_file
from .table import (MODEL_PARAMETER_NAMES, MODEL_PARAMETERS, NODE_PARAMETERS, PARAMETERS,
                    ParameterSpec)

__all__ = ['MODEL_PARAMETER_NAMES', 'MODEL_PARAMETERS', 'NODE_PARAMETERS', 'PARAMETERS',
           'ParameterSpec', 'check_plan_steps', 'load_model', 'load_parameter_file',
           'model_from_parameters', 'parameters_from_model', 'plan_step_limit']
