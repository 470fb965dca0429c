"""
``qeelgs validate``: simulate the controlled system and compare with the engine.

Runs the checks of :mod:`qeelgs_ros.validation` on a parameter file and
prints one line per check (value, expected, SE, PASS/FAIL/INCONCLUSIVE), or one
JSON object with ``--json``.  A progress bar goes to stderr when it is a terminal.

Exit codes (:data:`EXIT_CODES`): 0 every check passed; 1 a check failed (the
engine and the simulation disagree); 2 bad input; 3 no check failed but one
is inconclusive: too few paths to decide (a tail target), which is not a
failure of the engine; the output names the ``--paths`` that would decide it.
"""

import argparse
import json
import math
import os
import sys

from . import options
from .output import json_safe
from ..engine import Solver
from ..params import load_model
from ..validation import CHECKS, DEFAULT_PATHS, FAILED, INCONCLUSIVE, PASSED, SE_MULTIPLE

#: Exit code of each outcome of a run (2 is bad input, raised as ModelError).
EXIT_CODES = {PASSED: 0, FAILED: 1, INCONCLUSIVE: 3}
#: Verdict printed for each status of a check.
VERDICTS = {'pass': 'PASS', 'fail': 'FAIL', 'inconclusive': 'INCONCLUSIVE'}


def seed_value(text):
    """Parse a seed: an integer >= 0 (argparse type)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected an integer >= 0, got {text!r}') from None
    if value < 0:
        raise argparse.ArgumentTypeError(f'expected an integer >= 0, got {text!r}')
    return value


def check_list(text):
    """Parse ``1,3,5`` into check numbers in 1-8 (argparse type)."""
    try:
        numbers = sorted({int(item) for item in text.split(',') if item.strip()})
    except ValueError:
        raise argparse.ArgumentTypeError(
            f'expected check numbers like 1,3,5, got {text!r}') from None
    if not numbers or numbers[0] < 1 or numbers[-1] > len(CHECKS):
        raise argparse.ArgumentTypeError(
            f'check numbers must lie in 1-{len(CHECKS)}, got {text!r}')
    return numbers


class _Bar:
    """A tqdm bar in percent on stderr; silent when stderr is not a terminal."""

    def __init__(self, label):
        from tqdm import tqdm  # imported on use: the other subcommands start without it
        self.bar = tqdm(total=100.0, desc=label, unit='%', file=sys.stderr, leave=False,
                        disable=not sys.stderr.isatty(),
                        bar_format='{desc}: {percentage:3.0f}%|{bar}| {elapsed}<{remaining} '
                                   '{postfix}')

    def __call__(self, fraction, estimate, se):
        if math.isfinite(estimate):
            self.bar.set_postfix_str(f'estimate {estimate:.6g} +- {se:.2g}', refresh=False)
        self.bar.update(max(0.0, 100.0 * fraction - self.bar.n))

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.bar.close()
        return False


def _number(value, digits=8):
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return '-'
    if isinstance(value, float) and math.isinf(value):
        return 'inf'
    return f'{value:.{digits}g}'


def format_report(report, source, verbose=False):
    """Return the human-readable lines of a :class:`ValidationReport`."""
    setup = report.setup
    energy = setup.energy
    lines = [
        f'Validation of {source}: p0 = {setup.baseline.p:.8g} -> p1 = {setup.target.p:.8g}, '
        f'E_min = {_number(energy.e_min, 12)}, R_T^2 = {_number(energy.r2, 10)}',
        f'  {report.paths} paths per simulation, seed {report.seed}, dt = '
        f'{setup.sample_time:.6g} s (N = {setup.steps}), statistical checks pass within '
        f'{SE_MULTIPLE:g} SE',
    ]
    lines.extend(f'  note: {note}' for note in setup.notes)
    lines.extend(f'  skipped: check {number} ({CHECKS[number]}): {reason}'
                 for number, reason in sorted(report.skipped.items()))
    width = max(len(check.name) for check in report.checks)
    lines.append(f'  #  {"check":<{width}}  {"value":>15}  {"expected":>17}  {"SE":>9}  result')
    for check in report.checks:
        expected = f'{check.relation} {_number(check.expected)}'
        se = '-' if check.se is None else f'{check.se:.2e}'
        verdict = VERDICTS[check.status]
        lines.append(f'  {check.number}  {check.name:<{width}}  {_number(check.value):>15}  '
                     f'{expected:>17}  {se:>9}  {verdict}')
        if verbose or not check.passed:
            lines.append(f'     {check.detail}')
    lines.append(summary_line(report))
    return lines


def summary_line(report):
    """Return the last line of the output: the run's status and what to do when undecided."""
    total = len(report.checks)
    passed = sum(check.passed for check in report.checks)
    undecided = sum(check.inconclusive for check in report.checks)
    line = f'{report.status.upper()}: {passed} of {total} checks passed'
    if undecided:
        line += (f', {undecided} inconclusive (too few paths to decide; '
                 f'--paths {report.paths_needed} would decide them)')
    return line


