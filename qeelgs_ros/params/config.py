"""Former home of the parameter reader: the names, re-exported from their modules."""

from .model_parameters import model_from_parameters, parameters_from_model
from .parameter_file import flatten, load_model, load_parameter_file
from .table import MODEL_PARAMETER_NAMES, MODEL_PARAMETERS, ParameterSpec

__all__ = ['MODEL_PARAMETER_NAMES', 'MODEL_PARAMETERS', 'ParameterSpec', 'flatten', 'load_model',
           'load_parameter_file', 'model_from_parameters', 'parameters_from_model']
