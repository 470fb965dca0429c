"""Command-line options shared by the offline subcommands and ``qeelgs query``."""

import argparse
import math


def vector(text):
    """Parse ``a,b,...`` into a list of floats (argparse type)."""
    try:
        values = [float(item) for item in text.replace(' ', '').split(',') if item != '']
    except ValueError:
        raise argparse.ArgumentTypeError(
            f'expected comma-separated numbers, got {text!r}') from None
    if not values:
        raise argparse.ArgumentTypeError('expected at least one number')
    return values


def number(text):
    """Parse a finite float (argparse type); NaN and inf are refused here already."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected a number, got {text!r}') from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f'expected a finite number, got {text!r}')
    return value


def add_target(parser, required=True):
    """``--p1 P | --q1 Q``: the target probability or its complement."""
    group = parser.add_mutually_exclusive_group(required=required)
    group.add_argument('--p1', type=number, help='target probability of {w^T x(T) >= threshold}')
    group.add_argument('--q1', type=number, help='target complement 1 - p1 (tail-accurate)')


def add_baseline(parser):
    """``[--p0 P | --q0 Q]``: the baseline; computed from the model when absent."""
    group = parser.add_mutually_exclusive_group()
    group.add_argument('--p0', type=number,
                       help='baseline probability (default: from x0, P0 and the model)')
    group.add_argument('--q0', type=number, help='baseline complement 1 - p0')


def add_query(parser):
    """``--w`` and ``--horizon`` overrides and ``--json``."""
    parser.add_argument('--w', type=vector, help='event normal a,b,... (default: event.w)')
    parser.add_argument('--horizon', type=number, help='horizon T [s] (default: horizon)')
    parser.add_argument('--json', action='store_true', help='print one JSON object')


def add_plan(parser):
    """``--mode`` and ``--sample-time`` of a plan."""
    parser.add_argument('--mode', choices=('zoh', 'discrete'), default='zoh',
                        help='energy metric: zoh (continuous energy of ZOH inputs) '
                             'or discrete (chain KL)')
    parser.add_argument('--sample-time', type=number,
                        help='ZOH sample time dt [s] (default: sample_time)')


def count(text):
    """Parse a positive integer; ``1e6`` is accepted (argparse type)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected a positive integer, got {text!r}') from None
    if not (math.isfinite(value) and value.is_integer() and value >= 1):
        raise argparse.ArgumentTypeError(f'expected a positive integer, got {text!r}')
    return int(value)


def add_plan_steps(parser):
    """``--max-plan-steps N``: the largest number of ZOH steps of a plan or policy."""
    parser.add_argument('--max-plan-steps', type=count, metavar='N',
                        help='refuse plans (and policies) of more than N steps '
                             "(default: the file's max_plan_steps)")


def add_energy(parser):
    """``--energy E``: an energy budget."""
    parser.add_argument('--energy', type=number, required=True,
                        help='energy budget E (dimensionless)')


def add_csv(parser):
    """``--csv FILE``: also write the sequence as CSV (``-``: to standard output)."""
    parser.add_argument('--csv', metavar='FILE',
                        help='also write the sequence as CSV; - writes it to standard output '
                             '(the summary then goes to standard error)')


def node_name(text):
    """Return a fully qualified node name: ``qeelgs`` -> ``/qeelgs``."""
    text = text.strip().rstrip('/')
    return text if text.startswith('/') else '/' + text


def add_node(parser, default_timeout, waits_for):
    """``--node NAME`` and ``--timeout S`` of a ``qeelgs query`` subcommand."""
    parser.add_argument('--node', default='/qeelgs',
                        help='fully qualified name of the node (default: /qeelgs)')
    parser.add_argument('--timeout', type=number, default=default_timeout, metavar='S',
                        help=f'wait for {waits_for} [s] (default: {default_timeout:g})')
