"""
Bad parameter files: exit code 2 and one line naming the file and the reason, never a traceback.

Each file is refused by :func:`read_document` (the one reader of ``qeelgs
--params``) and by the command line with exactly one line on stderr.  The
loader is libyaml's when PyYAML has it; the pure-Python loader it falls back
to must read every number the same way.
"""

import glob
import os
import subprocess
import sys

import pytest
from qeelgs_ros.cli.main import main
from qeelgs_ros.engine import ModelError
from qeelgs_ros.params import parameter_file
from qeelgs_ros.params.parameter_file import (check_parameter_file, MAX_DEPTH, MAX_FILE_BYTES,
                                              rcl_loader, read_document)
from support.paths import CONFIG, ROOT
import yaml

DRONE = os.path.join(CONFIG, 'drone_altitude.yaml')
with open(DRONE, encoding='utf-8') as _stream:
    GOOD = _stream.read()
ODD_NUMBERS_FILE = os.path.join(os.path.dirname(__file__), 'odd_numbers.yaml')


def _flow_nested(levels):
    """Return the drone file with an extra value nested ``levels`` sequences deep."""
    return GOOD + '    extra: ' + '[' * levels + '1' + ']' * levels + '\n'


def _block_nested(levels):
    """Return the drone file with an extra mapping ``levels`` block mappings deep."""
    lines = ''.join('  ' * (index + 2) + f'k{index}:\n' for index in range(levels))
    return GOOD + lines + '  ' * (levels + 2) + 'x: 1\n'


#: name -> (file bytes, words the one line must hold).
BAD_FILES = {
    'latin1_comment': (('# caf\xe9\n' + GOOD).encode('latin-1'),
                       'not UTF-8 text (byte 0xe9 at line 1, column 6)'),
    'latin1_value': (
        GOOD.replace('threshold: 0.0', 'threshold: 0.0  # \xb0C').encode('latin-1'),
        'not UTF-8 text (byte 0xb0 at line 16'),
    'binary': (bytes(range(256)) * 4, 'binary content'),
    'binary_no_nul': (bytes(range(1, 256)) * 4,
                      'not UTF-8 text (byte 0x80 at line 2, column 118)'),
    'nul_byte': (GOOD.encode() + b'\x00\n',
                 'binary content, not YAML text (a NUL byte at line 21)'),
    'utf16': (GOOD.encode('utf-16'), 'is UTF-16 text, not UTF-8; save it as UTF-8'),
    'flow_deep_5000': (_flow_nested(5000).encode(), f'nested deeper than {MAX_DEPTH} levels'),
    'flow_deep_limit': (_flow_nested(MAX_DEPTH).encode(),
                        f'nested deeper than {MAX_DEPTH} levels'),
    'block_deep': (_block_nested(300).encode(), f'nested deeper than {MAX_DEPTH} levels'),
    'empty': (b'', 'is empty (no parameters)'),
    'only_comments': (b'# nothing here\n\n', 'is empty (no parameters)'),
    'syntax': (b'qeelgs: {ros__parameters: [1\n', 'is not valid YAML: '),
    'tab_indent': (b'qeelgs:\n\tros__parameters: {}\n', 'is not valid YAML: '),
    'root_list': (b'[1, 2]\n', 'expected a mapping of node names to ros__parameters'),
    'root_scalar': (b'42\n', 'expected a mapping of node names to ros__parameters'),
    'no_section': (b'other: {ros__parameters: {horizon: 1}}\n', "no section for node 'qeelgs'"),
}


def _write(tmp_path, name, content):
    path = tmp_path / f'{name}.yaml'
    path.write_bytes(content)
    return str(path)


def _refused_in_one_line(capsys, path, *words):
    """Run ``qeelgs energy`` in-process; return its one stderr line (exit 2 checked)."""
    assert main(['energy', '--params', path, '--p1', '0.9']) == 2
    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    assert captured.out == '' and len(lines) == 1, captured.err
    assert captured.err.endswith('\n') and 'Traceback' not in captured.err
    for word in words:
        assert word in lines[0], lines[0]
    return lines[0]


@pytest.mark.parametrize('name', sorted(BAD_FILES))
def test_a_bad_file_is_refused_in_one_line_naming_it(tmp_path, capsys, name):
    content, words = BAD_FILES[name]
    path = _write(tmp_path, name, content)
    line = _refused_in_one_line(capsys, path, path, words)
    assert line.startswith(f'qeelgs energy: error: params: {path}: ')
    with pytest.raises(ModelError) as raised:
        parameter_file.load_parameter_file(path)
    assert raised.value.field == 'params' and path in raised.value.reason


