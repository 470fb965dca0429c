"""
Parameter files for a node started under any name and namespace (the launch files use it).

A shipped parameter file has a section for the default node name
(``qeelgs:``), which rcl matches to ``/qeelgs`` only; a node started as
``/robot1/qeelgs`` or renamed ``other`` would get none of it.
:func:`node_parameter_file` writes the node's section (read as the package
reads it: YAML 1.2 numbers, ``/**`` first, then ``/ns/<name>``, then
``<name>``) to a file keyed ``/**``, which every node reads.  No ROS import.
"""

import os
import tempfile

import yaml

from ..engine import ModelError
from ..params.parameter_file import node_sections, read_document, uniform_lists

__all__ = ['DEFAULT_NODE_NAME', 'node_parameter_file', 'nested']

#: The node name the shipped parameter files are written for.
DEFAULT_NODE_NAME = 'qeelgs'


def nested(flat):
    """Return dotted names as nested mappings: ``{'system.A': x} -> {'system': {'A': x}}``."""
    tree = {}
    for name, value in flat.items():
        *parents, leaf = name.split('.')
        branch = tree
        for key in parents:
            branch = branch.setdefault(key, {})
        branch[leaf] = value
    return tree


def node_parameter_file(path, node_name=DEFAULT_NODE_NAME, directory=None):
    """
    Write the parameters ``path`` gives the node ``node_name`` to a ``/**`` file; return its path.

    Parameters
    ----------
    path : str
        A ROS 2 parameter file with a section for ``node_name``, for
        :data:`DEFAULT_NODE_NAME` or for ``/**``.
    node_name : str
        Name the node is started under (without namespace).
    directory : str, optional
        Where to write (a new temporary file; the system's temporary directory by default).

    Raises
    ------
    ModelError
        The file cannot be read, is not YAML or has no section for the node.

    """
    document = read_document(path)
    try:
        parameters = node_sections(document, node_name, path)
    except ModelError:
        if node_name == DEFAULT_NODE_NAME:
            raise
        parameters = node_sections(document, DEFAULT_NODE_NAME, path)
    handle, copy = tempfile.mkstemp(prefix=f'qeelgs_{node_name}_', suffix='.yaml', dir=directory)
    with os.fdopen(handle, 'w', encoding='utf-8') as stream:
        yaml.safe_dump({'/**': {'ros__parameters': uniform_lists(nested(parameters))}}, stream)
    return copy
