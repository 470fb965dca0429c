"""
Figures and a Markdown summary of a validation run (matplotlib, Agg backend).

Kept outside :mod:`qeelgs_ros.engine`, which needs only numpy and scipy.  The
figures are drawn on :class:`matplotlib.figure.Figure` objects with the Agg
canvas, so no global backend is switched and no window is opened.
"""

import math
import os

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
import numpy as np
from scipy.stats import norm

from .feedback import feedback_answer
from .halfspace import check_halfspace
from .outcome import SE_MULTIPLE
from .request import baseline_arguments
from .sampling import sampling_curve
from .simulations import SimulationCache
from .. import simulation
from ..engine import ModelError
from ..engine.feedback_tradeoff import tradeoff
from ..simulation.closed_loop import ENERGY

#: File names of the figures (prefixed by ``name_`` when a name is given).
FIGURES = ('tradeoff', 'feedback', 'horizon', 'sampling', 'histogram')
#: Number of simulated points on the trade-off curve.
TRADEOFF_POINTS = 5


def _new_figure(rows=1, height=4.2):
    figure = Figure(figsize=(7.0, height * rows / (1.3 if rows > 1 else 1.0)), dpi=110)
    FigureCanvasAgg(figure)
    return figure


def _targets(setup, count=TRADEOFF_POINTS):
    """Target probabilities of the simulated points: from near p0 to beyond p1, with p1."""
    p0, p1 = setup.baseline.p, setup.target.p
    end = 1.0 - (1.0 - p1) / 3.0 if p1 >= p0 else p1 / 3.0
    grid = p0 + (end - p0) * np.linspace(1.0, count - 1.0, count - 1) / (count - 1.0)
    return np.array(sorted(set(np.round(np.append(grid, p1), 12))))


def tradeoff_data(report, paths=None, seed=None, progress=None, should_stop=None,
                  count=TRADEOFF_POINTS):
    """
    ``E_min(p1)`` on a fine grid and simulated probabilities of the plans for a few p1.

    Each point simulates the optimal ZOH plan for its target on the exact chain
    and estimates ``P(w^T X_T >= a)`` with its binomial SE.

    Returns
    -------
    dict
        ``curve_p`` and ``curve_e`` (arrays), ``targets``, ``energies``, ``estimates``
        and ``se`` (arrays of the simulated points).

    """
    setup = report.setup
    paths = int(paths or report.paths)
    seed = report.seed if seed is None else seed
    baseline = baseline_arguments(setup.baseline)
    p0, p1 = setup.baseline.p, setup.target.p
    end = 1.0 - (1.0 - p1) / 3.0 if p1 >= p0 else p1 / 3.0
    curve_p = np.linspace(p0, end, 200)[1:]
    curve_e = np.array([setup.solver.min_energy(p1=p, **baseline).e_min for p in curve_p])
    targets = _targets(setup, count)
    model = setup.model
    statistic = {'event': simulation.halfspace(model.w, model.threshold)}
    energies, estimates, errors = [], [], []
    for index, target in enumerate(targets):
        plan = setup.solver.plan(p1=float(target), **baseline)

        def step(fraction, estimate, se, index=index):
            if progress is not None:
                progress((index + fraction) / len(targets), estimate, se)
        result = simulation.simulate_zoh(
            setup.chain, plan.u, paths, seed=np.random.SeedSequence(seed, spawn_key=(8, index)),
            statistics=statistic, x0=model.x0, P0=model.P0, progress=step,
            should_stop=should_stop)
        energies.append(setup.solver.min_energy(p1=float(target), **baseline).e_min)
        estimates.append(result['event'].value)
        errors.append(result['event'].se)
    return {'curve_p': curve_p, 'curve_e': curve_e, 'targets': targets,
            'energies': np.array(energies), 'estimates': np.array(estimates),
            'se': np.array(errors)}


