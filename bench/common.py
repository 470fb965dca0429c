"""
Shared pieces of the benchmarks: timing, machine report, plants, figures, JSON, Markdown.

Timing rules followed by every section:

* ``time.perf_counter``; every callable is called once before timing (warm-up);
* a sample is the mean over ``number`` back-to-back calls (``number`` is chosen
  so that a sample lasts long enough for the timer), and a measurement is
  ``reps`` samples, summarized by median, min and max;
* callables that are compared are timed *interleaved* (rep by rep, in a
  rotating order), so a ratio is formed per repetition from samples taken
  moments apart, and reported as median with min-max over repetitions;
* BLAS settings are reported, never changed (OPENBLAS_CORETYPE,
  OPENBLAS_L2_SIZE and the thread counts are read from the environment).
"""

import contextlib
import datetime
import math
import os
import platform
import statistics
import sys
import textwrap
import time

import numpy as np

#: Root of the repository (the parent of ``bench/``).
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
#: Where a run writes by default (gitignored): results, page and figures.
OUT_DIR = os.path.join(ROOT, 'bench', 'out')
#: Where the figures go by default.
DEFAULT_FIGURES = os.path.join(OUT_DIR, 'figures')
#: The figures of the committed page (``run_all.py --publish``).
DOCS_FIGURES = os.path.join(ROOT, 'docs', 'figures', 'benchmarks')
#: Environment variables that change BLAS behaviour; reported as found.
BLAS_ENV_VARS = ('OPENBLAS_CORETYPE', 'OPENBLAS_L2_SIZE', 'OPENBLAS_NUM_THREADS',
                 'OMP_NUM_THREADS', 'MKL_NUM_THREADS')
#: Characters per caption line under a figure.
CAPTION_WIDTH = 150
#: A timed sample should last at least this long [s] (the inner loop is sized for it).
MIN_SAMPLE_TIME = 2e-3


# -- timing --------------------------------------------------------------------------------

def summarize(samples):
    """Median, min, max and the raw samples (in measurement order) of a list of numbers."""
    values = [float(s) for s in samples]
    return {'median': statistics.median(values), 'min': min(values), 'max': max(values),
            'reps': len(values), 'samples': values}


def time_call(fn, number=1):
    """Mean wall time [s] of ``number`` back-to-back calls of ``fn``."""
    start = time.perf_counter()
    for _ in range(number):
        fn()
    return (time.perf_counter() - start) / number


def inner_number(fn, min_time=MIN_SAMPLE_TIME, cap=100000, once=None):
    """
    Return how many back-to-back calls of ``fn`` last at least ``min_time``.

    ``once`` is the duration of one call when already known (then ``fn`` is not called).
    """
    if once is None:
        once = time_call(fn)
    if once >= min_time:
        return 1
    return int(min(cap, math.ceil(min_time / max(once, 1e-9))))


def interleaved(fns, reps, numbers=None, warmup=True, budget=None, min_reps=3):
    """
    Time several callables rep by rep in a rotating order.

    Parameters
    ----------
    fns : dict
        name -> callable without arguments.
    reps : int
        Samples per callable (planned).
    numbers : dict, optional
        name -> calls per sample; sized by :func:`inner_number` when missing
        (from the timed warm-up call).
    warmup : bool or collection of str
        Call each callable (or the named ones) once before timing.
    budget : float, optional
        Wall time [s] after which no new repetition is started once
        ``min_reps`` are done (keeps the suite's run time bounded on a busy
        machine); the summaries record how many repetitions were taken.
    min_reps : int
        Repetitions taken whatever the budget.

    Returns
    -------
    dict
        name -> :func:`summarize` of its samples [s per call], plus ``number``
        and ``reps_planned``.

    """
    names = list(fns)
    warm = names if warmup is True else (list(warmup) if warmup else [])
    first = {name: time_call(fns[name]) for name in warm}
    numbers = dict(numbers or {})
    for name in names:
        if name not in numbers:
            numbers[name] = inner_number(fns[name], once=first.get(name))
    samples = {name: [] for name in names}
    started = time.perf_counter()
    for rep in range(reps):
        if budget is not None and rep >= min_reps and time.perf_counter() - started > budget:
            break
        shift = rep % len(names)
        for name in names[shift:] + names[:shift]:
            samples[name].append(time_call(fns[name], numbers[name]))
    out = {}
    for name in names:
        out[name] = summarize(samples[name])
        out[name]['number'] = numbers[name]
        out[name]['reps_planned'] = reps
    return out


