"""
ROS 2 parameter files, read as rcl reads them.

A parameter file is the YAML the node loads with ``--ros-args --params-file``::

    qeelgs:                      # or /**, /qeelgs, /ns/qeelgs
      ros__parameters:
        system: {state_dim: 2, A: [0, 1, 0, 0], B: [0, 1], Sigma: [0.25, 0, 0, 0.25]}
        event: {w: [1, 0], threshold: 0.0}
        initial_state: {x0: [0, 0]}
        horizon: 1.0
        sample_time: 0.1

Numbers follow YAML 1.2 as rcl's parser reads them: ``1e-3``, ``.5`` and
``1.`` are doubles, ``7`` and ``-0`` integers.  Nested keys flatten to dotted
names (``system.A``).  :func:`load_parameter_file` is the reader of the
command line and of the tests; the node's rclpy gets the same values
(:func:`rcl_compatible_copy` only rewrites lists mixing integers and doubles,
which rcl refuses).
"""

import os
import re

import yaml

from .model_parameters import model_from_parameters
from ..engine.model import ModelError

__all__ = ['RclLoader', 'flatten', 'has_mixed_lists', 'load_model', 'load_parameter_file',
           'node_sections', 'rcl_compatible_copy', 'read_document', 'uniform_lists']


class RclLoader(yaml.SafeLoader):
    """SafeLoader with YAML 1.2 floats: ``1e-3``, ``.5`` and ``1.`` are doubles, as in rcl."""


RclLoader.add_implicit_resolver(
    'tag:yaml.org,2002:float',
    re.compile(r'^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)(?:[eE][-+]?[0-9]+)?$'),
    list('-+0123456789.'))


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


def read_document(path):
    """
    Return the YAML document of ``path`` (read with :class:`RclLoader`).

    Raises
    ------
    ModelError
        The file cannot be read or is not YAML (field ``params``).

    """
    try:
        with open(path, encoding='utf-8') as stream:
            return yaml.load(stream, Loader=RclLoader)
    except OSError as error:
        raise ModelError('params', f'cannot read {path}: {error.strerror or error}') from None
    except yaml.YAMLError as error:
        raise ModelError('params', f'{path} is not valid YAML: {error}'.splitlines()[0]) from None


def _rank(key, node_name):
    """How specifically a section key names the node: 0 ``/**``, 1 ``/ns/<node>``, 2 ``<node>``."""
    key = str(key)
    if key in ('/**', '**'):
        return 0
    stripped = key.lstrip('/')
    if stripped == node_name.lstrip('/'):
        return 2
    if stripped.endswith('/' + node_name.lstrip('/')):
        return 1
    return None


def node_sections(document, node_name='qeelgs', path='params'):
    """
    Return the node's flat parameters from a parsed parameter file.

    Sections apply from general to specific: ``/**`` first, then namespaced
    ``/ns/<node>`` keys, then ``<node>`` itself.
    """
    if not isinstance(document, dict):
        raise ModelError('params', f'{path}: expected a mapping of node names to ros__parameters')
    sections = sorted(((rank, key) for key in document
                       if (rank := _rank(key, node_name)) is not None),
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


def load_parameter_file(path, node_name='qeelgs'):
    """
    Read a ROS 2 parameter YAML and return the node's parameters as a flat dict.

    Raises
    ------
    ModelError
        The file cannot be read, is not YAML, or has no section for the node.

    """
    return node_sections(read_document(path), node_name, path)


def load_model(path, node_name='qeelgs'):
    """Read a parameter file and return its validated :class:`~qeelgs_ros.engine.Model`."""
    return model_from_parameters(load_parameter_file(path, node_name))


def _is_number(value):
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def uniform_lists(tree):
    """Return ``tree`` with lists mixing integers and doubles turned into lists of doubles."""
    if isinstance(tree, dict):
        return {key: uniform_lists(value) for key, value in tree.items()}
    if isinstance(tree, list):
        if all(_is_number(v) for v in tree) and any(isinstance(v, float) for v in tree):
            return [float(v) for v in tree]
        return [uniform_lists(v) for v in tree]
    return tree


def has_mixed_lists(tree):
    """Whether a list somewhere in ``tree`` mixes integers and doubles."""
    if isinstance(tree, dict):
        return any(has_mixed_lists(value) for value in tree.values())
    if isinstance(tree, list):
        kinds = {type(v) for v in tree}
        return kinds == {int, float} or any(has_mixed_lists(v) for v in tree)
    return False


def rcl_compatible_copy(path, directory, index=0):
    """
    Return the path of a copy of ``path`` that rcl reads, or None when ``path`` is fine.

    rcl's parser refuses lists such as ``[0.5, 0, 0]`` ("Sequence should be of
    same type"); the copy in ``directory`` (its name starts with ``index``)
    has them as doubles.  An unreadable
    file gives None too: rcl reports it.
    """
    try:
        document = read_document(path)
    except ModelError:
        return None
    if not has_mixed_lists(document):
        return None
    copy = os.path.join(directory, f'{index}_{os.path.basename(path)}')
    with open(copy, 'w', encoding='utf-8') as stream:
        yaml.safe_dump(uniform_lists(document), stream)
    return copy