def plot_tradeoff(data, setup, run=''):
    """E_min against p1 with the simulated points, and their deviations in SE."""
    figure = _new_figure(rows=2)
    top, bottom = figure.subplots(2, 1, sharex=True, gridspec_kw={'height_ratios': [2.2, 1]})
    top.plot(data['curve_p'], data['curve_e'], color='C0',
             label='E_min(p1), quantile-energy equality')
    top.errorbar(data['estimates'], data['energies'], xerr=SE_MULTIPLE * data['se'], fmt='o',
                 color='C3', capsize=3,
                 label=f'simulated P(w^T X_T >= a) of each plan, +-{SE_MULTIPLE:g} SE')
    top.axvline(setup.target.p, color='0.6', lw=0.8, ls=':')
    top.set_ylabel('energy E (KL, dimensionless)')
    top.set_title(_titled(f'Energy-probability trade-off (p0 = {setup.baseline.p:.4g})', run),
                  fontsize=10)
    top.legend(loc='upper left', fontsize=8)
    # A point without its rarer outcome has SE 0: it has no deviation in SE to show.
    deviation = data['estimates'] - data['targets']
    z = np.divide(deviation, data['se'], out=np.full_like(deviation, np.nan),
                  where=data['se'] > 0)
    bottom.axhspan(-SE_MULTIPLE, SE_MULTIPLE, color='C2', alpha=0.12,
                   label=f'pass band +-{SE_MULTIPLE:g} SE')
    bottom.axhline(0.0, color='0.5', lw=0.8)
    bottom.plot(data['targets'], z, 'o', color='C3')
    bottom.set_ylim(-1.5 * SE_MULTIPLE, 1.5 * SE_MULTIPLE)
    bottom.set_xlabel('target probability p1')
    bottom.set_ylabel('(p_hat - p1) / SE')
    bottom.legend(loc='lower right', fontsize=8)
    figure.tight_layout()
    return figure


def feedback_data(report, points=200):
    """
    Open-loop and feedback energies against p1 (continuous), the kl floor, and check 8.

    Returns
    -------
    dict
        ``p1``, ``open``, ``feedback``, ``kl`` (arrays over p1 from p0 to beyond the
        target); ``answer`` (the closed-loop answer of the request: its sampled
        energies); ``simulated`` (check 8's ``(event, energy)`` estimates, or None).

    """
    setup = report.setup
    p0, p1 = setup.baseline.p, setup.target.p
    end = 1.0 - (1.0 - p1) / 3.0 if p1 >= p0 else p1 / 3.0
    targets = np.linspace(p0, end, points + 1)[1:]
    cache = setup.solver.cache
    horizon = setup.model.horizon
    curve = tradeoff(setup.model, cache.effort, cache.horizon(horizon), setup.baseline,
                     p1=targets)
    closed = report.data.get('feedback')
    simulated = None
    if closed is not None:
        simulated = (closed.result['event'], closed.result[ENERGY])
    answer = closed.answer if closed is not None else feedback_answer(setup)
    return {'p1': np.asarray(curve.p1), 'open': np.asarray(curve.e_open),
            'feedback': np.asarray(curve.e_feedback), 'kl': np.asarray(curve.kl),
            'answer': answer, 'simulated': simulated}


def plot_feedback(data, setup, run=''):
    """Open-loop and feedback energy against p1 with the kl floor dashed, and check 8's point."""
    figure = _new_figure()
    axes = figure.subplots()
    axes.plot(data['p1'], data['open'], color='C0', label='open loop E_min(p1), continuous')
    axes.plot(data['p1'], data['feedback'], color='C1',
              label='feedback e_min_feedback(p1), continuous')
    axes.plot(data['p1'], data['kl'], color='0.35', ls='--', label='kl(p1 || p0) floor')
    result = data['answer'].result
    p1, dt = setup.target.p, setup.sample_time
    axes.plot([p1], [result.e_min_zoh], 's', color='C0', mfc='none',
              label=f'open-loop ZOH plan, dt = {dt:.3g} s')
    axes.plot([p1], [result.e_min_feedback_zoh], 's', color='C1', mfc='none',
              label=f'sampled feedback optimum, dt = {dt:.3g} s')
    if data['simulated'] is not None:
        event, energy = data['simulated']
        axes.errorbar([event.value], [energy.value], xerr=[SE_MULTIPLE * event.se],
                      yerr=[SE_MULTIPLE * energy.se], fmt='o', color='C3', capsize=3,
                      label=f'simulated closed loop, +-{SE_MULTIPLE:g} SE')
    axes.axvline(p1, color='0.6', lw=0.8, ls=':')
    return _labelled(figure, axes, 'target probability p1', 'energy E (KL, dimensionless)',
                     f'Feedback against open loop (p0 = {setup.baseline.p:.4g})', run,
                     grid=True)


def horizon_data(report, points=40):
    """
    ``E_min`` against the horizon T, and the ZOH energy at the model's sample time.

    Returns
    -------
    dict
        ``T``, ``e_min``, ``T_zoh``, ``e_zoh`` (arrays) and ``T0`` (the configured horizon).

    """
    setup = report.setup
    model = setup.model
    probabilities = setup.probabilities
    continuous = setup.solver.with_model(model.replace(sample_time=None))
    horizons, energies = [], []
    for horizon in model.horizon * np.geomspace(0.1, 3.0, points):
        try:
            energies.append(continuous.min_energy(horizon=float(horizon), **probabilities).e_min)
            horizons.append(horizon)
        except ModelError:
            continue
    steps = np.unique(np.round(np.geomspace(1, 3 * setup.steps, points)).astype(int))
    zoh_horizons, zoh = [], []
    for count in steps:
        try:
            zoh.append(setup.solver.min_energy(horizon=float(count * setup.sample_time),
                                               **probabilities).e_min_zoh)
            zoh_horizons.append(count * setup.sample_time)
        except ModelError:
            continue
    return {'T': np.array(horizons), 'e_min': np.array(energies), 'T_zoh': np.array(zoh_horizons),
            'e_zoh': np.array(zoh), 'T0': model.horizon}


