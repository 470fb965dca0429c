"""
Piecewise-constant test plants shared by the engine, parameter and validation tests.

Two segments (the second unstable) and three segments with two inputs and an
explicit effort weight R on one of them, each with its test directions and
sample times (on the boundaries, across them, longer than a segment).
"""

import functools

from qeelgs_ros.engine.schedule import Schedule, Segment
from qeelgs_ros.engine.schedule_gramians import ScheduleGramians
import support.reference as mpr


def segment(name, duration, A, B, Sigma, R=None):
    """Return the fields of one segment as a dict."""
    return {'name': name, 'duration': duration, 'A': A, 'B': B, 'Sigma': Sigma, 'R': R}


#: Two segments, the second unstable (eigenvalues 1 and -1.5).
TWO = [
    segment('coast', 0.6, A=[[0.0, 1.0], [0.0, -0.2]], B=[[0.0], [1.0]],
            Sigma=[[0.04, 0.0], [0.0, 0.25]]),
    segment('brake', 0.9, A=[[0.0, 1.0], [1.5, -0.5]], B=[[0.0], [2.0]],
            Sigma=[[0.01, 0.0], [0.0, 0.5]]),
]
#: Three segments with two inputs: a stable coupled one, an unstable one with an
#: explicit effort weight R, a third-order chain whose B differs again.
THREE = [
    segment('climb', 0.4, A=[[-0.5, 1.0, 0.0], [0.0, -1.0, 0.5], [0.2, 0.0, -2.0]],
            B=[[1.0, 0.0], [0.0, 1.0], [0.5, 0.0]],
            Sigma=[[0.2, 0.05, 0.0], [0.05, 0.1, 0.0], [0.0, 0.0, 0.3]]),
    segment('gust', 0.5, A=[[0.8, 0.3, 0.0], [0.0, -0.4, 1.0], [0.0, 0.0, 0.5]],
            B=[[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]],
            Sigma=[[0.1, 0.0, 0.0], [0.0, 0.2, 0.0], [0.0, 0.0, 0.05]],
            R=[[2.0, 0.3], [0.3, 1.0]]),
    segment('land', 0.35, A=[[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-1.0, -2.0, -2.0]],
            B=[[0.0, 0.0], [0.0, 1.0], [1.0, 0.0]],
            Sigma=[[0.05, 0.0, 0.0], [0.0, 0.05, 0.0], [0.0, 0.0, 0.2]]),
]
PLANTS = {'two': TWO, 'three': THREE}
DIRECTIONS = {'two': [[1.0, 0.0], [0.3, -1.0]], 'three': [[1.0, 0.0, 0.0], [0.2, 1.0, -0.7]]}
#: Sample times: on the boundaries, across them, and longer than a segment.
GRIDS = {'two': {'aligned': 0.1, 'misaligned': 1.5 / 7},
         'three': {'aligned': 0.05, 'misaligned': 1.25 / 9, 'coarse': 0.625}}
CASES = [(plant, grid) for plant, grids in GRIDS.items() for grid in grids]


def schedule_of(segments):
    """Return the engine's Schedule of a list of segment dicts."""
    return Schedule.create([Segment.create(item['name'], item['duration'], item['A'],
                                           item['B'], item['Sigma'], item.get('R'))
                            for item in segments])


@functools.lru_cache(maxsize=None)
def cache_of(plant):
    """Return the ScheduleGramians of a named plant (shared by the tests)."""
    return ScheduleGramians(schedule_of(PLANTS[plant]))


@functools.lru_cache(maxsize=None)
def reference(plant, grid=None):
    """Return the ScheduleReference of a named plant (with a grid's sampled chain)."""
    dt = None if grid is None else GRIDS[plant][grid]
    return mpr.ScheduleReference(PLANTS[plant], DIRECTIONS[plant][0], sample_time=dt)