@pytest.mark.parametrize('name', [
    'latin1_comment', 'binary', 'flow_deep_5000', 'block_deep', 'empty', 'syntax', 'root_list'])
def test_the_node_check_refuses_what_the_command_line_refuses(tmp_path, name):
    content, words = BAD_FILES[name]
    path = _write(tmp_path, name, content)
    with pytest.raises(ModelError, match='^params: ') as raised:
        check_parameter_file(path)
    assert words in str(raised.value)


def test_a_good_file_passes_the_node_check():
    check_parameter_file(DRONE)
    check_parameter_file(ODD_NUMBERS_FILE)


def test_nesting_up_to_the_limit_is_read(tmp_path):
    # The root, the node's section and its ros__parameters are 3 levels of the limit.
    path = _write(tmp_path, 'at_limit', _flow_nested(MAX_DEPTH - 3).encode())
    extra = parameter_file.load_parameter_file(path)['extra']
    for _ in range(MAX_DEPTH - 4):
        assert isinstance(extra, list) and len(extra) == 1
        extra = extra[0]
    assert extra == [1]
    over = _write(tmp_path, 'over_limit', _flow_nested(MAX_DEPTH - 2).encode())
    with pytest.raises(ModelError, match=f'nested deeper than {MAX_DEPTH} levels'):
        read_document(over)


def test_a_file_over_the_size_limit_is_refused_before_reading(tmp_path, capsys, monkeypatch):
    path = str(tmp_path / 'huge.yaml')
    with open(path, 'wb') as stream:
        stream.truncate(MAX_FILE_BYTES + 1)  # sparse: no 64 MiB written
    reads = []
    monkeypatch.setattr(parameter_file, '_decode', lambda *args: reads.append(args))
    _refused_in_one_line(capsys, path, path, f'{MAX_FILE_BYTES + 1} bytes, more than the limit '
                                             f'of {MAX_FILE_BYTES} bytes (64 MiB)')
    assert reads == []


def test_a_missing_file_and_a_directory_are_refused(tmp_path, capsys):
    missing = str(tmp_path / 'missing.yaml')
    _refused_in_one_line(capsys, missing, f'params: cannot read {missing}: No such file')
    _refused_in_one_line(capsys, str(tmp_path), f'params: {tmp_path}: is a directory')


@pytest.mark.parametrize('system, message', [
    ('{A: [0, 1, 0], B: [0, 1], Sigma: [1, 0, 0, 1]}',
     'system.A: 3 numbers do not form a square matrix'),
    ('{A: [0, 1, 0, 0], B: [0, 1, 2], Sigma: [1, 0, 0, 1]}',
     'system.B: expected n*m numbers with n = 2, got 3'),
    ('{A: [0, 1, 0, 0], B: [0, 1], Sigma: [1, 0, 0]}',
     'system.Sigma: expected 4 numbers (2x2, row-major), got 3'),
    ('{A: [[0, 1], [0]], B: [0, 1], Sigma: [1, 0, 0, 1]}', 'system.A: expected'),
    ('{A: {a: 1}, B: [0, 1], Sigma: [1, 0, 0, 1]}',
     'system.A: expected a list of numbers, got a mapping (system.A.a)'),
    ('{A: [0, 1, 0, 0], B: [0, 1], Sigma: [1e400, 0, 0, 1]}',
     'system.Sigma: entry 0 is inf; every entry must be finite'),
])
def test_a_matrix_of_the_wrong_size_or_kind_names_its_field(tmp_path, capsys, system, message):
    text = GOOD.replace('    system:\n', f'    system: {system}\n    old_system:\n')
    path = _write(tmp_path, 'matrix', text.encode())
    assert read_document(path)['qeelgs']['ros__parameters']['system']
    line = _refused_in_one_line(capsys, path, message)
    assert line == f'qeelgs energy: error: {message}' or message.endswith('expected')


@pytest.mark.parametrize('scale, field, words', [
    # A huge Sigma: the Gramians themselves overflow.
    ('1e308', 'system.Sigma', 'overflow (Sigma or B M^+ B^T is too large)'),
    # A tiny Sigma: the effort weight M = B^T Sigma^-1 B overflows (not an underflow).
    ('1e-320', 'system.B', 'the effort weight B^T Sigma^-1 B overflows'),
])
def test_overflow_and_underflow_of_sigma_are_named(tmp_path, capsys, scale, field, words):
    text = GOOD.replace('Sigma: [0.25, 0.0,\n              0.0, 0.25]',
                        f'Sigma: [{scale}, 0.0, 0.0, {scale}]')
    path = _write(tmp_path, 'scaled', text.encode())
    line = _refused_in_one_line(capsys, path, f'{field}: ', words)
    assert 'underflow' not in line