def plot_horizon(data, setup, run=''):
    """E_min(T) and E_zoh(T) on log axes, the configured horizon marked."""
    figure = _new_figure()
    axes = figure.subplots()
    axes.loglog(data['T'], data['e_min'], color='C0', label='E_min(T), continuous')
    if len(data['T_zoh']):
        axes.loglog(data['T_zoh'], data['e_zoh'], '.', color='C1', ms=5,
                    label=f'E_zoh(T), dt = {setup.sample_time:.3g} s')
    axes.axvline(data['T0'], color='0.6', lw=0.8, ls=':',
                 label=f'configured T = {data["T0"]:.3g} s')
    return _labelled(figure, axes, 'horizon T [s]', 'minimal energy E',
                     f'Energy against horizon (p0 = {setup.baseline.p:.4g} -> p1 = '
                     f'{setup.target.p:.4g})', run, grid=True)


def run_label(report, source):
    """Return what a figure says about its run: the parameter file, paths and seed."""
    return f'{source}: {report.paths} paths, seed {report.seed}'


def _titled(title, run):
    """Return the title, with the run on a second line when there is one."""
    return f'{title}\n{run}' if run else title


def _labelled(figure, axes, xlabel, ylabel, title, run='', grid=False):
    """Label the axes, add the legend (and a grid), lay out; return the figure."""
    axes.set_xlabel(xlabel)
    axes.set_ylabel(ylabel)
    axes.set_title(_titled(title, run), fontsize=10)
    axes.legend(fontsize=8)
    if grid:
        axes.grid(True, which='both', alpha=0.3)
    figure.tight_layout()
    return figure


def plot_sampling(curve, setup, run=''):
    """E_zoh(dt)/E_min and E_discrete(dt)/E_min with the paper's rule of thumb marked."""
    figure = _new_figure()
    axes = figure.subplots()
    axes.semilogx(curve.sample_times, curve.zoh / curve.e_min, 'o-', color='C0', ms=4,
                  label='E_zoh(dt) / E_min (continuous energy of ZOH inputs)')
    axes.semilogx(curve.sample_times, curve.discrete / curve.e_min, 's--', color='C1', ms=3,
                  label='E_discrete(dt) / E_min (chain KL metric)')
    axes.axhline(1.0, color='0.4', lw=0.8)
    axes.axhline(1.05, color='C3', lw=0.8, ls=':', label='+5 %')
    if math.isfinite(curve.rule):
        axes.axvline(curve.rule, color='C2', lw=1.0, ls='--',
                     label=f'rule of thumb 0.2/||A|| = {curve.rule:.3g} s')
    return _labelled(figure, axes, 'sample time dt [s]', 'energy / E_min',
                     'Sampled energy against the continuous minimum', run, grid=True)


def plot_histogram(histograms, setup, run=''):
    """Histogram of ``w^T X_T`` with and without the plan, with the predicted densities."""
    figure = _new_figure()
    axes = figure.subplots()
    baseline, plan = histograms['baseline'], histograms['plan']
    edges = baseline.edges
    centers = 0.5 * (edges[1:] + edges[:-1])
    width = np.diff(edges)
    axes.bar(centers, baseline.density(), width=width, color='C0', alpha=0.45,
             label=f'U = 0 ({baseline.total} paths)')
    axes.bar(centers, plan.density(), width=width, color='C1', alpha=0.45,
             label=f'optimal ZOH plan ({plan.total} paths)')
    x = np.linspace(edges[0], edges[-1], 400)
    mean0, sd, shift = setup.mean0, setup.sd, setup.energy.shift
    axes.plot(x, norm.pdf(x, mean0, sd), color='C0', lw=1.2, label='predicted N(m0, v)')
    axes.plot(x, norm.pdf(x, mean0 + shift, sd), color='C1', lw=1.2,
              label='predicted N(m0 + delta, v)')
    axes.axvline(setup.model.threshold, color='k', lw=1.0, ls='--',
                 label=f'threshold a = {setup.model.threshold:.4g}')
    return _labelled(figure, axes, 'w^T X_T', 'density',
                     f'Terminal statistic: p0 = {setup.baseline.p:.4g}, p1 = {setup.target.p:.4g}',
                     run)


def _save(figure, path):
    figure.savefig(path, format='png')
    return path


