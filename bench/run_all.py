#!/usr/bin/env python3
"""
Run the benchmark suite; write the results (JSON) and render the benchmark page from them.

Usage (from the repository root)::

    python bench/run_all.py                    # full suite (`make bench`), under 10 minutes
    python bench/run_all.py --quick            # reduced sizes and repetitions, under 1 minute
    python bench/run_all.py --only gramians    # one section, merged into the existing results
    python bench/run_all.py --publish          # the committed page (`make bench-docs`)
    python bench/run_all.py --publish --from-results   # re-render it from bench/results.json

Where it writes: by default ``bench/out/results.json``, ``bench/out/benchmarks.md``
and ``bench/out/figures/`` (gitignored); with ``--publish`` the committed
``bench/results.json``, ``docs/benchmarks.md`` and ``docs/figures/benchmarks/``.
``--output PATH`` (results JSON), ``--docs PATH`` (Markdown) and ``--figures DIR``
(PNG files) override either.  ``--from-results`` (alias ``--render-only``) runs
nothing and renders the page from the results file.  ``--blas-threads N``
limits BLAS threads with threadpoolctl for the whole run and records it; by
default the BLAS settings are left as found and only reported.

Sections, in order: gramians, horizon, queries, trajectories (modules in this
directory that render themselves), then feedback, node, montecarlo, params and schedule,
which are picked up when their modules (``bench/bench_feedback.py``,
``bench/bench_node.py``, ``bench/bench_montecarlo.py``, ``bench/bench_params.py``,
``bench/bench_schedule.py``)
exist.  Those expose ``run(quick=False) -> dict`` (a ``figures`` keyword is passed too when
their ``run`` accepts it).  They are imported lazily; when one is missing or
raises, the section is recorded as ``missing`` or ``error`` (with the
traceback) and the suite goes on.  The node section is ``skipped`` when
``import rclpy`` fails or the generated ``qeelgs_interfaces`` are not importable
(ROS environment not sourced).

Their dictionaries are rendered generically: ``summary`` (text), ``targets``
(a list of records with ``text``, ``limit``, ``measured``, ``status``),
``figures`` (paths of PNG files) and ``rows`` / ``table`` (a list of flat
records) are shown as such; other scalar entries are listed as key-value pairs.

The page opens with one summary table (every target of every section: what,
measured, target, pass), states the machine once, and gives the details per
section after it.  It is produced from the results file alone, so it states
nothing that the file does not contain.
"""

import argparse
import datetime
import importlib
import inspect
import json
import os
import sys
import time
import traceback

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
#: (name, module, title, own): own sections are this directory's and render themselves.
SECTIONS = (
    ('gramians', 'bench.bench_gramians', 'Continuous Gramians V_T and W_c^M', True),
    ('horizon', 'bench.bench_horizon', 'Discrete horizon scaling', True),
    ('queries', 'bench.bench_queries', 'Cached queries and the trade-off sweep', True),
    ('trajectories', 'bench.bench_trajectories', 'Trajectories: optimal ZOH plans', True),
    ('feedback', 'bench.bench_feedback', 'Closed loop: feedback query, policy lookup, trade-off',
     False),
    ('node', 'bench.bench_node', 'ROS node', False),
    ('montecarlo', 'bench.bench_montecarlo', 'Monte Carlo validation', False),
    ('params', 'bench.bench_params', 'Parameter files: parse time and command-line start-up',
     False),
    ('schedule', 'bench.bench_schedule', 'Piecewise-constant plants: Gramians of K segments',
     False),
)
NAMES = tuple(section[0] for section in SECTIONS)
#: The committed results and page, written only with ``--publish`` (``make bench-docs``).
PUBLISHED_OUTPUT = os.path.join(ROOT, 'bench', 'results.json')
PUBLISHED_DOCS = os.path.join(ROOT, 'docs', 'benchmarks.md')
SCHEMA = 1


def _setup_path():
    if ROOT not in sys.path:
        sys.path.insert(0, ROOT)


def _common():
    _setup_path()
    return importlib.import_module('bench.common')


def _command(name=None, quick=False):
    parts = ['python', 'bench/run_all.py']
    if quick:
        parts.append('--quick')
    if name:
        parts += ['--only', name]
    return ' '.join(parts)


def _suite_command(names, quick):
    if set(names) == set(NAMES):
        return _command(None, quick)
    return _command(None, quick) + ''.join(f' --only {name}' for name in names)


def _error_text(error):
    return f'{type(error).__name__}: {error}'


