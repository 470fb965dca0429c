"""Printing results: aligned text for people, one JSON object for programs, CSV for plans."""

import csv
import json
import math
import sys

from ..engine.records import sampled_note

TITLES = {
    'energy': 'Minimal energy (quantile-energy equality)',
    'snr': 'Controllability-to-noise ratio R_T^2',
    'probability': 'Reachable probabilities at an energy budget',
    'plan': 'Optimal ZOH command sequence',
    'policy': 'Sampled state-feedback policy (closed-loop optimum)',
    'tradeoff': 'Energy-probability trade-off: open loop and state feedback',
    'execute': 'ExecutePlan result',
    'validate': 'Validate result (Monte Carlo checks)',
    'diagnostics': 'Node status (/diagnostics)',
}


def json_safe(value):
    """Non-finite floats become None so the output is strict JSON."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {key: json_safe(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(item) for item in value]
    return value


def _format(value):
    if isinstance(value, bool) or value is None:
        return str(value).lower() if isinstance(value, bool) else '-'
    if isinstance(value, float):
        return 'inf' if math.isinf(value) else f'{value:.15g}'
    if isinstance(value, list):
        if len(value) > 8:
            return f'[{len(value)} values]'
        return '[' + ', '.join(_format(item) for item in value) + ']'
    return str(value)


def emit(kind, record, as_json, stream=None, skip=()):
    """Print ``record`` (a dict) as JSON or as aligned ``name  value`` lines under a title."""
    stream = stream or sys.stdout
    if as_json:
        stream.write(json.dumps(json_safe(record), allow_nan=False) + '\n')
        return
    stream.write(TITLES.get(kind, kind) + '\n')
    note = sampled_note(record)
    keys = [key for key in record if key not in skip and not (key == 'reason' and note)]
    width = max((len(key) for key in keys), default=0)
    for key in keys:
        stream.write(f'  {key:<{width}}  {_format(record[key])}\n')
    reason = record.get('reason')
    if reason and 'reason' in skip and not note:
        stream.write(f'  {reason}\n')
    if note:
        stream.write(f'  note: {reason}\n')


def _write_rows(stream, sample_time, u):
    writer = csv.writer(stream)
    writer.writerow(['t_start'] + [f'u{i}' for i in range(len(u[0]) if len(u) else 0)])
    for k, row in enumerate(u):
        writer.writerow([repr(k * sample_time)] + [repr(float(x)) for x in row])


def write_csv(path, sample_time, u):
    """
    Write a plan as CSV: ``t_start, u0, ..., u{m-1}``; row k holds on [k dt, (k+1) dt).

    ``path`` ``-`` writes to standard output and returns ``sys.stderr``, the
    stream the summary goes to instead; a file is announced on standard error
    (``wrote 10 rows to plan.csv``) and None is returned (summary on stdout).
    """
    if path == '-':
        _write_rows(sys.stdout, sample_time, u)
        sys.stdout.flush()
        return sys.stderr
    with open(path, 'w', newline='', encoding='utf-8') as stream:
        _write_rows(stream, sample_time, u)
    sys.stderr.write(f'wrote {len(u)} rows to {path}\n')
    return None
