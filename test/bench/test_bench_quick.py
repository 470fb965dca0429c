"""
The benchmark suite's quick mode runs end to end and renders its report.

Only the structure is checked (sections, keys, finite numbers, files, the
rendered page), never a timing: wall-clock figures depend on the machine.
"""

import json
import math
import os
import re
import subprocess
import sys

import pytest
from support.paths import ROOT

RUN_ALL = os.path.join(ROOT, 'bench', 'run_all.py')
OWN = ('gramians', 'horizon', 'queries', 'trajectories')
EXTERNAL = ('node', 'montecarlo', 'feedback', 'params', 'schedule')
STATUSES = {'ok', 'missing', 'error', 'skipped'}
TARGET_STATUSES = {'PASS', 'MISS', 'NOT MEASURED'}


def _strict_constant(name):
    raise ValueError(f'non-standard JSON constant {name}')


@pytest.fixture(scope='module')
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp('bench')
    paths = {'results': out / 'results.json', 'docs': out / 'docs' / 'benchmarks.md',
             'figures': out / 'figures'}
    command = [sys.executable, RUN_ALL, '--quick', '--output', str(paths['results']),
               '--docs', str(paths['docs']), '--figures', str(paths['figures'])]
    proc = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-6000:]
    with open(paths['results']) as handle:
        results = json.load(handle, parse_constant=_strict_constant)
    return paths, results


def _summaries(node, where=''):
    """Yield (path, dict) for every median/min/max summary inside ``node``."""
    if isinstance(node, dict):
        if {'median', 'min', 'max'} <= set(node):
            yield where, node
        for key, value in node.items():
            yield from _summaries(value, f'{where}.{key}')
    elif isinstance(node, list):
        for index, value in enumerate(node):
            yield from _summaries(value, f'{where}[{index}]')


def test_top_level(quick_run):
    _, results = quick_run
    assert results['schema'] == 1
    assert results['quick'] is True
    env = results['environment']
    for key in ('cpu_model', 'logical_cpus', 'python', 'numpy', 'scipy', 'blas', 'env'):
        assert key in env
    assert 'OPENBLAS_CORETYPE' in env['env'] and 'OPENBLAS_L2_SIZE' in env['env']
    assert set(results['sections']) == set(OWN + EXTERNAL)


def test_own_sections(quick_run):
    _, results = quick_run
    for name in OWN:
        section = results['sections'][name]
        assert section['status'] == 'ok', section.get('traceback')
        assert section['quick'] is True
        assert section['command'].startswith('python bench/run_all.py')
        assert 'environment' in section and 'load' in section
        assert section['targets'], name
        for item in section['targets']:
            assert item['status'] in TARGET_STATUSES
            assert {'text', 'limit', 'unit', 'sense', 'measured', 'basis'} <= set(item)
        assert section['figures'], name
        for path in section['figures']:
            full = path if os.path.isabs(path) else os.path.join(ROOT, path)
            assert os.path.getsize(full) > 1000, path


def test_external_sections_recorded(quick_run):
    _, results = quick_run
    for name in EXTERNAL:
        section = results['sections'][name]
        assert section['status'] in STATUSES
        if section['status'] != 'ok':
            assert section.get('reason') or section.get('error')


def test_numbers_finite(quick_run):
    _, results = quick_run
    count = 0
    for name in OWN:
        for where, summary in _summaries(results['sections'][name], name):
            values = [summary['median'], summary['min'], summary['max']]
            values += summary.get('samples', [])
            assert all(isinstance(v, (int, float)) and math.isfinite(v) for v in values), where
            assert summary['min'] <= summary['median'] <= summary['max'], where
            count += 1
    assert count > 50


def test_section_contents(quick_run):
    _, results = quick_run
    sections = results['sections']
    assert {row['n'] for row in sections['gramians']['timing']} >= {10, 50}
    for row in sections['gramians']['timing']:
        assert {'ours', 'paper', 'floor'} <= set(row['time_s'])
    assert len(sections['gramians']['accuracy']) >= 3
    assert max(row['steps'] for row in sections['horizon']['rows']) == 10**6
    assert any('speedup' in row for row in sections['horizon']['rows'])
    assert {row['n'] for row in sections['queries']['rows']} >= {2, 20, 200}
    assert sections['queries']['sweep']['points'] == 10**4
    assert any(row['steps'] == 10**5 for row in sections['trajectories']['rows'])


def test_docs_rendered(quick_run):
    paths, results = quick_run
    text = paths['docs'].read_text(encoding='utf-8')
    assert text.startswith('# Benchmarks')
    for index in range(1, 7):
        assert f'\n## {index}. ' in text
    for name in OWN:
        assert f'--only {name}' in text
        for item in results['sections'][name]['targets']:
            assert f"**{item['status']}**" in text
    links = re.findall(r'!\[[^\]]*\]\(([^)]+)\)', text)
    assert len(links) >= 6
    for link in links:
        assert os.path.exists(os.path.join(paths['docs'].parent, link)), link


def test_render_only_reproduces_docs(quick_run, tmp_path):
    paths, _ = quick_run
    again = tmp_path / 'again.md'
    proc = subprocess.run([sys.executable, RUN_ALL, '--render-only', '--output',
                           str(paths['results']), '--docs', str(again)],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-4000:]
    first = paths['docs'].read_text(encoding='utf-8')
    # Image links are relative to each page's directory; compare without them.
    strip = re.compile(r'!\[[^\]]*\]\([^)]+\)')
    assert strip.sub('', again.read_text(encoding='utf-8')) == strip.sub('', first)