def _ros_missing():
    """Return why the node benchmark cannot run here, or '' when ROS looks usable."""
    try:
        import rclpy  # noqa: F401
    except Exception as error:  # any failure means: no usable ROS environment
        return f'import rclpy failed ({_error_text(error)})'
    try:
        generated = importlib.import_module('qeelgs_interfaces.srv')
    except Exception as error:
        return (f'qeelgs_interfaces is not importable ({_error_text(error)}); build it and '
                'source scripts/env.sh (make build)')
    if getattr(generated, '__file__', None) is None:
        return ('qeelgs_interfaces resolves to the source tree, not to the built messages; '
                'source scripts/env.sh (make build)')
    return ''


def run_section(name, quick, figures):
    """Run one section and return its record (never raises)."""
    common = _common()
    module_name, title, own = next((m, t, o) for n, m, t, o in SECTIONS if n == name)
    meter = common.LoadMeter().start()
    record = {'name': name, 'title': title, 'quick': quick, 'command': _command(name, quick)}
    try:
        module_name, _, function_name = module_name.partition(':')
        if name in ('node', 'lateness'):
            reason = _ros_missing()
            if reason:
                record.update(status='skipped', environment=common.environment(), reason=reason)
                return record
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as error:
            if error.name == module_name:
                record.update(status='missing', reason=f'{module_name} does not exist',
                              environment=common.environment())
                return record
            raise
        kwargs = {'quick': quick}
        try:
            if 'figures' in inspect.signature(module.run).parameters:
                kwargs['figures'] = figures
        except (TypeError, ValueError):
            pass
        result = getattr(module, function_name or 'run')(**kwargs)
        if own:
            record.update(result)
            record['status'] = 'ok'
        else:
            record.update(status='ok', environment=common.environment(), result=result)
    except Exception as error:
        record.update(status='error', error=_error_text(error), traceback=traceback.format_exc())
        record.setdefault('environment', common.environment())
    finally:
        record['load'] = meter.stop()
        record['elapsed_s'] = record['load']['elapsed_s']
        record['lapack_probe_end_s'] = common.lapack_probe()
    return record


def _load(path):
    try:
        with open(path) as handle:
            data = json.load(handle)
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and isinstance(data.get('sections'), dict) else None


def _write_json(path, data):
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    temporary = f'{path}.tmp'
    with open(temporary, 'w') as handle:
        json.dump(data, handle, indent=1, allow_nan=False, ensure_ascii=False)
        handle.write('\n')
    os.replace(temporary, path)


def run_suite(names, quick, figures, output, blas_threads=None, log=sys.stderr):
    """
    Run the named sections; merge them into ``output`` when only some are run.

    Returns
    -------
    dict
        The results written to ``output``.

    """
    common = _common()
    started = time.perf_counter()
    run_id = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec='seconds')
    limiter = None
    if blas_threads is not None:
        import threadpoolctl
        limiter = threadpoolctl.threadpool_limits(blas_threads)
    try:
        environment = common.environment()
        sections = {}
        for name in names:
            print(f'[{name}] running{" (quick)" if quick else ""} ...', file=log, flush=True)
            record = run_section(name, quick, figures)
            record['run_id'] = run_id
            sections[name] = common.clean(record)
            print(f"[{name}] {record['status']} in {record['elapsed_s']:.1f} s; targets: "
                  f'{_status_counts(sections[name])}', file=log, flush=True)
            if record['status'] == 'error':
                print(record.get('traceback', ''), file=log)
    finally:
        if limiter is not None:
            limiter.restore_original_limits()
    results = None
    if set(names) != set(NAMES):
        results = _load(output)
    if results is None:
        results = {'sections': {}}
    results.update({
        'schema': SCHEMA,
        'suite': 'qeelgs_ros benchmarks',
        'generated_utc': run_id,
        'command': _suite_command(names, quick),
        'quick': quick,
        'blas_threads_limit': blas_threads,
        'environment': common.clean(environment),
        'elapsed_s': time.perf_counter() - started,
    })
    results['sections'].update(sections)
    results['sections'] = {name: results['sections'][name] for name in NAMES
                           if name in results['sections']}
    _write_json(output, results)
    return results


# -- docs ----------------------------------------------------------------------------------

def _status_counts(section):
    counts = {}
    targets = section.get('targets')
    if targets is None and isinstance(section.get('result'), dict):
        targets = section['result'].get('targets')
    for item in targets if isinstance(targets, list) else []:
        if isinstance(item, dict) and 'status' in item:
            counts[item['status']] = counts.get(item['status'], 0) + 1
    return ', '.join(f'{v} {k}' for k, v in sorted(counts.items())) or '–'


