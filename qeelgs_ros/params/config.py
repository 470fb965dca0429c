"""
ROS 2 parameter files and flat parameter maps <-> :class:`Model`.

A parameter file is the YAML the node loads with ``--ros-args --params-file``::

    qeelgs:                      # or /**, /qeelgs, /ns/qeelgs
      ros__parameters:
        system: {state_dim: 2, A: [0, 1, 0, 0], B: [0, 1], Sigma: [0.25, 0, 0, 0.25]}
        event: {w: [1, 0], threshold: 0.0}
        initial_state: {x0: [0, 0]}
        horizon: 1.0
        sample_time: 0.1

Nested keys flatten to dotted names (``system.A``).  The table
:data:`MODEL_PARAMETERS` is the single description of these parameters: the
node declares its ROS parameters from it and the README lists it.
"""

from typing import Any, Dict, Mapping, NamedTuple

import yaml

from ..engine.model import Model, ModelError


class ParameterSpec(NamedTuple):
    """One model parameter: dotted name, kind ('int', 'double', 'double_array'), default, text."""

    name: str
    kind: str
    default: Any
    description: str
    required: bool = False


MODEL_PARAMETERS = (
    ParameterSpec('system.state_dim', 'int', 0, 'State dimension n (0: inferred from system.A).'),
    ParameterSpec('system.A', 'double_array', [], 'Drift matrix A, n x n row-major [1/s].', True),
    ParameterSpec('system.B', 'double_array', [], 'Input matrix B, n x m row-major.', True),
    ParameterSpec('system.Sigma', 'double_array', [],
                  'Diffusion covariance rate Sigma, n x n row-major, SPD [x^2/s].', True),
    ParameterSpec('system.R', 'double_array', [],
                  'Optional SPD effort weight R, m x m (replaces M = B^T Sigma^-1 B); empty: M.'),
    ParameterSpec('event.w', 'double_array', [], 'Event normal w (n numbers, nonzero).', True),
    ParameterSpec('event.threshold', 'double', 0.0, 'Event level a in {w^T x(T) >= a}.'),
    ParameterSpec('initial_state.x0', 'double_array', [],
                  'Initial mean x0 (n numbers); empty: zeros.'),
    ParameterSpec('initial_state.P0', 'double_array', [],
                  'Optional initial covariance P0, n x n row-major, PSD; '
                  'empty: deterministic x0.'),
    ParameterSpec('horizon', 'double', 1.0, 'Horizon T > 0 [s].', True),
    ParameterSpec('sample_time', 'double', 0.0,
                  'ZOH sample time dt [s], horizon/dt an integer; 0: continuous only.'),
)

MODEL_PARAMETER_NAMES = tuple(spec.name for spec in MODEL_PARAMETERS)


def flatten(tree, prefix=''):
    """Flatten nested dicts to dotted keys: ``{'system': {'A': x}} -> {'system.A': x}``."""
    flat = {}
    for key, value in tree.items():
        name = f'{prefix}{key}'
        if isinstance(value, dict):
            flat.update(flatten(value, f'{name}.'))
        else:
            flat[name] = value
    return flat


def _matches(key, node_name):
    key = str(key)
    if key in ('/**', '**'):
        return 0
    stripped = key.lstrip('/')
    if stripped == node_name.lstrip('/'):
        return 2
    if stripped.endswith('/' + node_name.lstrip('/')):
        return 1
    return None


def load_parameter_file(path, node_name='qeelgs'):
    """
    Read a ROS 2 parameter YAML and return the node's parameters as a flat dict.

    Sections apply from general to specific: ``/**`` first, then namespaced
    ``/ns/<node>`` keys, then ``<node>`` itself.

    Raises
    ------
    ModelError
        The file cannot be read, is not YAML, or has no section for the node.

    """
    try:
        with open(path, encoding='utf-8') as stream:
            document = yaml.safe_load(stream)
    except OSError as error:
        raise ModelError('params', f'cannot read {path}: {error.strerror or error}') from None
    except yaml.YAMLError as error:
        raise ModelError('params', f'{path} is not valid YAML: {error}'.splitlines()[0]) from None
    if not isinstance(document, dict):
        raise ModelError('params', f'{path}: expected a mapping of node names to ros__parameters')
    sections = sorted(((rank, key) for key in document
                       if (rank := _matches(key, node_name)) is not None),
                      key=lambda item: item[0])
    if not sections:
        raise ModelError('params', f'{path}: no section for node {node_name!r} (nor /**)')
    params = {}
    for _, key in sections:
        body = document[key]
        if not isinstance(body, dict) or not isinstance(body.get('ros__parameters'), dict):
            raise ModelError('params', f'{path}: section {key!r} has no ros__parameters mapping')
        params.update(flatten(body['ros__parameters']))
    return params


def _absent(value):
    return value is None or (isinstance(value, (list, tuple)) and len(value) == 0)


def model_from_parameters(params: Mapping[str, Any]) -> Model:
    """
    Build and validate a :class:`Model` from flat parameters (see :data:`MODEL_PARAMETERS`).

    Unknown names are ignored (they belong to the node); empty arrays and a zero
    ``sample_time`` or ``system.state_dim`` mean "not given".
    """
    for spec in MODEL_PARAMETERS:
        if spec.required and _absent(params.get(spec.name)):
            raise ModelError(spec.name, 'is required')
    state_dim = params.get('system.state_dim') or None
    A = params['system.A']
    nested = isinstance(A, (list, tuple)) and A and isinstance(A[0], (list, tuple))
    if state_dim is None and nested:
        state_dim = len(A)
    sample_time = params.get('sample_time')
    return Model.create(
        A=A, B=params['system.B'], Sigma=params['system.Sigma'],
        R=None if _absent(params.get('system.R')) else params['system.R'],
        horizon=params['horizon'], w=params['event.w'],
        threshold=params.get('event.threshold', 0.0),
        x0=None if _absent(params.get('initial_state.x0')) else params['initial_state.x0'],
        P0=None if _absent(params.get('initial_state.P0')) else params['initial_state.P0'],
        sample_time=None if sample_time in (None, 0, 0.0) else sample_time,
        state_dim=state_dim)


def parameters_from_model(model: Model) -> Dict[str, Any]:
    """Return the flat parameters that rebuild ``model`` (see :func:`model_from_parameters`)."""
    def flat(matrix):
        return [] if matrix is None else [float(x) for x in matrix.ravel()]
    return {
        'system.state_dim': model.state_dim,
        'system.A': flat(model.A),
        'system.B': flat(model.B),
        'system.Sigma': flat(model.Sigma),
        'system.R': flat(model.R),
        'event.w': flat(model.w),
        'event.threshold': float(model.threshold),
        'initial_state.x0': flat(model.x0),
        'initial_state.P0': flat(model.P0),
        'horizon': float(model.horizon),
        'sample_time': 0.0 if model.sample_time is None else float(model.sample_time),
    }


def load_model(path, node_name='qeelgs'):
    """Read a parameter file and return its validated :class:`Model`."""
    return model_from_parameters(load_parameter_file(path, node_name))