def reps_text(actual, planned, unit='repetitions'):
    """
    Describe how many repetitions were taken, e.g. ``5-7 repetitions (7 planned)``.

    ``actual`` is a list of counts (one per row of a table).
    """
    low, high = min(actual), max(actual)
    count = f'{low}' if low == high else f'{low}-{high}'
    if low == high == planned:
        return f'{count} {unit}'
    return f'{count} {unit} ({planned} planned; the time budget of a row stopped the rest)'


def ratio(numerator, denominator):
    """
    Per-repetition ratio of two interleaved measurements, summarized.

    Repetition i of one is paired with repetition i of the other; the
    summary is median and min-max of those ratios.
    """
    pairs = zip(numerator['samples'], denominator['samples'])
    return summarize([a / b for a, b in pairs])


# -- machine report ------------------------------------------------------------------------

def _cpu_info():
    model, cores = platform.processor() or platform.machine(), set()
    try:
        with open('/proc/cpuinfo') as handle:
            physical = core = None
            for line in handle:
                key, _, value = line.partition(':')
                key, value = key.strip(), value.strip()
                if key == 'model name':
                    model = value
                elif key == 'physical id':
                    physical = value
                elif key == 'core id':
                    core = value
                elif not key and core is not None:
                    cores.add((physical, core))
                    physical = core = None
            if core is not None:
                cores.add((physical, core))
    except OSError:
        pass
    return model, (len(cores) or None)


def _blas_info():
    try:
        import threadpoolctl
    except ImportError:
        return {'error': 'threadpoolctl is not installed'}
    libraries = []
    for entry in threadpoolctl.threadpool_info():
        libraries.append({key: entry.get(key) for key in
                          ('user_api', 'internal_api', 'prefix', 'version', 'architecture',
                           'threading_layer', 'num_threads')})
        path = entry.get('filepath') or ''
        libraries[-1]['file'] = os.path.basename(path)
        # numpy.libs / scipy.libs: which package ships the library.
        libraries[-1]['shipped_in'] = os.path.basename(os.path.dirname(path))
    return {'threadpoolctl': threadpoolctl.__version__, 'libraries': libraries}


def _version(module_name):
    try:
        module = __import__(module_name)
    except ImportError:
        return None
    return getattr(module, '__version__', None)


#: Label of the diagnostic measurements taken with BLAS limited to one thread.
SINGLE_THREAD_NOTE = ('diagnostic: BLAS limited to 1 thread with threadpoolctl for this '
                      'measurement only, restored afterwards; every other number uses the '
                      'settings as found')


def can_limit_blas():
    """Return whether threadpoolctl is available to limit BLAS threads."""
    try:
        import threadpoolctl  # noqa: F401
    except ImportError:
        return False
    return True


@contextlib.contextmanager
def blas_threads(limit):
    """Limit BLAS/OpenMP threads to ``limit`` inside the block (threadpoolctl), then restore."""
    import threadpoolctl
    with threadpoolctl.threadpool_limits(limits=limit):
        yield


def now_utc():
    """Return the current UTC time as ISO 8601 text, to the second."""
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec='seconds')


def lapack_probe(reps=9):
    """
    Time ``scipy.linalg.expm`` of a fixed 4 x 4 matrix under the current BLAS settings.

    A call this small is microseconds of arithmetic; when it takes milliseconds,
    the calling thread waited for a CPU: held by other processes, or by the
    spinning worker threads of another BLAS thread pool in this process (numpy
    and scipy wheels each ship their own OpenBLAS).
    """
    import scipy.linalg
    matrix = np.array([[-1.0, 0.5, 0.0, 0.1], [0.0, -2.0, 0.3, 0.0],
                       [0.2, 0.0, -0.5, 0.4], [0.0, 0.1, 0.0, -1.5]])
    scipy.linalg.expm(matrix)
    samples = []
    for _ in range(reps):
        samples.append(time_call(lambda: scipy.linalg.expm(matrix)))
    return summarize(samples)