def _load_text(common, section):
    load = section.get('load') or {}
    if 'other_cpu_fraction' not in load:
        return 'not measured'
    return (f"{100 * load['other_cpu_fraction']:.0f}% of the CPUs used by other processes, "
            f"steal {100 * load['steal_fraction']:.0f}%")


def _probe(section):
    """Return the larger median of the section's LAPACK probes (start and end), or None."""
    probes = [(section.get('environment') or {}).get('lapack_probe_expm4_s'),
              section.get('lapack_probe_end_s')]
    values = [p['median'] for p in probes if isinstance(p, dict) and 'median' in p]
    return max(values) if values else None


def _stall_note(common, section, sections):
    """Warn when the section's LAPACK probe was far slower than the run's fastest."""
    probe = _probe(section)
    probes = [p for p in (_probe(s) for s in sections.values()) if isinstance(p, (int, float))]
    if not isinstance(probe, (int, float)) or not probes or probe < 1e-3:
        return []
    return [f'> The LAPACK probe took {common.fmt_time(probe)} in this section '
            f'(fastest section of these results: {common.fmt_time(min(probes))}): small '
            'LAPACK calls waited for a CPU, so absolute times of steps that call LAPACK '
            '(expm, solves, factorizations) are inflated here.', '']


def _pools_note(common, env):
    """Note when several BLAS thread pools together have more threads than usable CPUs."""
    libraries = (env.get('blas') or {}).get('libraries') or []
    pools = [lib for lib in libraries if (lib.get('num_threads') or 0) > 1]
    threads = sum(lib.get('num_threads') or 0 for lib in pools)
    cpus = env.get('usable_cpus') or env.get('logical_cpus') or 0
    if len(pools) < 2 or not cpus or threads <= cpus:
        return []
    names = ', '.join(f"{lib.get('internal_api')} {lib.get('version')} [{lib.get('shipped_in')}]"
                      for lib in pools)
    return [f'> This process has {len(pools)} BLAS thread pools ({names}) with {threads} '
            f'threads in all on {cpus} usable CPUs. When work alternates between them (numpy '
            'products, then scipy LAPACK calls such as expm), the worker threads of one pool '
            'can hold the CPUs the other needs; the diagnostic rows measured with BLAS limited '
            'to 1 thread show the size of that effect in this run.', '']


def _flat_items(common, data, prefix='', depth=0):
    """Yield (label, text) for the scalar entries of nested dicts; summaries on one line."""
    for key, value in data.items():
        label = f'{prefix}{key}'
        if isinstance(value, dict) and {'median', 'min', 'max'} <= set(value):
            seconds = str(key).endswith('_s') or str(prefix).endswith('_s.')
            yield label, (common.fmt_summary(value) if seconds else common.fmt_summary(
                value, common.fmt_value))
        elif isinstance(value, dict) and depth < 3:
            yield from _flat_items(common, value, label + '.', depth + 1)
        elif isinstance(value, (str, int, float, bool)) or value is None:
            yield label, value if isinstance(value, str) else common.fmt_value(value)


def _rows_table(common, rows):
    rows = [row for row in rows if isinstance(row, dict)][:40]
    if not rows:
        return []
    headers = []
    for row in rows:
        for key, value in row.items():
            if key not in headers and not isinstance(value, (dict, list)):
                headers.append(key)
    return common.md_table(headers, [[common.fmt_value(row.get(h)) if not isinstance(
        row.get(h), str) else row.get(h) for h in headers] for row in rows])


def _render_external(common, section, docs_dir):
    result = section.get('result')
    if not isinstance(result, dict):
        return ['The module returned no dictionary.']
    lines = []
    if isinstance(result.get('summary'), str):
        lines += [result['summary'], '']
    targets = result.get('targets')
    # Well-formed targets are in the summary table; show the others as they are.
    if isinstance(targets, list) and targets and len(_targets(section)) < len(targets):
        lines += ['Targets:', ''] + _rows_table(common, targets) + ['']
    for key in ('rows', 'table'):
        if isinstance(result.get(key), list):
            lines += _rows_table(common, result[key]) + ['']
    skip = {'summary', 'targets', 'rows', 'table', 'figures', 'environment'}
    items = list(_flat_items(common, {k: v for k, v in result.items() if k not in skip}))
    if items:
        lines += common.md_table(['quantity', 'value (median (min–max) for summaries)'],
                                 [[k, v] for k, v in items[:80]])
    for path in result.get('figures', []) or []:
        if isinstance(path, str):
            lines += ['', common.figure_md(path, docs_dir, os.path.basename(path))]
    return lines


