"""
Entry point of the ``qeelgs`` command.

Exit codes: 0 success (an infeasible request is an answer: ``feasible: false``),
1 a check or a call failed, 2 bad input (one line on stderr naming the field).
"""

import argparse
import os
import sys

from . import closed_loop, offline, query, validate
from ..engine import ModelError
from ..engine.threads import use_single_blas_thread


def build_parser():
    """Build the argument parser with every subcommand."""
    parser = argparse.ArgumentParser(
        prog='qeelgs',
        description='Exact control energy to move the probability of a terminal halfspace event '
                    '{w^T x(T) >= a} from p0 to p1 for a linear-Gaussian plant.')
    parent = argparse.ArgumentParser(add_help=False)
    subparsers = parser.add_subparsers(dest='command', metavar='COMMAND', required=True)
    for module in (offline, closed_loop, query, validate):
        module.register(subparsers, parent)
    return parser


def main(argv=None):
    """Run ``qeelgs``; return the exit code."""
    parser = build_parser()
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