def test_the_pure_python_loader_reads_the_same_documents():
    fallback = rcl_loader(yaml.SafeLoader)
    for path in sorted(glob.glob(os.path.join(CONFIG, '*.yaml'))) + [ODD_NUMBERS_FILE]:
        with open(path, encoding='utf-8') as stream:
            text = stream.read()
        fast, slow = read_document(path), yaml.load(text, Loader=fallback)
        assert fast == slow and repr(fast) == repr(slow), path


def test_the_loader_is_libyaml_when_pyyaml_has_it():
    assert parameter_file.USES_LIBYAML == bool(yaml.__with_libyaml__)
    if yaml.__with_libyaml__:
        assert issubclass(parameter_file.RclLoader, yaml.CSafeLoader)


@pytest.mark.parametrize('name', ['latin1_comment', 'binary', 'flow_deep_5000'])
def test_the_command_prints_no_traceback(tmp_path, name):
    path = _write(tmp_path, name, BAD_FILES[name][0])
    done = subprocess.run([sys.executable, '-m', 'qeelgs_ros.cli.main', 'energy', '--params',
                           path, '--p1', '0.9'], capture_output=True, text=True, timeout=300,
                          cwd=ROOT)
    assert done.returncode == 2, done.stderr
    assert done.stderr.startswith(f'qeelgs energy: error: params: {path}: ')
    assert len(done.stderr.splitlines()) == 1 and 'Traceback' not in done.stderr


def _long(tokens, count=70):
    return '[' + ', '.join(tokens[index % len(tokens)] for index in range(count)) + ']'


@pytest.mark.parametrize('body', [
    f"    A: {_long(['0', '1.', '-0', '.5', '1e-3', '+2.5E+1', '7'])}\n",
    f"    A: {_long(['1', '2', '3'])}\n    B: {_long(['0.25', '-1e300', '1e400'])}\n",
    f"    A: [{_long(['1', '2.0'])}, {_long(['3', '4'])}]\n",
    f"    A: {_long(['1', '010', '2'])}\n",  # YAML 1.1 octal: left to the loader
    f"    A: {_long(['1', '1_000', '0x1f', '.inf'])}\n",
    f"    A: {_long(['1', '2'])}  # {_long(['3', '4'])}\n",
    f"    note: \"{_long(['1', '2'])}\"\n    A: {_long(['5', '6'])}\n",
    f"    note: '{_long(['1', '2'])}'\n",
    f"    # {_long(['1', '2'])}\n    A: 1\n",
    f"    A: &a {_long(['1', '2'])}\n    B: *a\n",
    f"    A: {{x: {_long(['1', '2'])}, y: {_long(['3.5', '4'])}}}\n",
    '    A: [' + ',\n        '.join(_long(['1.5', '2'], 10)[1:-1] for _ in range(10)) + ']\n',
])
def test_long_number_lists_read_as_the_plain_loader_reads_them(tmp_path, body):
    text = 'qeelgs:\n  ros__parameters:\n' + body
    path = _write(tmp_path, 'long', text.encode())
    expected = yaml.load(text, Loader=rcl_loader(yaml.SafeLoader))
    document = read_document(path)
    assert document == expected and repr(document) == repr(expected)


def test_a_long_list_as_a_key_or_after_a_tag_is_refused_as_the_loader_does(tmp_path):
    for text in (f"{_long(['1', '2'])}: 1\n", f"a: !!str {_long(['1', '2'])}\n"):
        path = _write(tmp_path, 'key', text.encode())
        try:
            expected = repr(yaml.load(text, Loader=rcl_loader(yaml.SafeLoader)))
        except yaml.YAMLError:
            with pytest.raises(ModelError, match='is not valid YAML'):
                read_document(path)
        else:
            assert repr(read_document(path)) == expected


def test_a_syntax_error_after_a_long_list_names_its_own_line(tmp_path):
    text = 'qeelgs:\n  ros__parameters:\n    A: ' + _long(['1', '2'], 200).replace(
        ', 1, ', ',\n      1, ') + '\n    B: [1\n'
    path = _write(tmp_path, 'late_error', text.encode())
    line = text.count('\n') + 1
    with pytest.raises(ModelError, match=rf'is not valid YAML: .*\(line {line}, '):
        read_document(path)
