"""
Entry point of the ``qeelgs`` command.

Exit codes: 0 success (an infeasible request is an answer: ``feasible: false``),
1 a check or a call failed, 2 bad input (one line on stderr naming the field).

Only the module of the subcommand a command line names is imported (an
``energy`` query loads neither the validation checks nor ROS); ``qeelgs
--help``, a missing or unknown command get the parser of every subcommand.
"""

import argparse
import importlib
import os
import sys

from ..engine.errors import ModelError
from ..engine.threads import single_blas_thread_at_load, use_single_blas_thread

__all__ = ['build_parser', 'COMMAND_MODULES', 'main']

#: The module of :mod:`qeelgs_ros.cli` that registers each subcommand.
COMMAND_MODULES = {
    'energy': 'offline', 'snr': 'offline', 'probability': 'offline', 'plan': 'offline',
    'policy': 'closed_loop', 'tradeoff': 'closed_loop',
    'query': 'query',
    'validate': 'validate',
}
#: Every subcommand module, in the order of ``qeelgs --help``.
_MODULES = ('offline', 'closed_loop', 'query', 'validate')


def build_parser(command=None):
    """
    Build the argument parser: with every subcommand, or only with the module of ``command``.

    Parameters
    ----------
    command : str, optional
        A subcommand name; None (or a name that is not one) registers every subcommand.

    """
    parser = argparse.ArgumentParser(
        prog='qeelgs',
        description='Exact control energy to move the probability of a terminal halfspace event '
                    '{w^T x(T) >= a} from p0 to p1 for a linear-Gaussian plant.')
    parent = argparse.ArgumentParser(add_help=False)
    subparsers = parser.add_subparsers(dest='command', metavar='COMMAND', required=True)
    names = (COMMAND_MODULES[command],) if command in COMMAND_MODULES else _MODULES
    for name in names:
        importlib.import_module(f'{__package__}.{name}').register(subparsers, parent)
    return parser


def main(argv=None):
    """Run ``qeelgs``; return the exit code."""
    # Before the subcommand's module loads numpy: no BLAS worker threads to start.
    single_blas_thread_at_load()
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(argv[0] if argv else None)
    args = parser.parse_args(argv)
    use_single_blas_thread()
    try:
        return args.handler(args)
    except ModelError as error:
        sys.stderr.write(f'qeelgs {args.command}: error: {error}\n')
        return 2
    except KeyboardInterrupt:
        sys.stderr.write(f'qeelgs {args.command}: interrupted\n')
        return 130
    except BrokenPipeError:
        # The reader has gone (`qeelgs ... | head`): stop quietly; what is left to flush at
        # exit goes nowhere.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0


if __name__ == '__main__':
    sys.exit(main())