def environment():
    """Machine, BLAS and versions, as they are at the time of the call (nothing is changed)."""
    import scipy.linalg  # noqa: F401  (loads the LAPACK scipy uses, so threadpoolctl sees it)
    model, cores = _cpu_info()
    try:
        usable = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        usable = os.cpu_count()
    try:
        load = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        load = None
    return {
        'timestamp_utc': now_utc(),
        'cpu_model': model,
        'physical_cores': cores,
        'logical_cpus': os.cpu_count(),
        'usable_cpus': usable,
        'platform': platform.platform(),
        'python': platform.python_version(),
        'python_executable': sys.executable,
        'numpy': np.__version__,
        'scipy': _version('scipy'),
        'matplotlib': _version('matplotlib'),
        'mpmath': _version('mpmath'),
        'blas': _blas_info(),
        'env': {name: os.environ.get(name) for name in BLAS_ENV_VARS},
        'loadavg_1_5_15': load,
        'lapack_probe_expm4_s': lapack_probe(),
    }


def _cpu_ticks():
    """(busy, steal) jiffies of all CPUs from /proc/stat, or None."""
    try:
        with open('/proc/stat') as handle:
            fields = handle.readline().split()[1:]
    except OSError:
        return None
    values = [int(x) for x in fields]
    # user nice system idle iowait irq softirq steal ...
    busy = values[0] + values[1] + values[2] + values[5] + values[6]
    steal = values[7] if len(values) > 7 else 0
    return busy, steal


class LoadMeter:
    """
    How busy the machine was with *other* work while a section ran.

    ``other_cpu_fraction`` is the CPU time used by everything but this process
    (from /proc/stat, minus this process's own user + system time), divided by
    wall time x logical CPUs; ``steal_fraction`` is the time the hypervisor
    took.  High values mean the timings of that section are noisy.
    """

    def __init__(self):
        self._start = None

    def start(self):
        """Take the first reading; returns self."""
        self._start = (time.perf_counter(), _cpu_ticks(), os.times())
        return self

    def stop(self):
        """Second reading; returns the load record (fractions of all logical CPUs)."""
        wall0, ticks0, own0 = self._start
        wall, ticks, own = time.perf_counter(), _cpu_ticks(), os.times()
        elapsed = wall - wall0
        record = {'elapsed_s': elapsed}
        if ticks is None or ticks0 is None or elapsed <= 0:
            return record
        hz = os.sysconf('SC_CLK_TCK') if hasattr(os, 'sysconf') else 100
        cpus = os.cpu_count() or 1
        busy = (ticks[0] - ticks0[0]) / hz
        mine = (own.user - own0.user) + (own.system - own0.system)
        record['other_cpu_fraction'] = max(0.0, (busy - mine) / (elapsed * cpus))
        record['own_cpu_fraction'] = mine / (elapsed * cpus)
        record['steal_fraction'] = (ticks[1] - ticks0[1]) / hz / (elapsed * cpus)
        return record


def blas_text(env):
    """One-line description of the BLAS libraries of an :func:`environment`."""
    blas = env.get('blas') or {}
    if 'libraries' not in blas:
        return blas.get('error', 'unknown BLAS')
    parts = []
    for lib in blas['libraries']:
        if lib.get('user_api') != 'blas':
            continue
        parts.append(f"{lib.get('internal_api')} {lib.get('version')} [{lib.get('shipped_in')}] "
                     f"({lib.get('architecture')}, {lib.get('num_threads')} threads)")
    return ', '.join(parts) or 'no BLAS reported by threadpoolctl'


def env_vars_text(env):
    """``NAME=value`` (or ``unset``) for the BLAS environment variables."""
    return ', '.join(f'{name}={value if value is not None else "unset"}'
                     for name, value in (env.get('env') or {}).items())


def machine_text(env):
    """Short description of CPU and cores."""
    cores = env.get('physical_cores')
    cores_text = f', {cores} physical cores' if cores else ''
    return (f"{env.get('cpu_model')}, {env.get('logical_cpus')} logical CPUs{cores_text}, "
            f"{env.get('usable_cpus')} usable")


def versions_text(env):
    """Python, numpy and scipy versions."""
    return f"Python {env.get('python')}, numpy {env.get('numpy')}, scipy {env.get('scipy')}"


def caption(env, reps_note):
    """Return the text printed under every figure: machine, BLAS, versions, repetitions."""
    probe = env.get('lapack_probe_expm4_s') or {}
    probe_text = f"; 4x4 expm probe {fmt_time(probe['median'])}" if 'median' in probe else ''
    lines = [f'Machine: {machine_text(env)}; load avg {env.get("loadavg_1_5_15")}{probe_text}',
             f'BLAS: {blas_text(env)}', env_vars_text(env),
             f'{versions_text(env)}; {reps_note}; {env.get("timestamp_utc")}']
    return '\n'.join(textwrap.fill(line, CAPTION_WIDTH, subsequent_indent='  ')
                     for line in lines)


