#!/usr/bin/env python3
"""
Point the ROS wheels' CMake export files at this machine's Python.

The ROS 2 wheels from PyPI were built with the manylinux interpreter in
``/opt/python/cp311-cp311``; their exported ``*__rosidl_generator_pyExport.cmake``
files keep that prefix in INTERFACE_INCLUDE_DIRECTORIES (Python headers and the
NumPy C headers).  CMake rejects imported targets whose include directories do
not exist, so building our own interfaces fails until these references are
rewritten to the interpreter of the virtual environment.

Usage (with the venv's interpreter, so that ``sysconfig`` describes it)::

    .venv/bin/python scripts/fix_cmake_paths.py [VENV_PREFIX]

VENV_PREFIX defaults to ``sys.prefix``.  The script is idempotent: a file that
no longer mentions the foreign prefix is left untouched, so running it again
does nothing.
"""

import os
import re
import sys
import sysconfig

# The prefix of the interpreter that built the wheels, e.g. /opt/python/cp311-cp311,
# optionally followed by a path below it (up to a CMake list separator, quote,
# whitespace or parenthesis).
FOREIGN = re.compile(r'/opt/python/cp3\d+-cp3\d+t?(?P<rest>(?:/[^;"\'\s()]*)?)')


def numpy_include():
    """Return the NumPy C header directory of this interpreter."""
    try:
        import numpy
        return numpy.get_include()
    except ImportError:
        return os.path.join(sysconfig.get_paths()['purelib'], 'numpy', '_core', 'include')


def replacement_table(prefix):
    """Map path suffixes below the foreign prefix to local paths, longest first."""
    paths = sysconfig.get_paths()
    ver = sysconfig.get_python_version()  # e.g. '3.11'
    libdir = sysconfig.get_config_var('LIBDIR') or os.path.join(sys.base_prefix, 'lib')
    site = f'/lib/python{ver}/site-packages'
    table = [
        # NumPy headers live in the venv's site-packages.
        (site + '/numpy/_core/include', numpy_include()),
        (site + '/numpy/core/include', numpy_include()),
        (site, paths['purelib']),
        # Python headers, stdlib and libpython belong to the base interpreter.
        (f'/include/python{ver}', paths['include']),
        (f'/lib/python{ver}', paths['stdlib']),
        (f'/lib/libpython{ver}', os.path.join(libdir, f'libpython{ver}')),
        (f'/bin/python{ver}', sys.executable),
        ('/bin/python3', sys.executable),
        ('/bin/python', sys.executable),
        # Anything else below the old prefix (e.g. lib/*.so of the ROS packages):
        # the same path inside the venv.
        ('', prefix),
    ]
    return sorted(table, key=lambda item: len(item[0]), reverse=True)


def rewrite(text, table):
    """Return text with every foreign path replaced by its local equivalent."""
    def sub(match):
        rest = match.group('rest')
        for old, new in table:  # the '' entry matches whatever is left
            # Match whole path components ('.so' suffixes count as one).
            if rest.startswith(old) and rest[len(old):len(old) + 1] in ('', '/', '.'):
                return new + rest[len(old):]
        return match.group(0)

    return FOREIGN.sub(sub, text)


def cmake_files(prefix):
    """Yield the CMake files below the prefix (share/ and lib/ hold the exports)."""
    for top in ('share', 'lib'):
        for root, _dirs, files in os.walk(os.path.join(prefix, top)):
            for name in files:
                if name.endswith('.cmake'):
                    yield os.path.join(root, name)


def main(argv):
    """Rewrite the CMake files of the venv given in argv[1] (default: sys.prefix)."""
    prefix = os.path.abspath(argv[1] if len(argv) > 1 else sys.prefix)
    table = replacement_table(prefix)
    changed = 0
    for path in cmake_files(prefix):
        with open(path, encoding='utf-8', errors='surrogateescape') as f:
            text = f.read()
        if not FOREIGN.search(text):
            continue  # already fixed, or never affected
        new = rewrite(text, table)
        with open(path, 'w', encoding='utf-8', errors='surrogateescape') as f:
            f.write(new)
        changed += 1
        print(f'fixed {os.path.relpath(path, prefix)}')
    # Warn about rewritten include directories that do not exist here.
    for _old, new in table:
        if new.endswith('include') and not os.path.isdir(new):
            print(f'warning: {new} does not exist', file=sys.stderr)
    print(f'fix_cmake_paths: {changed} file(s) rewritten under {prefix}')
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv))