def _render_section(common, module_name, own, section, docs_dir):
    if not own:
        return _render_external(common, section, docs_dir)
    module = importlib.import_module(module_name)
    return module.render(section, docs_dir)


def _targets(section):
    """Return the well-formed target records of a section (own or external), possibly none."""
    targets = section.get('targets')
    if targets is None and isinstance(section.get('result'), dict):
        targets = section['result'].get('targets')
    return [t for t in targets or [] if isinstance(t, dict)
            and {'text', 'limit', 'measured', 'status', 'unit', 'sense'} <= set(t)]


def _summary_rows(common, sections):
    """One row per target of every section: the one-screen summary at the top of the page."""
    rows = []
    for index, (name, _, _, _) in enumerate(SECTIONS, start=1):
        section = sections.get(name) or {}
        targets = _targets(section)
        if not targets:
            rows.append([f'{index}. {name}', '–', '–', '–',
                         f"**{section.get('status', 'not run')}**"])
        for item in targets:
            measured, limit = common.target_texts(item)
            rows.append([f'{index}. {name}', item['text'], measured,
                         f"{item['sense']} {limit}", f"**{item['status']}**"])
    return common.md_table(['section', 'what', 'measured', 'target', 'pass'], rows)


def _basis_lines(section):
    """How each target of a section was judged (the summary table leaves this out)."""
    return [f"- {item['text']}: {item['basis']}" for item in _targets(section)
            if item.get('basis')]


def _machine_differences(common, env, section):
    """Lines for what differs between a section's machine and the page's one (usually none)."""
    own = section.get('environment') or {}
    lines = []
    for label, text in (('machine', common.machine_text), ('BLAS', common.blas_text),
                        ('versions', common.versions_text)):
        if own and text(own) != text(env):
            lines.append(f'- {label} for this section: {text(own)}')
    return lines


def render_docs(results, docs_path):
    """Write the Markdown report from ``results`` alone."""
    common = _common()
    docs_dir = os.path.dirname(os.path.abspath(docs_path))
    sections = results.get('sections', {})
    env = results.get('environment', {})
    quick_any = any(s.get('quick') for s in sections.values())
    run_ids = {s.get('run_id') for s in sections.values() if s.get('run_id')}
    lines = ['# Benchmarks', '',
             '<!-- Generated by bench/run_all.py from bench/results.json; do not edit. -->', '',
             '> **This page is generated** by `bench/run_all.py` from `bench/results.json`; '
             'edit the generator, not the page. `make bench-docs` reruns the suite and '
             'rewrites both; `python bench/run_all.py --publish --from-results` renders the '
             'page again from the committed results. `make bench` writes to `bench/out/` '
             'only.', '']
    if quick_any:
        lines += ['> **Quick mode**: at least one section below was run with `--quick` '
                  '(smaller sizes, fewer repetitions); targets at sizes it leaves out read '
                  'NOT MEASURED.', '']
    lines += ['## Summary', ''] + _summary_rows(common, sections) + ['']
    lines += ['## Machine', ''] + common.environment_md(env)
    limit = results.get('blas_threads_limit')
    lines += ['- BLAS settings: ' + ('left as found (nothing set or changed by the suite)'
                                     if limit is None else
                                     f'threads limited to {limit} with threadpoolctl '
                                     '(`--blas-threads`)')]
    if len(run_ids) > 1:
        lines.append(f'- the sections come from {len(run_ids)} separate runs of the suite; '
                     'ratios are only ever formed within one section')
    lines.append('')
    lines += _pools_note(common, env)
    lines += ['## How the numbers are taken', '',
              'Performance claims are ratios of timings taken in one run on one machine, '
              'interleaved repetition by repetition (the ratio of each repetition is formed '
              'from samples taken moments apart); every timing is the median with min–max '
              'over repetitions. Absolute times hold for the machine above only; targets '
              'stated in absolute time are judged on them and say so. Correctness rows are '
              'relative differences against an independent computation. Each section lists '
              'its repetitions, how much of the CPUs other processes used meanwhile, and, when '
              'it was slow, a LAPACK probe (one 4 x 4 `scipy.linalg.expm`: microseconds of '
              'arithmetic; when it takes milliseconds, the call waited for a CPU).', '',
              'Reproduce everything with `make bench` (`python bench/run_all.py`, meant to take '
              'under 10 minutes; results in `bench/out/`), one section with '
              '`python bench/run_all.py --only NAME`, a reduced run with `--quick` (meant to '
              'take under 1 minute).', '']
    for index, (name, module_name, title, own) in enumerate(SECTIONS, start=1):
        section = sections.get(name)
        lines += [f'## {index}. {section.get("title", title) if section else title}', '']
        if section is None:
            lines += [f'Not run yet: `{_command(name)}`.', '']
            continue
        lines += [f"Reproduce: `{section.get('command')}`. Status: **{section.get('status')}**"
                  + (', quick mode' if section.get('quick') else '')
                  + f"; run time {common.fmt_time(section.get('elapsed_s', 0.0))}.", '']
        if section.get('status') != 'ok':
            reason = section.get('reason') or section.get('error') or ''
            lines += [f'Not measured: {reason}', '']
            if section.get('traceback'):
                lines += ['```', section['traceback'].rstrip()[-3000:], '```', '']
            continue
        lines += _machine_differences(common, env, section)
        if section.get('reps_note'):
            lines.append(f"- repetitions: {section['reps_note']}")
        lines += [f'- machine load during the section: {_load_text(common, section)}', '']
        lines += _stall_note(common, section, sections)
        basis = _basis_lines(section)
        if basis:
            lines += ['How the targets were judged:', ''] + basis + ['']
        try:
            lines += _render_section(common, module_name, own, section, docs_dir)
        except Exception as error:  # the page must still be written
            lines += [f'(could not render this section: {_error_text(error)})']
        lines.append('')
        if own:
            for path in section.get('figures', []):
                lines += [common.figure_md(path, docs_dir, os.path.basename(path)), '']
    os.makedirs(docs_dir, exist_ok=True)
    with open(docs_path, 'w', encoding='utf-8') as handle:
        handle.write('\n'.join(lines).rstrip() + '\n')