def validate(args):
    """``qeelgs validate``; returns the exit code of :data:`EXIT_CODES` (2 via ModelError)."""
    model = load_model(args.params, args.node_name)
    solver = Solver(model)
    from ..validation import run_validation
    with _Bar('validate') as bar:
        report = run_validation(solver, p1=args.p1, q1=args.q1, p0=args.p0, q0=args.q0,
                                paths=args.paths, seed=args.seed, progress=bar,
                                checks=args.checks)
    files = {}
    if args.report:
        # Imported here: matplotlib is needed only for reports.
        from ..validation.report import write_report
        name = os.path.splitext(os.path.basename(args.params))[0]
        with _Bar('report') as bar:
            files = write_report(report, args.report, name=name, source=args.params,
                                 progress=bar)
    if args.json:
        record = report.to_dict()
        if files:
            record['report'] = files
        sys.stdout.write(json.dumps(json_safe(record), allow_nan=False) + '\n')
    else:
        sys.stdout.write('\n'.join(format_report(report, args.params, args.verbose)) + '\n')
        if files:
            sys.stdout.write(f'report written to {files["report"]}\n')
    return EXIT_CODES[report.status]


def register(subparsers, parent):
    """Add the ``validate`` subcommand."""
    text = 'Monte Carlo validation of the engine on the controlled stochastic system'
    epilog = ('exit codes: 0 every check passed, 1 a check failed, 2 bad input, 3 no check '
              'failed but one is inconclusive (too few paths for a tail target: rerun with the '
              '--paths it names)')
    sub = subparsers.add_parser('validate', parents=[parent], help=text, description=text,
                                epilog=epilog)
    sub.add_argument('--params', required=True, metavar='FILE', help='ROS 2 parameter YAML')
    sub.add_argument('--node-name', default='qeelgs',
                     help='node section to read (default: qeelgs)')
    options.add_target(sub)
    options.add_baseline(sub)
    sub.add_argument('--paths', type=options.count, default=DEFAULT_PATHS, metavar='N',
                     help=f'simulated paths per simulation (default: {DEFAULT_PATHS})')
    sub.add_argument('--seed', type=seed_value, default=0, metavar='S',
                     help='random seed; the same seed gives the same numbers (default: 0)')
    sub.add_argument('--checks', type=check_list, metavar='LIST',
                     help='run only these checks, e.g. 1,3 (default: all: '
                          + '; '.join(f'{k} {v}' for k, v in CHECKS.items())
                          + '; check 8 by default only when the model has a sample time)')
    sub.add_argument('--json', action='store_true', help='print one JSON object')
    sub.add_argument('--report', metavar='DIR',
                     help='write report.md and PNG figures to DIR')
    sub.add_argument('-v', '--verbose', action='store_true',
                     help='print what each check compared (always shown for failures)')
    sub.set_defaults(handler=validate)