def _markdown(report, source, files):
    setup = report.setup
    energy = setup.energy
    lines = [
        f'# Validation report: {source}',
        '',
        f'Request: p0 = {setup.baseline.p:.10g} -> p1 = {setup.target.p:.10g}; '
        f'E_min = {energy.e_min:.12g}, R_T^2 = {energy.r2:.10g}, '
        f'E_zoh = {energy.e_min_zoh:.10g}, E_discrete = {energy.e_min_discrete:.10g}; '
        f'T = {setup.model.horizon:g} s, dt = {setup.sample_time:.6g} s (N = {setup.steps}), '
        f'threshold a = {setup.model.threshold:.10g}.',
        '',
        f'{report.paths} paths per simulation, seed {report.seed}; statistical checks pass '
        f'when the prediction lies within {SE_MULTIPLE:g} standard errors. Overall: '
        f'**{report.status.upper()}**.',
        '',
        '| # | check | value | expected | SE | result |',
        '|---|---|---|---|---|---|',
    ]
    for check in report.checks:
        se = '' if check.se is None else f'{check.se:.2e}'
        value = '-' if check.value is None or not math.isfinite(check.value) \
            else f'{check.value:.8g}'
        lines.append(f'| {check.number} | {check.name} | {value} | {check.relation} '
                     f'{check.expected:.8g} | {se} | {check.status.upper()} |')
    if report.paths_needed is not None:
        lines += ['', f'Inconclusive checks have too few paths to decide; `--paths '
                  f'{report.paths_needed}` would decide them. That is not a failure of the '
                  'engine.']
    lines += ['', '## What each check compared', '']
    lines += [f'- **{check.name}**: {check.detail}' for check in report.checks]
    if setup.notes:
        lines += ['', '## Notes', ''] + [f'- {note}' for note in setup.notes]
    captions = {
        'tradeoff': 'Energy-probability trade-off: E_min against p1 with simulated points',
        'feedback': 'Feedback against open loop: energies against p1, the kl floor dashed',
        'horizon': 'Minimal energy against the horizon T',
        'sampling': 'Sampled energies against the sample time, rule of thumb marked',
        'histogram': 'Histogram of w^T X_T with and without the plan',
    }
    lines += ['', '## Figures', '']
    for key in FIGURES:
        if key in files:
            lines += [f'![{captions[key]}]({os.path.basename(files[key])})', '']
    return '\n'.join(lines) + '\n'


def write_report(report, directory, name=None, source=None, progress=None, should_stop=None):
    """
    Write ``report.md`` and the five PNG figures of a validation into ``directory``.

    Parameters
    ----------
    report : ValidationReport
        The run to report (:func:`qeelgs_ros.validation.run_validation`).
    directory : str
        Created when missing.
    name : str, optional
        Prefix of the figure files (``name_tradeoff.png`` ...).
    source : str, optional
        What was validated (the parameter file), for the title.
    progress : callable, optional
        ``progress(fraction, estimate, se)`` of the trade-off simulations.
    should_stop : callable, optional
        Checked between chunks of paths.

    Returns
    -------
    dict of str to str
        Paths of 'report' and of each figure.

    """
    os.makedirs(directory, exist_ok=True)
    setup = report.setup
    prefix = f'{name}_' if name else ''
    files = {}

    def path(key):
        return os.path.join(directory, f'{prefix}{key}.png')

    def part(start, width):
        if progress is None:
            return None
        return lambda fraction, estimate, se: progress(start + width * fraction, estimate, se)

    histograms = report.data.get('histograms')
    if histograms is None:
        cache = SimulationCache()
        check_halfspace(setup, report.paths, report.seed, cache=cache, progress=part(0.0, 0.2),
                        should_stop=should_stop)
        histograms = cache.histograms()
    trade = tradeoff_data(report, progress=part(0.2, 0.8), should_stop=should_stop)
    run = run_label(report, source or 'model')
    files['tradeoff'] = _save(plot_tradeoff(trade, setup, run), path('tradeoff'))
    files['feedback'] = _save(plot_feedback(feedback_data(report), setup, run),
                              path('feedback'))
    files['horizon'] = _save(plot_horizon(horizon_data(report), setup, run), path('horizon'))
    curve = report.data.get('sampling') or sampling_curve(setup)
    files['sampling'] = _save(plot_sampling(curve, setup, run), path('sampling'))
    files['histogram'] = _save(plot_histogram(histograms, setup, run), path('histogram'))
    report_path = os.path.join(directory, 'report.md')
    with open(report_path, 'w', encoding='utf-8') as stream:
        stream.write(_markdown(report, source or 'model', files))
    files['report'] = report_path
    if progress is not None:
        progress(1.0, math.nan, math.nan)
    return files
