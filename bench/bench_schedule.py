"""
Section: Gramians of piecewise-constant plants -- K segments against one.

For K = 1, 4 and 16 segments of equal length on ``T = 1`` (each a different
random stable plant with ``||A||_2 T = 10``, n = 10 and 50, m = 3), a fresh
:class:`~qeelgs_ros.engine.schedule_gramians.ScheduleGramians` computes

* the continuous factors of ``V_T`` and ``W_c`` (``horizon()``),
* the sampled ones for ``dt = T / 128`` (every boundary on the grid), and
* the sampled ones for ``dt = T / 100`` (most boundaries inside a step: each
  such step discretizes its two sub-intervals, two more exponentials and
  noise Gramians of a segment),

timed interleaved, in the same run, with a fresh ``GramianCache`` of the
first segment's plant on the whole horizon (one segment) on the same grids.
Ratios are formed per repetition (median, min-max).  Targets: at most K for
the continuous and the aligned sampled Gramians; at most ``K + 2 S`` for the
misaligned grid with S straddling steps (each costs two sub-interval
discretizations, as much as two segments' chains).
"""

import numpy as np
from qeelgs_ros.engine import GramianCache, Model
from qeelgs_ros.engine.schedule import Schedule, Segment
from qeelgs_ros.engine.schedule_gramians import ScheduleGramians, StraddleItem

from . import common

NAME = 'schedule'
TITLE = 'Piecewise-constant plants: Gramians of K segments'
SIZES = (10, 50)
SEGMENTS = (1, 4, 16)
INPUTS = 3
HORIZON = 1.0
#: Grids: every boundary on a step, and most boundaries inside one.
STEPS = {'aligned': 128, 'misaligned': 100}


def _schedule(n, count):
    """Return K segments of length T / K, each its own random stable plant."""
    segments = []
    for index in range(count):
        A, B, Sigma = common.stable_system(n, INPUTS, HORIZON, 10.0, seed=1000 * n + index)
        segments.append(Segment.create(f'part{index}', HORIZON / count, A, B, Sigma))
    return Schedule.create(segments, horizon=HORIZON)


def _rows(n, reps, budget):
    """Time every K and the one-segment plant at size n, interleaved."""
    schedules = {count: _schedule(n, count) for count in SEGMENTS}
    first = schedules[SEGMENTS[-1]].segments[0]
    plant = Model.create(first.A, first.B, first.Sigma, horizon=HORIZON, w=np.eye(n)[0])
    fns = {'one_continuous': lambda: GramianCache(plant).horizon(HORIZON)}
    for grid, steps in STEPS.items():
        fns[f'one_{grid}'] = lambda dt=HORIZON / steps: GramianCache(plant).sampled(HORIZON, dt)
    for count, schedule in schedules.items():
        fns[f'K{count}_continuous'] = lambda s=schedule: ScheduleGramians(s).horizon()
        for grid, steps in STEPS.items():
            fns[f'K{count}_{grid}'] = (lambda s=schedule, dt=HORIZON / steps:
                                       ScheduleGramians(s).sampled(HORIZON, dt))
    with common.blas_threads(1):
        timing = common.interleaved(fns, reps, budget=budget)
    rows = []
    for count, schedule in schedules.items():
        straddles = sum(isinstance(item, StraddleItem) for item in ScheduleGramians(
            schedule).sampled(HORIZON, HORIZON / STEPS['misaligned']).items)
        row = {'n': n, 'segments': count, 'straddles': straddles,
               'reps': timing[f'K{count}_continuous']['reps']}
        for kind in ('continuous',) + tuple(STEPS):
            row[f'time_{kind}_s'] = timing[f'K{count}_{kind}']
            row[f'ratio_{kind}'] = common.ratio(timing[f'K{count}_{kind}'],
                                                timing[f'one_{kind}'])
        rows.append(row)
    return rows


def run(quick=False, figures=None):
    """Run the section; returns the JSON-able record."""
    reps, budget = (3, 10.0) if quick else (9, 40.0)
    rows = [row for n in SIZES for row in _rows(n, reps, budget)]
    targets = []
    for row in rows:
        if row['segments'] == 1:
            continue
        limits = {'continuous': row['segments'], 'aligned': row['segments'],
                  'misaligned': row['segments'] + 2 * row['straddles']}
        for kind, limit in limits.items():
            targets.append(common.target(
                f"schedule_{kind}_n{row['n']}_k{row['segments']}",
                f"{kind} Gramians of {row['segments']} segments / one segment, n = {row['n']}",
                row[f'ratio_{kind}']['median'], float(limit), 'x',
                basis='per-repetition ratio, interleaved in one run (median)'))
    table = []
    for row in rows:
        entry = {'n': row['n'], 'segments': row['segments'], 'straddles': row['straddles'],
                 'reps': row['reps']}
        for kind in ('continuous',) + tuple(STEPS):
            entry[f'time_{kind}'] = common.fmt_summary(row[f'time_{kind}_s'])
            entry[f'ratio_{kind}'] = common.fmt_ratio(row[f'ratio_{kind}'])
        table.append(entry)
    worst = max((row['ratio_continuous']['median'] / row['segments'] for row in rows
                 if row['segments'] > 1), default=float('nan'))
    summary = (f'Gramians of K = {", ".join(map(str, SEGMENTS[1:]))} segments at n = '
               f'{", ".join(map(str, SIZES))}: at most {worst:.2g} K times one segment '
               '(continuous, median ratio per K).')
    return {'title': TITLE, 'quick': quick, 'environment': common.environment(),
            'summary': summary, 'targets': targets, 'table': table, 'rows': rows}


if __name__ == '__main__':
    import json
    import sys
    result = run(quick='--quick' in sys.argv)
    for line in result['table']:
        print(line)
    print(result['summary'])
    print(json.dumps(common.clean(result['targets']), indent=1)[:4000])
