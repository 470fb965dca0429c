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

The one loader, :class:`RclLoader`, is PyYAML's libyaml-accelerated
``CSafeLoader`` (about five times faster than the pure-Python loader, which is
used only when PyYAML was built without libyaml: :data:`USES_LIBYAML`).  Long
flow lists of plain decimal numbers (the matrices) are read without a YAML
node per number, to the same values and types; anything else in them (``010``,
``1_000``, ``.inf``) leaves the list to the loader.
Before parsing, :func:`read_document` refuses with one line naming the file:
a missing file or a directory, a file larger than :data:`MAX_FILE_BYTES`
(checked with ``os.stat`` before reading), text that is not UTF-8 or holds a
NUL byte (binary content), an empty document, and collections nested deeper
than :data:`MAX_DEPTH` (the loaders recurse once per level).
"""

import os
import re
import secrets
import stat

import yaml

from .model_parameters import model_from_parameters
from ..engine.model import ModelError

__all__ = ['MAX_DEPTH', 'MAX_FILE_BYTES', 'RclLoader', 'USES_LIBYAML', 'check_parameter_file',
           'flatten', 'has_mixed_lists', 'load_model', 'load_parameter_file', 'node_sections',
           'rcl_compatible_copy', 'rcl_loader', 'read_document', 'uniform_lists']

#: Largest parameter file read [bytes] (64 MiB: a dense n = 1000 model takes about 40 MB).
MAX_FILE_BYTES = 64 * 1024 * 1024

#: Deepest nesting of mappings and sequences accepted (a parameter file needs about 6).
MAX_DEPTH = 100

#: Whether :class:`RclLoader` parses with libyaml (PyYAML's C extension).
USES_LIBYAML = bool(getattr(yaml, '__with_libyaml__', False)) and hasattr(yaml, 'CSafeLoader')


#: YAML 1.2 doubles as rcl reads them: ``1e-3``, ``.5``, ``1.``, ``-0.`` (integers stay integers).
_FLOAT = re.compile(r'^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)(?:[eE][-+]?[0-9]+)?$')


def rcl_loader(base):
    """Return a subclass of the safe loader ``base`` that reads numbers as rcl does."""
    loader = type('RclLoader', (base,), {
        '__doc__': 'Safe loader with YAML 1.2 floats: ``1e-3``, ``.5`` and ``1.`` are doubles, '
                   'as in rcl.',
        '__module__': __name__})
    loader.add_implicit_resolver('tag:yaml.org,2002:float', _FLOAT, list('-+0123456789.'))
    return loader


#: The loader of every parameter file: libyaml's parser when PyYAML has it.
RclLoader = rcl_loader(yaml.CSafeLoader if USES_LIBYAML else yaml.SafeLoader)
_DUMPER = yaml.CSafeDumper if USES_LIBYAML else yaml.SafeDumper

_OPENERS = b'[{'
_NOT_BRACKETS = bytes(byte for byte in range(256) if byte not in b'[]{}')
#: The indentation and block indicators that start a line: each nested block level needs one.
_LINE_START = re.compile(rb'\n[ \t?:-]*')
#: A flow sequence of plain decimal numbers only (no nested brackets, quotes or comments).
_NUMBER_LIST = re.compile(r'\[([-+0-9.eE, \t\r\n]*)\]')
_INTEGER = re.compile(r'[-+]?(?:0|[1-9][0-9]*)\Z')
_DECIMAL = re.compile(r'[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][-+]?[0-9]+)?\Z')
#: Shorter number lists are left to the loader: the shortcut pays on long matrices.
_LONG_LIST = 64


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


def _refuse(path, reason):
    return ModelError('params', f'{path}: {reason}')


def _read_bytes(path):
    """Return the bytes of ``path`` after the checks that need no reading (exists, kind, size)."""
    try:
        info = os.stat(path)
    except OSError as error:
        raise ModelError('params', f'cannot read {path}: {error.strerror or error}') from None
    if stat.S_ISDIR(info.st_mode):
        raise _refuse(path, 'is a directory, not a parameter file')
    if info.st_size > MAX_FILE_BYTES:
        raise _refuse(path, f'{info.st_size} bytes, more than the limit of {MAX_FILE_BYTES} '
                            f'bytes ({MAX_FILE_BYTES // 2**20} MiB)')
    try:
        with open(path, 'rb') as stream:
            data = stream.read(MAX_FILE_BYTES + 1)
    except OSError as error:
        raise ModelError('params', f'cannot read {path}: {error.strerror or error}') from None
    if len(data) > MAX_FILE_BYTES:  # grew since os.stat, or a device
        raise _refuse(path, f'more than the limit of {MAX_FILE_BYTES} bytes')
    return data


def _line_of(data, offset):
    return data.count(b'\n', 0, offset) + 1


def _decode(path, data):
    """Return ``data`` as text; binary content and other encodings are refused."""
    if data[:2] in (b'\xff\xfe', b'\xfe\xff'):
        raise _refuse(path, 'is UTF-16 text, not UTF-8; save it as UTF-8')
    nul = data.find(b'\0')
    if nul >= 0:
        raise _refuse(path, f'binary content, not YAML text (a NUL byte at line '
                            f'{_line_of(data, nul)})')
    try:
        return data.decode('utf-8')
    except UnicodeDecodeError as error:
        byte, column = data[error.start], error.start - data.rfind(b'\n', 0, error.start)
        raise _refuse(path, f'not UTF-8 text (byte 0x{byte:02x} at line '
                            f'{_line_of(data, error.start)}, column {column}); '
                            'save it as UTF-8') from None


def _depth_bound(data):
    """Return an upper bound on the nesting depth of ``data``, from brackets and line starts."""
    brackets = depth = 0
    for byte in data.translate(None, _NOT_BRACKETS):  # the brackets alone: few in a matrix file
        depth += 1 if byte in _OPENERS else -1
        brackets = max(brackets, depth)
        if brackets > MAX_DEPTH:
            break
    block = max(map(len, _LINE_START.findall(b'\n' + data)), default=1) - 1
    return brackets + 2 * block + 2


def _check_depth(path, text):
    """Refuse nesting deeper than :data:`MAX_DEPTH`, from the parser's events (no recursion)."""
    depth = 0
    starts = (yaml.SequenceStartEvent, yaml.MappingStartEvent)
    ends = (yaml.SequenceEndEvent, yaml.MappingEndEvent)
    events = yaml.parse(text, Loader=RclLoader)
    try:
        for event in events:
            if isinstance(event, starts):
                depth += 1
                if depth > MAX_DEPTH:
                    raise _refuse(path, f'nested deeper than {MAX_DEPTH} levels (line '
                                        f'{event.start_mark.line + 1})')
            elif isinstance(event, ends):
                depth -= 1
    except yaml.YAMLError as error:
        if 'nesting depth' not in str(error):  # libyaml's own limit, past ours
            raise
        raise _refuse(path, f'nested deeper than {MAX_DEPTH} levels') from None