# -- test plants ---------------------------------------------------------------------------

def stable_system(n, m, horizon=1.0, norm_horizon=10.0, seed=0):
    """
    Return a random stable, mildly non-normal plant ``(A, B, Sigma)``.

    ``A = U (D + N) U^T`` with U orthogonal, D negative with eigenvalues spread
    over a decade and N strictly upper triangular, scaled so that
    ``||A||_2 * horizon = norm_horizon``; ``Sigma = I + L L^T`` (well conditioned).
    """
    rng = np.random.default_rng(seed)
    basis, _ = np.linalg.qr(rng.standard_normal((n, n)))
    core = np.diag(-np.logspace(-1.0, 0.0, n)) + np.triu(rng.standard_normal((n, n)), 1) * (
        0.3 / math.sqrt(n))
    A = basis @ core @ basis.T
    A *= norm_horizon / (np.linalg.norm(A, 2) * horizon)
    B = rng.standard_normal((n, m))
    half = rng.standard_normal((n, n)) / math.sqrt(n)
    Sigma = np.eye(n) + half @ half.T
    return A, B, 0.5 * (Sigma + Sigma.T)


def relative_error(value, reference):
    """``||value - reference||_F / ||reference||_F``; inf or nan when ``value`` is not finite."""
    value = np.asarray(value, dtype=float)
    if np.isnan(value).any():
        return math.nan
    if not np.isfinite(value).all():
        return math.inf
    with np.errstate(all='ignore'):
        error = float(np.linalg.norm(value - reference) / np.linalg.norm(reference))
    return error if math.isfinite(error) else math.inf


# -- targets -------------------------------------------------------------------------------

def target(key, text, measured, limit, unit, sense='<=', basis=''):
    """
    Return a target and whether this run met it.

    ``status`` is PASS or MISS, or NOT MEASURED when ``measured`` is None (for
    instance a size that the quick mode leaves out).
    """
    if measured is None or (isinstance(measured, float) and math.isnan(measured)):
        status = 'NOT MEASURED'
    elif sense == '<=':
        status = 'PASS' if measured <= limit else 'MISS'
    else:
        status = 'PASS' if measured >= limit else 'MISS'
    return {'key': key, 'text': text, 'measured': measured, 'limit': limit, 'unit': unit,
            'sense': sense, 'status': status, 'basis': basis}


# -- figures -------------------------------------------------------------------------------