def destinations(args, common):
    """``(results, page, figures)`` paths: ``bench/out/`` unless ``--publish``; overrides win."""
    if args.publish:
        defaults = (PUBLISHED_OUTPUT, PUBLISHED_DOCS, common.DOCS_FIGURES)
    else:
        defaults = (os.path.join(common.OUT_DIR, 'results.json'),
                    os.path.join(common.OUT_DIR, 'benchmarks.md'), common.DEFAULT_FIGURES)
    return (args.output or defaults[0], args.docs or defaults[1], args.figures or defaults[2])


def main(argv=None):
    """Command line entry point; returns the exit status."""
    parser = argparse.ArgumentParser(description='Run the qeelgs_ros benchmark suite.')
    parser.add_argument('--quick', action='store_true',
                        help='reduced sizes and repetitions (under 1 minute)')
    parser.add_argument('--publish', action='store_true',
                        help='write the committed bench/results.json, docs/benchmarks.md and '
                             'docs/figures/benchmarks/ (make bench-docs) instead of bench/out/')
    parser.add_argument('--output', default=None, help='results JSON file')
    parser.add_argument('--docs', default=None, help='Markdown report to render')
    parser.add_argument('--figures', default=None, help='directory of the PNG figures')
    parser.add_argument('--only', action='append', choices=NAMES, metavar='NAME',
                        help=f'run only this section (repeatable): {", ".join(NAMES)}')
    parser.add_argument('--from-results', '--render-only', dest='from_results',
                        action='store_true',
                        help='run nothing: render the page from the existing results file')
    parser.add_argument('--blas-threads', type=int, default=None,
                        help='limit BLAS threads (threadpoolctl) for this run; default: as found')
    args = parser.parse_args(argv)
    common = _common()
    output, docs, figures = destinations(args, common)
    if args.from_results:
        results = _load(output)
        if results is None:
            parser.error(f'{output} is missing or not a results file')
        render_docs(results, docs)
        print(f'rendered {docs} from {output}', file=sys.stderr)
        return 0
    names = [name for name in NAMES if name in args.only] if args.only else list(NAMES)
    results = run_suite(names, args.quick, figures, output, args.blas_threads)
    render_docs(results, docs)
    print(f"wrote {output} and {docs} in {results['elapsed_s']:.1f} s", file=sys.stderr)
    failed = [name for name, _, _, own in SECTIONS
              if own and name in names and results['sections'][name].get('status') == 'error']
    return 1 if failed else 0


if __name__ == '__main__':
    sys.exit(main())