def _syntax_error(path, error):
    problem = getattr(error, 'problem', None) or str(error).splitlines()[0]
    mark = getattr(error, 'problem_mark', None)
    where = '' if mark is None else f' (line {mark.line + 1}, column {mark.column + 1})'
    return _refuse(path, f'is not valid YAML: {problem}{where}')


def _number_list(body):
    """Return the numbers of a flow list's ``body`` as :class:`RclLoader` reads them, or None."""
    tokens = body.split(',')
    if len(tokens) < _LONG_LIST:
        return None
    values = []
    for token in tokens:
        token = token.strip()
        if _INTEGER.match(token):
            values.append(int(token))
        elif _DECIMAL.match(token) and not token.lstrip('+-').isdigit():  # 010 is octal
            values.append(float(token))
        else:  # an empty item, 1_000, 0x1f, .inf ...: the loader decides
            return None
    return values


def _load_with_number_lists(text):
    """
    Load ``text``, reading its long lists of plain numbers without a YAML node per number.

    Each long list is replaced by a scalar with a tag unique to this call (its
    line breaks kept) and constructed from the numbers read above.  Returns
    None when the shortcut does not apply or a replacement was not used as a
    value (a list inside a comment or a quoted string): then the plain loader
    reads the original text.
    """
    tag = f'!qeelgs-numbers-{secrets.token_hex(8)}'
    lists, used = [], set()

    def replace(match):
        values = _number_list(match.group(1))
        if values is None:
            return match.group()
        lists.append(values)
        return f'{tag} {len(lists) - 1}' + '\n' * match.group().count('\n')

    shortened = _NUMBER_LIST.sub(replace, text)
    if not lists:
        return None

    def construct(loader, node):
        index = int(loader.construct_scalar(node))
        used.add(index)
        return lists[index]

    loader_class = type('NumberListLoader', (RclLoader,), {})
    loader_class.add_constructor(tag, construct)
    try:
        document = yaml.load(shortened, Loader=loader_class)
    except (yaml.YAMLError, ValueError, IndexError):
        return None  # the plain loader reports it with the file's own lines
    return document if len(used) == len(lists) else None


def _load(text):
    """Return the document of ``text`` read by :class:`RclLoader` (long number lists fast)."""
    document = _load_with_number_lists(text)
    if document is None:
        document = yaml.load(text, Loader=RclLoader)
    return document


def read_document(path):
    """
    Return the YAML document of ``path`` (read with :class:`RclLoader`).

    Raises
    ------
    ModelError
        ``params: <path>: <reason>``: the file is missing, a directory, larger
        than :data:`MAX_FILE_BYTES`, not UTF-8 text, empty, nested deeper than
        :data:`MAX_DEPTH`, or not YAML.

    """
    data = _read_bytes(path)
    text = _decode(path, data)
    try:
        if _depth_bound(data) > MAX_DEPTH:
            _check_depth(path, text)
        document = _load(text)
    except yaml.YAMLError as error:
        raise _syntax_error(path, error) from None
    except RecursionError:  # a bound above was too loose: still one line
        raise _refuse(path, f'nested too deeply to read (more than {MAX_DEPTH} levels)') from None
    if document is None:
        raise _refuse(path, 'is empty (no parameters)')
    return document


def check_parameter_file(path):
    """
    Check that ``path`` is a readable parameter file whose root maps node names to sections.

    The node calls it on each ``--params-file`` before rcl reads the files, so
    that it refuses what ``qeelgs --params`` refuses, with the same words.

    Raises
    ------
    ModelError
        As :func:`read_document`, or ``params: <path>: expected a mapping ...``.

    """
    if not isinstance(read_document(path), dict):
        raise _refuse(path, 'expected a mapping of node names to ros__parameters')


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
        yaml.dump(uniform_lists(document), stream, Dumper=_DUMPER)
    return copy