def pyplot():
    """matplotlib.pyplot with the non-interactive Agg backend."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def stored_path(path):
    """``path`` relative to the repository root when inside it, else absolute."""
    path = os.path.abspath(path)
    rel = os.path.relpath(path, ROOT)
    return path if rel.startswith('..') else rel.replace(os.sep, '/')


def resolve_path(path):
    """Inverse of :func:`stored_path`."""
    return path if os.path.isabs(path) else os.path.join(ROOT, path)


def save_timing_figure(fig, ax, xlabel, title, figures_dir, name, env, reps_note):
    """Finish a log-log timing plot (time per call against ``xlabel``) and save it."""
    ax.set_xscale('log')
    ax.set_yscale('log')
    ax.set_xlabel(xlabel)
    ax.set_ylabel('time per call [s] (median, min-max)')
    ax.set_title(title)
    ax.legend(fontsize=7)
    return save_figure(fig, figures_dir, name, env, reps_note)


def save_figure(fig, figures_dir, name, env, reps_note):
    """
    Print the caption under ``fig``, save it as ``figures_dir/name`` and close it.

    Returns
    -------
    str
        The stored path (see :func:`stored_path`).

    """
    plt = pyplot()
    os.makedirs(figures_dir, exist_ok=True)
    text = caption(env, reps_note)
    fig.text(0.01, 0.01, text, fontsize=6, ha='left', va='bottom', family='monospace')
    height = fig.get_size_inches()[1]
    fig.tight_layout(rect=(0, min(0.4, (text.count('\n') + 1.5) * 0.11 / height), 1, 1))
    path = os.path.join(figures_dir, name)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return stored_path(path)


# -- JSON ----------------------------------------------------------------------------------

def clean(obj):
    """Plain JSON-able copy of ``obj``: numpy scalars and arrays to Python, inf and nan to text."""
    if isinstance(obj, dict):
        return {str(key): clean(value) for key, value in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [clean(value) for value in obj]
    if isinstance(obj, np.ndarray):
        return clean(obj.tolist())
    if isinstance(obj, np.generic):
        return clean(obj.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return 'nan' if math.isnan(obj) else ('inf' if obj > 0 else '-inf')
    return obj


# -- Markdown ------------------------------------------------------------------------------

def fmt_time(seconds):
    """Format a duration with a unit chosen for it (s, ms, µs or ns)."""
    if not isinstance(seconds, (int, float)):
        return str(seconds)
    magnitude = abs(seconds)
    for unit, scale in (('s', 1.0), ('ms', 1e-3), ('µs', 1e-6)):
        if magnitude >= scale:
            return f'{seconds / scale:.3g} {unit}'
    return f'{seconds / 1e-9:.3g} ns'


def fmt_summary(summary, formatter=fmt_time):
    """``median (min–max)`` of a :func:`summarize` record."""
    if not summary:
        return '–'
    return (f"{formatter(summary['median'])} "
            f"({formatter(summary['min'])}–{formatter(summary['max'])})")


def fmt_ratio(summary):
    """``1.52× (1.41–1.66)`` of a ratio summary."""
    if not summary:
        return '–'
    return (f"{_fmt_number(summary['median'])}× "
            f"({_fmt_number(summary['min'])}–{_fmt_number(summary['max'])})")


def _fmt_number(x):
    if not isinstance(x, (int, float)):
        return str(x)
    if x == 0 or 1e-3 <= abs(x) < 1e5:
        return f'{x:.3g}'
    return f'{x:.2e}'


def fmt_value(x):
    """Format a number compactly; text (``inf``, ``nan``) passes through, None is a dash."""
    if x is None:
        return '–'
    if isinstance(x, bool):
        return 'yes' if x else 'no'
    return _fmt_number(x)


def md_table(headers, rows):
    """Return the lines of a Markdown table."""
    lines = ['| ' + ' | '.join(str(h).replace('|', '\\|') for h in headers) + ' |',
             '|' + '|'.join('---' for _ in headers) + '|']
    for row in rows:
        lines.append('| ' + ' | '.join(str(cell).replace('|', '\\|') for cell in row) + ' |')
    return lines


def target_texts(item):
    """``(measured, limit)`` texts of a :func:`target` record, with their unit."""
    measured = item['measured']
    if item['unit'] == 's' and isinstance(measured, (int, float)):
        return fmt_time(measured), fmt_time(item['limit'])
    unit = f" {item['unit']}" if item['unit'] else ''
    return (fmt_value(measured) + (unit if measured is not None else ''),
            fmt_value(item['limit']) + unit)


def targets_md(targets):
    """Markdown table of the targets of a section with their PASS / MISS status."""
    rows = []
    for item in targets:
        measured_text, limit_text = target_texts(item)
        rows.append([item['text'], f"{item['sense']} {limit_text}", measured_text,
                     f"**{item['status']}**", item.get('basis', '')])
    return md_table(['target', 'limit', 'measured', 'status', 'basis'], rows)


def described_table(description, headers, records, cells):
    """
    Return a section's description, a blank line and its table: one row per record.

    ``cells(record, times)`` returns the cells of one row; ``times`` is the
    record's ``time_s`` dictionary (the timing summaries of that row).
    """
    return [description, ''] + md_table(headers, [cells(record, record['time_s'])
                                                  for record in records])


def environment_md(env, reps_note=None):
    """Markdown lines describing where and how a section was measured (no dates)."""
    lines = [f'- machine: {machine_text(env)}',
             f'- BLAS (threadpoolctl): {blas_text(env)}; {env_vars_text(env)}',
             f'- versions: {versions_text(env)}']
    probe = env.get('lapack_probe_expm4_s')
    if isinstance(probe, dict):
        end = env.get('lapack_probe_end_s')
        end_text = f'; at the end {fmt_summary(end)}' if isinstance(end, dict) else ''
        lines.append(f'- LAPACK probe (scipy.linalg.expm of a 4 x 4 matrix, current BLAS '
                     f'settings): at the start {fmt_summary(probe)}{end_text}')
    if reps_note:
        lines.append(f'- repetitions: {reps_note}')
    return lines


def figure_md(path, docs_dir, alt):
    """Markdown image link to a stored figure path, relative to the docs file's directory."""
    rel = os.path.relpath(resolve_path(path), docs_dir).replace(os.sep, '/')
    return f'![{alt}]({rel})'
