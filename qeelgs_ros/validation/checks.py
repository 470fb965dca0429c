"""
Independent validation of the engine by simulating the controlled stochastic system.

Seven checks compare what the engine predicts with what happens to simulated
paths (:mod:`.montecarlo`), or test an inequality the theory guarantees:

1. Halfspace probability under the optimal ZOH plans (both metrics) on the
   exact sampled chain (``A_d``, ``B_d``, ``Sigma_d`` from the solver's cache)
   must be p1, and without control p0.
2. The continuous matched filter ``u*(t)`` on a fine grid must reach p1 too.
3. KL-energy identity (Proposition 1): the Girsanov log-likelihood ratio of the
   fine-grid paths estimates ``D_KL(P_u || P_0)``, to be compared with the
   continuous ``E(u*) = E_min``; on the sampled chain, with the chain's metric
   ``1/2 sum U^T M_d U`` (ERRATA 3: the two discrete energies differ in general).
4. Optimality: random admissible inputs with the same terminal mean shift never
   cost less than ``E_min``.
5. Beyond halfspaces: interval and ball events never need less energy than the
   Borell-Sudakov-Tsirelson bound (Lemma 1), and the computed inputs reach p1.
6. Random directions and stress plants (near-singular M, weak and unreachable
   directions, random initial state): prediction and simulation agree, or the
   engine says "unreachable".
7. Sampling: ``E_zoh(dt) >= E_min`` and ``E_discrete(dt) <= E_zoh(dt)`` over a
   range of dt, with the paper's rule of thumb ``dt <= 0.2 / ||A||`` marked.

A statistical check passes when the prediction lies within
:data:`SE_MULTIPLE` standard errors of the estimate; with 22 such tests in a
full run, the chance of a false alarm is about 22 * 6.3e-5 = 1.4e-3.
Every check is seeded from ``SeedSequence(seed)`` with its own spawn key, so a
seed gives the same numbers whichever checks are run.
"""

from dataclasses import dataclass, field
import math
from typing import Callable, Optional, Tuple

import numpy as np
import scipy.linalg
from scipy.optimize import brentq
from scipy.special import ndtr, ndtri
from scipy.stats import chi2, ncx2

from ..engine.equality import Probability, resolve
from ..engine.model import Model, ModelError
from ..engine.solver import Solver
from ..simulation import montecarlo
from ..simulation.montecarlo import Estimate, Stopped

#: A statistical check passes when ``|estimate - expected| <= SE_MULTIPLE * SE``.
SE_MULTIPLE = 4.0
#: Default number of simulated paths per simulation.
DEFAULT_PATHS = 200_000
#: Largest number of paths accepted.
MAX_PATHS = 10 ** 10
#: Sample time chosen when the model has none: ``T / DEFAULT_STEPS``.
DEFAULT_STEPS = 100
#: A proportion is tested only when both outcomes are expected and seen this often.
MIN_EVENTS = 10
#: Fine grid of checks 2 and 3: refined until the estimated bias is below this many SE.
BIAS_FRACTION = 0.1
MIN_FINE_STEPS = 16
MAX_FINE_STEPS = 1 << 15
#: Grid of the optimality check (piecewise-constant inputs on ``T / OPTIMALITY_STEPS``).
OPTIMALITY_STEPS = 1000
OPTIMALITY_TRIALS = 300
#: Relative tolerance of the deterministic inequalities (rounding only).
ENERGY_RTOL = 1e-9
#: Random directions of check 6.
RANDOM_DIRECTIONS = 5
#: Relative size of the nearly parallel extra input column (near-singular, truncated M).
NEAR_SINGULAR = 1e-4
TRUNCATED = 1e-9
#: Coupling of the extra state of the weak and the unreachable direction.
WEAK_COUPLING = 1e-3
UNREACHABLE_COUPLING = 1e-9
#: Interval lengths of check 5, as multiples of the shortest feasible one.
INTERVAL_LENGTHS = (1.1, 1.5, 3.0)
#: Numbers of steps T / dt of the sampling curve (check 7).
SAMPLING_STEPS = (1, 2, 3, 4, 5, 8, 10, 16, 20, 25, 40, 50, 80, 100, 200, 500, 1000)
#: The paper's sampling rule of thumb ``dt <= RULE_OF_THUMB / ||A||``.
RULE_OF_THUMB = 0.2

#: Number -> title of the seven checks.
CHECKS = {
    1: 'halfspace probability under the ZOH plan and without control',
    2: 'continuous matched filter on a fine grid',
    3: 'KL-energy identity (Proposition 1)',
    4: 'optimality against random admissible inputs',
    5: 'interval and ball events (Lemma 1)',
    6: 'random directions and stress plants',
    7: 'sampling: E_zoh(dt) and E_discrete(dt) against E_min',
}


@dataclass(frozen=True)
class Check:
    """
    The outcome of one comparison.

    Attributes
    ----------
    name : str
        Short identifier, e.g. 'halfspace_plan'.
    passed : bool
    value : float
        The measured figure (an estimate, a margin or a ratio).
    expected : float
        What the engine or the theory predicts for it.
    se : float or None
        Standard error of ``value`` when it is statistical.
    detail : str
        One sentence on what was compared and how.
    number : int
        The check (1-7) it belongs to.
    relation : str
        How value and expected are compared: '~' (within ``SE_MULTIPLE`` SE),
        '>=', '<=' or '=='.

    """

    name: str
    passed: bool
    value: float
    expected: float
    se: Optional[float] = None
    detail: str = ''
    number: int = 0
    relation: str = '~'

    def to_dict(self):
        """Plain dict; non-finite numbers become None."""
        return {'name': self.name, 'number': self.number, 'passed': bool(self.passed),
                'value': _finite(self.value), 'expected': _finite(self.expected),
                'se': _finite(self.se), 'relation': self.relation, 'detail': self.detail}


def _finite(value):
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


@dataclass(frozen=True)
class ValidationSetup:
    """
    The request being validated, with an event threshold consistent with p0.

    Attributes
    ----------
    solver : Solver
        Solver of the validated model: the given one, with a sample time added
        when it had none and ``event.threshold`` moved so that
        ``P(w^T X_T >= threshold) = p0`` when p0 was given.
    probabilities : dict
        ``p1``, ``q1``, ``p0``, ``q0`` as given (None when absent).
    target, baseline : Probability
    energy : EnergyResult
        ``solver.min_energy`` of the request.
    mean0 : float
        ``w^T e^{A T} x0``, the mean of ``w^T X_T`` without control.
    notes : tuple of str
        What the validation chose (sample time, threshold).

    """

    solver: Solver
    probabilities: dict
    target: Probability
    baseline: Probability
    energy: object
    mean0: float
    notes: Tuple[str, ...] = ()

    @property
    def model(self):
        """Return the validated :class:`Model`."""
        return self.solver.model

    @property
    def sample_time(self):
        """ZOH sample time dt [s]."""
        return self.model.sample_time

    @property
    def steps(self):
        """Return the number of ZOH steps N = T / dt."""
        return self.model.steps

    @property
    def chain(self):
        """Return the exact ZOH chain of the solver's cache: ``A_d``, ``B_d``, ``Sigma_d``."""
        return self.solver.cache.sampled(self.model.horizon, self.sample_time).chain

    @property
    def sd(self):
        """Return the standard deviation of ``w^T X_T`` (with ``Psi P0 Psi^T``)."""
        return math.sqrt(self.energy.w_v_w)


def _terminal_mean(solver, w, horizon):
    """``w^T e^{A T} x0``: the mean of ``w^T X_T`` without control."""
    transition = solver.cache.horizon(horizon).transition
    return float(np.asarray(w) @ transition @ solver.model.x0)


def baseline_arguments(baseline):
    """``p0`` or ``q0`` keywords carrying a :class:`Probability` at full accuracy."""
    if baseline.p <= baseline.q:
        return {'p0': baseline.p, 'q0': None}
    return {'p0': None, 'q0': baseline.q}


def prepare(solver, p1=None, q1=None, p0=None, q0=None):
    """
    Set up the validation of one request.

    Without a sample time in the model, ``T / DEFAULT_STEPS`` is used.  When p0
    (or q0) is given, the event threshold becomes
    ``a = w^T e^{A T} x0 - Phi^-1(p0) sqrt(w^T V w)`` so that the simulated
    uncontrolled system has exactly that baseline.

    Returns
    -------
    ValidationSetup

    Raises
    ------
    ModelError
        Bad probabilities, or an unreachable direction with ``p1 != p0``.

    """
    model = solver.model
    notes = []
    if model.sample_time is None:
        dt = model.horizon / DEFAULT_STEPS
        model = model.replace(sample_time=dt)
        notes.append(f'the model has no sample time; T/{DEFAULT_STEPS} = {dt:.6g} s is used')
    target = resolve('p1', p1, q1)
    if target is None:
        raise ModelError('p1', 'give the target probability p1 or its complement q1')
    solver = solver.with_model(model)
    horizon = model.horizon
    mean0 = _terminal_mean(solver, model.w, horizon)
    sd = math.sqrt(solver.snr().w_v_w)
    baseline = resolve('p0', p0, q0)
    if baseline is not None:
        threshold = mean0 - baseline.z * sd
        model = model.replace(threshold=threshold)
        solver = solver.with_model(model)
        notes.append(f'event threshold a = {threshold:.10g} gives P(w^T X_T >= a) = p0 '
                     'without control')
    else:
        baseline = Probability.from_z((mean0 - model.threshold) / sd)
    probabilities = {'p1': p1, 'q1': q1, 'p0': p0, 'q0': q0}
    energy = solver.min_energy(**probabilities)
    if not energy.feasible:
        raise ModelError('w', energy.reason)
    return ValidationSetup(solver=solver, probabilities=probabilities, target=target,
                           baseline=baseline, energy=energy, mean0=mean0, notes=tuple(notes))


def _seed(seed, *key):
    return np.random.SeedSequence(int(seed), spawn_key=tuple(int(k) for k in key))


def _check_paths(paths):
    if isinstance(paths, bool) or not float(paths).is_integer() or not 1 <= paths <= MAX_PATHS:
        raise ModelError('paths', f'must be an integer in [1, {MAX_PATHS}], got {paths!r}')
    return int(paths)


# -- progress bookkeeping ----------------------------------------------------------------------


class _Tracker:
    """Maps the progress of successive simulations onto one ``[0, 1]`` scale."""

    def __init__(self, callback, total):
        self.callback = callback
        self.total = max(float(total), 1.0)
        self.done = 0.0
        self.held = None

    def simulation(self, cost, primary=True):
        """Return the simulator's callback for a simulation of ``cost`` path-steps."""
        if self.callback is None:
            return None
        start = self.done

        def report(fraction, estimate, se):
            if primary:
                self.held = (estimate, se)
            shown = (estimate, se) if primary or self.held is None else self.held
            self.callback(min(1.0, (start + fraction * cost) / self.total), *shown)
        return report

    def advance(self, cost):
        self.done += cost


def _stop_requested(should_stop):
    if should_stop is not None and should_stop():
        raise Stopped(None)


# -- statistics helpers ------------------------------------------------------------------------


def _statistical(name, number, estimate, expected, detail):
    """Return a '~' check: within ``SE_MULTIPLE`` SE, and enough events for a proportion."""
    deviation = abs(estimate.value - expected)
    passed = math.isfinite(deviation) and deviation <= SE_MULTIPLE * estimate.se
    if estimate.kind == 'proportion':
        seen = estimate.paths * min(estimate.value, 1.0 - estimate.value)
        wanted = estimate.paths * min(expected, 1.0 - expected)
        if min(seen, wanted) < MIN_EVENTS:
            passed = False
            detail += (f'; too few paths for this probability ({seen:.0f} events seen, '
                       f'{wanted:.3g} expected, at least {MIN_EVENTS} needed): increase --paths')
    z = estimate.z(expected)
    return Check(name=name, passed=bool(passed), value=estimate.value, expected=expected,
                 se=estimate.se, detail=f'{detail}; z = {z:+.2f}', number=number)


def _aggregate(name, number, cases, detail):
    """One '~' check for several estimates: the worst (largest |z|) is shown."""
    checks = [_statistical(name, number, estimate, target, text)
              for estimate, target, text in cases]
    worst = max(range(len(cases)), key=lambda i: abs(cases[i][0].z(cases[i][1])))
    summary = '; '.join(f'{text}: {estimate.value:.6g} +- {estimate.se:.2g}'
                        for estimate, _, text in cases)
    shown = checks[worst]
    return Check(name=name, passed=all(c.passed for c in checks), value=shown.value,
                 expected=shown.expected, se=shown.se,
                 detail=f'{detail}; worst case shown; {summary}', number=number)


def _density(z):
    return math.exp(-0.5 * z * z) / math.sqrt(2.0 * math.pi)


def quantile_gap_estimate(p1_estimate, p0_estimate):
    """
    Estimate the quantile gap ``Phi^-1(p1) - Phi^-1(p0)`` from two independent proportions.

    Delta method: ``SE^2 = SE_1^2 / phi(z_1)^2 + SE_0^2 / phi(z_0)^2``.

    Returns
    -------
    Estimate

    """
    z1, z0 = float(ndtri(p1_estimate.value)), float(ndtri(p0_estimate.value))
    paths = min(p1_estimate.paths, p0_estimate.paths)
    if not (math.isfinite(z1) and math.isfinite(z0)):
        return Estimate(z1 - z0, math.inf, paths)
    se = math.hypot(p1_estimate.se / _density(z1), p0_estimate.se / _density(z0))
    return Estimate(z1 - z0, se, paths)


def implied_energy(gap, r2):
    """
    Return the energy the equality assigns to an estimated quantile gap, with its SE.

    ``E = gap^2 / (2 R^2)`` and, by the delta method, ``SE_E = |gap| SE_gap / R^2``.

    Returns
    -------
    Estimate

    """
    return Estimate(0.5 * gap.value ** 2 / r2, abs(gap.value) * gap.se / r2, gap.paths)


def _histogram_edges(setup, bins=120):
    shift = setup.energy.shift
    low = min(setup.mean0, setup.mean0 + shift) - 5.0 * setup.sd
    high = max(setup.mean0, setup.mean0 + shift) + 5.0 * setup.sd
    return np.linspace(low, high, bins + 1)


# -- check 1 -----------------------------------------------------------------------------------


def _plan_simulation(setup, paths, seed, cache, tracker, should_stop):
    """Simulate the engine's ZOH plan: event, histogram and log-likelihood ratio."""
    key = 'plan'
    if cache is not None and key in cache:
        return cache[key]
    plan = setup.solver.plan(**setup.probabilities)
    result = _simulate_inputs(setup, plan.u, paths, _seed(seed, 1, 0), tracker, should_stop,
                              log_likelihood=True)
    if cache is not None:
        cache[key] = (plan, result)
    return plan, result


def _simulate_inputs(setup, inputs, paths, seed, tracker, should_stop, log_likelihood=False,
                     primary=True, statistics=None):
    model = setup.model
    chain = setup.chain
    cost = paths * setup.steps
    if statistics is None:
        statistics = {'event': montecarlo.halfspace(model.w, model.threshold)}
    histograms = {'y': (montecarlo.projection(model.w), _histogram_edges(setup))}
    result = montecarlo.simulate_zoh(
        chain, inputs, paths, seed=seed, statistics=statistics, histograms=histograms,
        x0=model.x0, P0=model.P0, log_likelihood=log_likelihood,
        progress=tracker.simulation(cost, primary) if tracker else None, should_stop=should_stop)
    if tracker:
        tracker.advance(cost)
    return result


def _baseline_simulation(setup, paths, seed, cache, tracker, should_stop):
    if cache is not None and 'baseline' in cache:
        return cache['baseline']
    zero = np.zeros((setup.steps, setup.model.input_dim))
    result = _simulate_inputs(setup, zero, paths, _seed(seed, 1, 1), tracker, should_stop,
                              primary=False)
    if cache is not None:
        cache['baseline'] = result
    return result


def _discrete_plan_simulation(setup, paths, seed, cache, tracker, should_stop):
    """Simulate Theorem 2's sequence (metric ``1/2 sum U^T M_d U``): event and chain KL."""
    if cache is not None and 'discrete_plan' in cache:
        return cache['discrete_plan']
    plan = setup.solver.plan(mode='discrete', **setup.probabilities)
    result = _simulate_inputs(setup, plan.u, paths, _seed(seed, 1, 2), tracker, should_stop,
                              log_likelihood=True, primary=False)
    if cache is not None:
        cache['discrete_plan'] = (plan, result)
    return plan, result


def check_halfspace(setup, paths=DEFAULT_PATHS, seed=0, inputs=None, progress=None,
                    should_stop=None, cache=None):
    """
    Check 1: ``P(w^T X_T >= a)`` on the simulated chain under the plan and without control.

    Simulates ``X_{k+1} = A_d X_k + B_d U_k + xi_k`` with the optimal ZOH plan U
    (``solver.plan``, metric 'zoh'), with Theorem 2's sequence (metric
    'discrete') and with ``U = 0``; each proportion must lie within
    ``SE_MULTIPLE`` binomial SE of p1 (p0 without control).  The quantile gap of
    the estimates is compared with the planned one, and the energy it implies
    with ``E_min``.

    Parameters
    ----------
    setup : ValidationSetup
        The request (:func:`prepare`).
    paths : int
        Paths per simulation.
    seed : int
        Root seed; this check draws from its own streams.
    inputs : ndarray, shape (N, m), optional
        Simulate this sequence instead of the engine's plan (e.g. a deliberately
        wrong one: the check must then fail).
    progress : callable, optional
        ``progress(fraction, estimate, se)`` within this check.
    should_stop : callable, optional
        Checked between chunks; raises :class:`Stopped`.
    cache : dict, optional
        Shares the simulations with checks 3 and the report.

    Returns
    -------
    list of Check
        'halfspace_plan', 'halfspace_discrete_plan', 'halfspace_no_control',
        'halfspace_quantile_gap'.

    """
    paths = _check_paths(paths)
    tracker = _Tracker(progress, 3 * paths * setup.steps)
    if inputs is None:
        _, planned = _plan_simulation(setup, paths, seed, cache, tracker, should_stop)
        source = 'optimal ZOH plan'
    else:
        inputs = np.asarray(inputs, dtype=float).reshape(setup.steps, setup.model.input_dim)
        planned = _simulate_inputs(setup, inputs, paths, _seed(seed, 1, 0), tracker, should_stop)
        source = 'the given input sequence'
    _, discrete = _discrete_plan_simulation(setup, paths, seed, cache, tracker, should_stop)
    baseline = _baseline_simulation(setup, paths, seed, cache, tracker, should_stop)
    dt, steps = setup.sample_time, setup.steps
    where = f'{paths} paths of the exact chain, dt = {dt:.6g} s, N = {steps}'
    energy = setup.energy
    gap = quantile_gap_estimate(planned['event'], baseline['event'])
    implied = implied_energy(gap, energy.r2)
    relative = abs(implied.value - energy.e_min) / energy.e_min if energy.e_min > 0 else 0.0
    return [
        _statistical('halfspace_plan', 1, planned['event'], setup.target.p,
                     f'P(w^T X_T >= a) under the {source}; {where}'),
        _statistical('halfspace_discrete_plan', 1, discrete['event'], setup.target.p,
                     f'P(w^T X_T >= a) under the optimal sequence of the chain metric '
                     f'(Theorem 2); {where}'),
        _statistical('halfspace_no_control', 1, baseline['event'], setup.baseline.p,
                     f'P(w^T X_T >= a) with U = 0; {where}'),
        _statistical('halfspace_quantile_gap', 1, gap, energy.z_gap,
                     'Phi^-1(p1_hat) - Phi^-1(p0_hat) against the planned quantile shift '
                     f'(delta-method SE); implied energy gap^2 / (2 R_T^2) = '
                     f'{implied.value:.8g} +- {implied.se:.2g} against E_min = '
                     f'{energy.e_min:.8g} (relative deviation {relative:.2e})'),
    ]


# -- checks 2 and 3: the continuous control on a fine grid -------------------------------------


@dataclass(frozen=True)
class FineGrid:
    """
    The continuous control discretized exactly in the noise, by Simpson in the input.

    Attributes
    ----------
    steps : int
        K fine steps of ``h = T / K``.
    chain : Discretization
        The exact chain of h (from the solver's cache).
    drift : ndarray, shape (K, n)
        Per-step responses to ``u*(t)`` (:func:`montecarlo.continuous_drift`).
    probability : float
        ``Phi(z0 + delta_K / sqrt(v))`` predicted for this grid.
    kl : float
        The fine chain's KL divergence: the exact mean of the estimator of check 3.
    bias_probability, bias_kl : float
        Change from K/2 to K steps: an upper estimate of the remaining grid bias.

    """

    steps: int
    chain: object
    drift: np.ndarray
    probability: float
    kl: float
    bias_probability: float
    bias_kl: float


def fine_grid(setup, paths=DEFAULT_PATHS, control=None):
    """
    Refine the grid of checks 2 and 3 until its bias is below ``BIAS_FRACTION`` SE.

    K doubles from ``max(N, MIN_FINE_STEPS)`` until both the predicted
    probability and the chain KL change by less than ``BIAS_FRACTION`` times
    their SE at ``paths`` paths (binomial ``sqrt(p1 q1 / paths)``,
    ``sqrt(2 KL / paths)``), or K reaches ``MAX_FINE_STEPS``.

    Parameters
    ----------
    setup : ValidationSetup
        The request (:func:`prepare`).
    paths : int
        Paths of the simulation the bias is compared with.
    control : object with ``at(times)``, optional
        The continuous input; ``solver.matched_filter`` by default.

    Returns
    -------
    FineGrid

    """
    model = setup.model
    solver = setup.solver
    if control is None:
        control = solver.matched_filter(**setup.probabilities)
    horizon = model.horizon
    se_p = math.sqrt(setup.target.p * setup.target.q / paths)

    def evaluate(steps):
        chain = solver.cache.sampled(horizon, horizon / steps).chain
        drift = montecarlo.continuous_drift(control.at, model.A, model.B, chain.A_d, horizon,
                                            steps)
        shift = float(model.w @ montecarlo.mean_shift(chain.A_d, drift))
        probability = float(ndtr(setup.baseline.z + shift / setup.sd))
        return chain, drift, probability, montecarlo.chain_kl(chain.Sigma_d, drift)

    steps = max(setup.steps, MIN_FINE_STEPS)
    previous = evaluate(steps)
    while True:
        steps *= 2
        current = evaluate(steps)
        bias_p = abs(current[2] - previous[2])
        bias_kl = abs(current[3] - previous[3])
        se_kl = math.sqrt(2.0 * max(current[3], 0.0) / paths)
        # With an effort weight R the fine chain's KL is itself the reference of check 3.
        kl_converged = model.R is not None or bias_kl <= BIAS_FRACTION * se_kl
        if (bias_p <= BIAS_FRACTION * se_p and kl_converged) or steps >= MAX_FINE_STEPS:
            break
        previous = current
    chain, drift, probability, kl = current
    return FineGrid(steps=steps, chain=chain, drift=drift, probability=probability, kl=kl,
                    bias_probability=bias_p, bias_kl=bias_kl)


def _grid(setup, paths, control, cache):
    if control is None and cache is not None:
        if 'grid' not in cache:
            cache['grid'] = fine_grid(setup, paths)
        return cache['grid']
    return fine_grid(setup, paths, control)


def _continuous_simulation(setup, paths, seed, grid, control, cache, tracker, should_stop):
    key = 'continuous'
    if control is None and cache is not None and key in cache:
        return cache[key]
    model = setup.model
    cost = paths * grid.steps
    result = montecarlo.simulate(
        grid.chain.A_d, grid.chain.Sigma_d, grid.drift, paths, seed=_seed(seed, 2),
        statistics={'event': montecarlo.halfspace(model.w, model.threshold)}, x0=model.x0,
        P0=model.P0, log_likelihood=True,
        progress=tracker.simulation(cost) if tracker else None, should_stop=should_stop)
    if tracker:
        tracker.advance(cost)
    if control is None and cache is not None:
        cache[key] = result
    return result


def check_continuous(setup, paths=DEFAULT_PATHS, seed=0, control=None, progress=None,
                     should_stop=None, cache=None):
    """
    Check 2: the continuous ``u*(t)`` simulated on a fine grid reaches p1.

    The noise is exact per fine step (``Sigma_h``); the input's response per step
    is Simpson's rule on ``u*`` evaluated by ``ContinuousControl.at``, with K
    chosen by :func:`fine_grid` so that the grid bias is below ``BIAS_FRACTION`` SE.

    Parameters
    ----------
    setup : ValidationSetup
        The request (:func:`prepare`).
    paths : int
        Paths per simulation.
    seed : int
        Root seed; this check draws from its own streams.
    control : object with ``at(times)``, optional
        Replaces the engine's matched filter (to show that a wrong one fails).
    progress, should_stop, cache
        As for :func:`check_halfspace`.

    Returns
    -------
    list of Check
        'continuous_plan'.

    """
    paths = _check_paths(paths)
    grid = _grid(setup, paths, control, cache)
    tracker = _Tracker(progress, paths * grid.steps)
    result = _continuous_simulation(setup, paths, seed, grid, control, cache, tracker, should_stop)
    h = setup.model.horizon / grid.steps
    return [_statistical(
        'continuous_plan', 2, result['event'], setup.target.p,
        f'P(w^T X_T >= a) under u*(t); {paths} paths, fine grid K = {grid.steps} '
        f'(h = {h:.3g} s), grid bias <= {grid.bias_probability:.1e}')]


def check_kl(setup, paths=DEFAULT_PATHS, seed=0, control=None, progress=None, should_stop=None,
             cache=None):
    """
    Check 3: the Girsanov estimate of ``D_KL(P_u || P_0)`` against the energy.

    Continuous: the mean log-likelihood ratio of the fine-grid paths under u*
    against ``E_min = E(u*)`` (Proposition 1; with an effort weight R the energy
    is not a KL, and the fine chain's KL is the reference instead).  Sampled:
    the chain's log-likelihood ratio under the ZOH plan against the plan's
    discrete-metric energy ``1/2 sum_k U_k^T M_d U_k`` (ERRATA 3), and under
    Theorem 2's sequence against its closed form ``E_discrete``.

    Returns
    -------
    list of Check
        'kl_continuous', 'kl_sampled_chain', 'kl_discrete_plan'.

    """
    paths = _check_paths(paths)
    grid = _grid(setup, paths, control, cache)
    cached = cache is not None and control is None and 'continuous' in cache
    planned = sum(1 for key in ('plan', 'discrete_plan') if cache is None or key not in cache)
    tracker = _Tracker(progress, paths * ((0 if cached else grid.steps) + planned * setup.steps))
    result = _continuous_simulation(setup, paths, seed, grid, control, cache, tracker, should_stop)
    llr = result[montecarlo.LOG_LIKELIHOOD_RATIO]
    energy = setup.energy
    if setup.model.R is None:
        expected = energy.e_min
        text = (f'mean Girsanov log-likelihood ratio of {paths} fine-grid paths (K = '
                f'{grid.steps}) under u* against E_min = E(u*); the fine chain KL is '
                f'{grid.kl:.8g} (grid bias <= {grid.bias_kl:.1e})')
    else:
        expected = grid.kl
        text = ('the effort weight R replaces M = B^T Sigma^-1 B, so E(u) is not a KL '
                f'divergence (E_min = {energy.e_min:.6g}); compared with the fine chain KL')
    checks = [_statistical('kl_continuous', 3, llr, expected, text)]

    plan, planned = _plan_simulation(setup, paths, seed, cache, tracker, should_stop)
    sampled = setup.solver.cache.sampled(setup.model.horizon, setup.sample_time)
    weight = sampled.chain_effort.weight
    discrete = 0.5 * float(np.einsum('ki,ij,kj->', plan.u, weight, plan.u))
    ratio = discrete / plan.energy if plan.energy > 0 else 1.0
    checks.append(_statistical(
        'kl_sampled_chain', 3, planned[montecarlo.LOG_LIKELIHOOD_RATIO], discrete,
        f'chain log-likelihood ratio under the ZOH plan against 1/2 sum U^T M_d U; the same '
        f'input costs 1/2 sum dt U^T M U = {plan.energy:.8g} in continuous time '
        f'(ratio {ratio:.6g})'))
    _, simulated = _discrete_plan_simulation(setup, paths, seed, cache, tracker, should_stop)
    checks.append(_statistical(
        'kl_discrete_plan', 3, simulated[montecarlo.LOG_LIKELIHOOD_RATIO], energy.e_min_discrete,
        'chain log-likelihood ratio under the sequence of Theorem 2 against its closed form '
        f'E_discrete = {energy.e_min_discrete:.8g} (E_min = {energy.e_min:.8g}, '
        f'E_zoh = {energy.e_min_zoh:.8g})'))
    return checks


# -- check 4 -----------------------------------------------------------------------------------


def _costates(transition, w, steps):
    """Rows ``g_k = (A_d^T)^{N-1-k} w`` by the backward recursion."""
    rows = np.empty((steps, len(w)))
    g = np.asarray(w, dtype=float)
    for k in range(steps - 1, -1, -1):
        rows[k] = g
        g = transition.T @ g
    return rows


def check_optimality(setup, trials=OPTIMALITY_TRIALS, seed=0, steps=None):
    """
    Check 4: random admissible inputs never cost less than ``E_min``.

    On a grid of ``steps`` intervals (``OPTIMALITY_STEPS`` by default), random
    piecewise-constant inputs (white, smooth, and the ZOH optimum perturbed by
    1e-4 .. 1 of its size) are projected onto the inputs with the required
    terminal mean shift ``delta = sum_k g_k^T B_d U_k``; their continuous
    energy ``1/2 sum_k dt U_k^T W U_k`` must be at least ``E_min``.

    Returns
    -------
    list of Check
        'optimality' (value: the smallest excess ``E - E_min``).

    """
    model = setup.model
    horizon = model.horizon
    steps = int(steps or max(OPTIMALITY_STEPS, setup.steps))
    dt = horizon / steps
    chain = setup.solver.cache.sampled(horizon, dt).chain
    weight = setup.solver.cache.effort.weight
    gradient = _costates(chain.A_d, model.w, steps) @ chain.B_d   # (K, m): d delta / d U_k
    target = setup.energy.shift
    rng = np.random.Generator(np.random.PCG64(_seed(seed, 4)))
    optimum = setup.solver.plan(sample_time=dt, **setup.probabilities).u
    scale = math.sqrt(float(np.mean(optimum * optimum))) or 1.0
    m = model.input_dim
    times = (np.arange(steps) + 0.5) / steps
    norm2 = float(np.sum(gradient * gradient))
    excess = []
    for trial in range(trials):
        kind = trial % 3
        if kind == 0:
            u = rng.standard_normal((steps, m))
        elif kind == 1:
            order = 1 + trial % 7
            basis = np.cos(np.pi * np.outer(times, np.arange(order)))
            u = basis @ rng.standard_normal((order, m))
        else:
            size = 10.0 ** (-4.0 + 4.0 * (trial // 3) / max(1, (trials - 1) // 3))
            u = optimum + size * scale * rng.standard_normal((steps, m))
        # Project onto {U : sum g_k^T B_d U_k = delta} (Euclidean in U).
        u = u + ((target - float(np.sum(gradient * u))) / norm2) * gradient
        excess.append(0.5 * dt * float(np.einsum('ki,ij,kj->', u, weight, u))
                      - setup.energy.e_min)
    smallest = min(excess)
    e_min = setup.energy.e_min
    floor = setup.solver.with_model(model.replace(sample_time=dt)).min_energy(
        **setup.probabilities).e_min_zoh
    passed = smallest >= -ENERGY_RTOL * max(e_min, 1e-300)
    relative = smallest / e_min if e_min > 0 else 0.0
    return [Check(
        name='optimality', passed=bool(passed), value=smallest, expected=0.0, relation='>=',
        number=4, detail=(f'smallest excess E - E_min over {trials} random admissible inputs on '
                          f'T/{steps}: {smallest:.3e} (relative {relative:.3e}); the ZOH optimum '
                          f'of this grid costs E_min + {floor - e_min:.3e}'))]


# -- check 5 -----------------------------------------------------------------------------------


def _increasing_pair(setup):
    """``(p0', p1', s)``: event C with ``P(C)`` rising from p0' to p1' as the mean moves by s."""
    gap = setup.energy.z_gap
    if gap >= 0:
        return setup.baseline.p, setup.target.p, 1.0
    return setup.baseline.q, setup.target.q, -1.0


def interval_energies(setup, lengths=INTERVAL_LENGTHS):
    """
    Intervals ``{a1 <= w^T X_T <= a2}`` with baseline p0 and the energy to reach p1.

    In standard units ``x = (w^T X_T - m0) / sqrt(v)`` the interval C = [l, l + L]
    (mirrored when p1 < p0, and the event is then its complement) has
    ``Phi(l + L) - Phi(l) = p0'``; the standardized mean shift d with
    ``Phi(l + L - d) - Phi(l - d) = p1'`` is found by root finding, and the
    least energy of that shift is ``d^2 / (2 R_T^2)``.

    Returns
    -------
    list of dict
        ``length``, ``lower``, ``upper`` (in units of ``w^T X_T``), ``shift`` d,
        ``energy``, ``margin`` (energy minus the halfspace ``E_min``), ``complement``.

    """
    low_p, high_p, sign = _increasing_pair(setup)
    shortest = 2.0 * float(ndtri(0.5 * (1.0 + high_p)))
    r2 = setup.energy.r2
    intervals = []
    for factor in lengths:
        length = factor * shortest

        def mass(start, d=0.0, length=length):
            return float(ndtr(start + length - d) - ndtr(start - d))
        start = brentq(lambda s: mass(s) - low_p, -0.5 * length, 40.0 + length, xtol=1e-14)
        d = brentq(lambda d: mass(start, d) - high_p, 0.0, start + 0.5 * length, xtol=1e-14) \
            if high_p > low_p else 0.0
        lo, hi = (start, start + length) if sign > 0 else (-start - length, -start)
        energy = 0.5 * d * d / r2 if r2 > 0 else math.inf
        intervals.append({'length': length, 'lower': setup.mean0 + setup.sd * lo,
                          'upper': setup.mean0 + setup.sd * hi, 'shift': d, 'energy': energy,
                          'margin': energy - setup.energy.e_min, 'complement': sign < 0})
    return intervals


def _square_root(matrix):
    values, vectors = np.linalg.eigh(0.5 * (matrix + matrix.T))
    return (vectors * np.sqrt(np.clip(values, 0.0, None))) @ vectors.T


def ball_energy(setup):
    """
    Find a ball in whitened terminal coordinates with baseline p0, and its least energy.

    With ``F F^T = V`` (terminal covariance, Cholesky) and ``y = F^-1 (X_T - m_T)``,
    the event is ``{|y - c| <= r}`` with ``c = D e`` along the whitened normal
    ``e = F^T w / |F^T w|``; ``P = ncx2.cdf(r^2, n, |mean - c|^2)``.  A terminal
    mean shift ``mu = S nu`` (``S = W_c^{1/2}``) costs ``|nu|^2 / 2``; the least
    ``|nu|`` reaching the distance rho with ``ncx2.cdf(r^2, n, rho^2) = p1'``
    solves the convex problem by its KKT condition
    ``nu = -eta (I + eta G^T G)^-1 G^T b``, ``G = F^-1 S``, ``b = -c``.

    Returns
    -------
    dict or None
        ``center``, ``factor``, ``radius``, ``shift`` (mu, state units), ``energy``,
        ``bound`` (``gap^2 / (2 max_w R^2)``, the Borell-Sudakov-Tsirelson bound),
        ``r2_max``, ``complement``; None when no such ball is reachable.

    """
    model = setup.model
    grams = setup.solver.cache.horizon(model.horizon)
    variance = grams.V.copy()
    if model.P0 is not None:
        variance += grams.transition @ model.P0 @ grams.transition.T
    factor = np.linalg.cholesky(0.5 * (variance + variance.T))
    root = _square_root(grams.W)
    gain = scipy.linalg.solve_triangular(factor, root, lower=True)
    left, singular, right_t = np.linalg.svd(gain)
    low_p, high_p, sign = _increasing_pair(setup)
    n = model.state_dim
    normal = factor.T @ model.w
    normal = sign * normal / np.linalg.norm(normal)
    rank = int(np.count_nonzero(singular > 1e-12 * singular[0])) if singular[0] > 0 else 0
    gap = setup.energy.z_gap
    r2_max = float(singular[0] ** 2)
    bound = 0.5 * gap * gap / r2_max
    for distance in (1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0):
        center = distance * normal
        radius2 = float(ncx2.ppf(low_p, n, distance * distance))
        offset = -center
        along = left[:, :rank].T @ offset
        floor2 = max(float(offset @ offset - along @ along), 0.0)
        best = float(ncx2.cdf(radius2, n, floor2)) if floor2 > 0 else float(chi2.cdf(radius2, n))
        if best > high_p + 0.5 * (1.0 - high_p):
            break
    else:
        return None
    if high_p > low_p:
        target2 = brentq(lambda lam: float(ncx2.cdf(radius2, n, lam)) - high_p,
                         max(floor2, 1e-12), distance * distance, xtol=1e-13, rtol=1e-13)
    else:
        target2 = distance * distance
    s2 = singular[:rank] ** 2

    def residual2(eta):
        return floor2 + float(np.sum((along / (1.0 + eta * s2)) ** 2))
    upper = 1.0
    while residual2(upper) > target2:
        upper *= 4.0
    eta = brentq(lambda e: residual2(e) - target2, 0.0, upper, xtol=1e-15, rtol=1e-14) \
        if residual2(0.0) > target2 else 0.0
    nu = -right_t[:rank].T @ (eta * singular[:rank] * along / (1.0 + eta * s2))
    shift = root @ nu
    return {'center': grams.transition @ model.x0 + factor @ center, 'factor': factor,
            'radius': math.sqrt(radius2), 'shift': shift, 'energy': 0.5 * float(nu @ nu),
            'bound': bound, 'r2_max': r2_max, 'complement': sign < 0}


def _inputs_for_shift(setup, shift):
    """
    ZOH inputs moving the terminal mean by the vector ``shift`` (least zoh-metric energy).

    ``U_k = M^+ B_d^T g_k / dt`` with ``g_k = (A_d^T)^{N-1-k} lambda`` and
    ``lambda = W_zoh^+ shift``.
    """
    sampled = setup.solver.cache.sampled(setup.model.horizon, setup.sample_time)
    costate = np.linalg.lstsq(sampled.W_zoh, shift, rcond=1e-12)[0]
    return _costates(sampled.chain.A_d, costate, sampled.steps) @ sampled.gain_zoh.T


def check_events(setup, paths=DEFAULT_PATHS, seed=0, progress=None, should_stop=None):
    """
    Check 5: interval and ball events need at least the halfspace-type energy (Lemma 1).

    Interval events depend on ``w^T X_T`` alone, so their energy is compared with
    the halfspace ``E_min`` of the same w.  For the ball the valid lower bound is
    ``gap^2 / (2 max_w R_T^2(w))`` (the best halfspace): the paper's formula
    with the event's own w is not a bound for a general set.  The inputs that
    realize the found energies are simulated and must reach p1.

    Returns
    -------
    list of Check
        'interval_energy', 'interval_probability', 'ball_energy', 'ball_probability'.

    """
    paths = _check_paths(paths)
    model = setup.model
    tracker = _Tracker(progress, (len(INTERVAL_LENGTHS) + 1) * paths * setup.steps)
    intervals = interval_energies(setup)
    e_min = setup.energy.e_min
    margin = min(item['margin'] for item in intervals)
    text = ', '.join(f'L = {item["length"]:.3g} sd: dE = {item["margin"]:.3e}'
                     for item in intervals)
    checks = [Check('interval_energy', bool(margin >= -ENERGY_RTOL * e_min), margin, 0.0,
                    detail=f'energy of interval events minus E_min (3 lengths): {text}; found '
                    'by root finding, deterministic', number=5, relation='>=')]
    plan = setup.solver.plan(**setup.probabilities)
    cases = []
    for index, item in enumerate(intervals):
        gap = abs(setup.energy.z_gap)
        inputs = plan.u * (item['shift'] / gap) if gap > 0 else plan.u
        statistic = montecarlo.interval(model.w, item['lower'], item['upper'],
                                        complement=item['complement'])
        result = _simulate_inputs(setup, inputs, paths, _seed(seed, 5, index), tracker,
                                  should_stop, statistics={'event': statistic})
        cases.append((result['event'], setup.target.p, f'L = {item["length"]:.3g} sd'))
    checks.append(_aggregate('interval_probability', 5, cases,
                             f'P(interval event) under the input found for it, {paths} paths'))

    ball = ball_energy(setup)
    if ball is None:
        checks.append(Check('ball_energy', True, math.nan, math.nan, number=5, relation='>=',
                            detail='not applicable: no ball with this p0 reaches p1'))
        return checks
    ball_margin = ball['energy'] - ball['bound']
    checks.append(Check(
        'ball_energy', bool(ball_margin >= -ENERGY_RTOL * max(ball['bound'], 1e-300)),
        ball_margin, 0.0, number=5, relation='>=',
        detail=(f'ball (whitened radius {ball["radius"]:.4g}) needs E = {ball["energy"]:.8g}; '
                f'bound gap^2 / (2 max_w R^2) = {ball["bound"]:.8g} with max_w R^2 = '
                f'{ball["r2_max"]:.6g}; the halfspace value for this w, E_min = {e_min:.8g}, '
                f'is {"also" if ball["energy"] >= e_min else "not"} below it')))
    inputs = _inputs_for_shift(setup, ball['shift'])
    statistic = montecarlo.ellipsoid(ball['center'], ball['factor'], ball['radius'],
                                     complement=ball['complement'])
    result = _simulate_inputs(setup, inputs, paths, _seed(seed, 5, 9), tracker, should_stop,
                              statistics={'event': statistic})
    checks.append(_statistical('ball_probability', 5, result['event'], setup.target.p,
                               f'P(ball event) under the input found for it, {paths} paths'))
    return checks


# -- check 6 -----------------------------------------------------------------------------------


def _plan_estimate(setup, paths, seed, tracker, should_stop, zero=False):
    if zero:
        inputs = np.zeros((setup.steps, setup.model.input_dim))
    else:
        inputs = setup.solver.plan(**setup.probabilities).u
    return _simulate_inputs(setup, inputs, paths, seed, tracker, should_stop)['event']


def _stress_model(model, A=None, B=None, Sigma=None, w=None, x0=None, P0=None):
    return Model.create(A=model.A if A is None else A, B=model.B if B is None else B,
                        Sigma=model.Sigma if Sigma is None else Sigma, horizon=model.horizon,
                        w=model.w if w is None else w, threshold=0.0,
                        x0=model.x0 if x0 is None else x0,
                        P0=model.P0 if P0 is None else P0, sample_time=model.sample_time)


def _nearly_parallel_input(model, epsilon, rng):
    """``B' = [B, b_1 + epsilon |b_1| v]`` with a random unit v orthogonal to ``b_1``."""
    first = model.B[:, 0]
    v = rng.standard_normal(model.state_dim)
    if first.any():
        v -= (v @ first) / (first @ first) * first
    v /= np.linalg.norm(v) or 1.0
    extra = first + epsilon * np.linalg.norm(first) * v
    return np.column_stack([model.B, extra])


def _augmented(model, coupling):
    """Add a stable state ``dz = -z/T dt + coupling |B| 1^T u dt + noise``; ``w = e_z``."""
    n, m = model.state_dim, model.input_dim
    A = np.zeros((n + 1, n + 1))
    A[:n, :n] = model.A
    A[n, n] = -1.0 / model.horizon
    B = np.vstack([model.B, coupling * float(np.abs(model.B).max()) * np.ones((1, m))])
    Sigma = np.zeros((n + 1, n + 1))
    Sigma[:n, :n] = model.Sigma
    Sigma[n, n] = float(np.mean(np.diag(model.Sigma)))
    P0 = None
    if model.P0 is not None:
        P0 = np.zeros((n + 1, n + 1))
        P0[:n, :n] = model.P0
    w = np.zeros(n + 1)
    w[n] = 1.0
    return _stress_model(model, A=A, B=B, Sigma=Sigma, w=w, x0=np.append(model.x0, 0.0), P0=P0)


def check_stress(setup, paths=DEFAULT_PATHS, seed=0, directions=RANDOM_DIRECTIONS, progress=None,
                 should_stop=None):
    """
    Check 6: random directions and stress plants; prediction and simulation agree.

    * ``directions`` random unit w (threshold set for the same p0): the plan reaches p1;
    * an extra input nearly parallel to the first (``NEAR_SINGULAR``: cond(M) ~ 1e8)
      and one parallel to rounding (``TRUNCATED``: the engine truncates M's rank);
    * a weakly coupled extra state (``WEAK_COUPLING``) as w: reachable at a high
      cost, simulated; with ``UNREACHABLE_COUPLING`` the engine must say unreachable;
    * a random initial state ``P0 = P0 + V_T / 2``: without control the simulated
      probability must be the engine's ``Phi((m0 - a) / sqrt(w^T (V_T + Psi P0 Psi^T) w))``
      (ERRATA 4), and the plan computed from it must reach p1.

    Returns
    -------
    list of Check

    """
    paths = _check_paths(paths)
    model = setup.model
    rng = np.random.Generator(np.random.PCG64(_seed(seed, 6, 0)))
    tracker = _Tracker(progress, (directions + 5) * paths * setup.steps)
    baseline = baseline_arguments(setup.baseline)
    target = {'p1': setup.probabilities['p1'], 'q1': setup.probabilities['q1']}
    checks = []

    cases = []
    for index in range(directions):
        w = rng.standard_normal(model.state_dim)
        w /= np.linalg.norm(w)
        sub = prepare(setup.solver.with_model(model.replace(w=w)), **target, **baseline)
        estimate = _plan_estimate(sub, paths, _seed(seed, 6, 1, index), tracker, should_stop)
        cases.append((estimate, setup.target.p, f'w{index} (E_min {sub.energy.e_min:.4g})'))
    if cases:
        checks.append(_aggregate('random_directions', 6, cases,
                                 f'{directions} random unit w, plan simulated for each'))

    for name, epsilon, key in (('near_singular_M', NEAR_SINGULAR, 2),
                               ('truncated_M', TRUNCATED, 3)):
        _stop_requested(should_stop)
        stressed = _stress_model(model, B=_nearly_parallel_input(model, epsilon, rng))
        sub = prepare(Solver(stressed), **target, **baseline)
        effort = sub.solver.cache.effort
        singular = np.linalg.svd(effort.weight, compute_uv=False)
        condition = singular[0] / singular[-1] if singular[-1] > 0 else math.inf
        estimate = _plan_estimate(sub, paths, _seed(seed, 6, key), tracker, should_stop)
        note = ' (the effort weight R is dropped: M is tested)' if model.R is not None else ''
        checks.append(_statistical(
            name, 6, estimate, setup.target.p,
            f'extra input column parallel to b_1 up to {epsilon:g}{note}: cond(M) = '
            f'{condition:.2e}, rank used {effort.rank} of {effort.weight.shape[0]}, '
            f'R_T^2 = {sub.energy.r2:.6g}, E_min = {sub.energy.e_min:.6g}'))

    _stop_requested(should_stop)
    weak = prepare(Solver(_augmented(model, WEAK_COUPLING)), **target, **baseline)
    estimate = _plan_estimate(weak, paths, _seed(seed, 6, 4), tracker, should_stop)
    checks.append(_statistical(
        'weak_direction', 6, estimate, setup.target.p,
        f'extra state coupled by {WEAK_COUPLING:g}: R_T^2 = {weak.energy.r2:.3e}, '
        f'E_min = {weak.energy.e_min:.4e}'))

    unreachable = Solver(_augmented(model, UNREACHABLE_COUPLING))
    try:
        prepare(unreachable, **target, **baseline)
        said, reason = False, 'the engine accepted the direction'
    except ModelError as error:
        said, reason = True, error.reason
    try:
        unreachable.plan(**target, **baseline)
        planned = True
    except ModelError:
        planned = False
    snr = unreachable.snr()
    checks.append(Check(
        'unreachable_direction', bool(said and not planned and not snr.reachable), snr.r2, 0.0,
        number=6, relation='==',
        detail=(f'extra state coupled by {UNREACHABLE_COUPLING:g} (w^T W_c w = '
                f'{snr.w_wc_w:.2e}): min_energy and plan must refuse it; engine: {reason}')))

    _stop_requested(should_stop)
    grams = setup.solver.cache.horizon(model.horizon)
    initial = 0.5 * grams.V if model.P0 is None else model.P0 + 0.5 * grams.V
    randomized = setup.solver.with_model(model.replace(P0=initial))
    sub = prepare(randomized, **target)
    estimate = _plan_estimate(sub, paths, _seed(seed, 6, 5), tracker, should_stop, zero=True)
    checks.append(_statistical(
        'random_initial_no_control', 6, estimate, sub.energy.p0,
        f'X_0 ~ N(x0, P0 + V_T/2), U = 0: the engine predicts p0 = {sub.baseline.p:.6g} '
        f'(with "V_T unchanged" it would be {setup.baseline.p:.6g})'))
    estimate = _plan_estimate(sub, paths, _seed(seed, 6, 6), tracker, should_stop)
    checks.append(_statistical(
        'random_initial_plan', 6, estimate, setup.target.p,
        f'X_0 ~ N(x0, P0 + V_T/2), plan from p0 = {sub.baseline.p:.6g}: '
        f'E_min = {sub.energy.e_min:.6g}'))
    return checks


# -- check 7 -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class SamplingCurve:
    """
    Sampled minimal energies against the sample time.

    Attributes
    ----------
    sample_times : ndarray, shape (k,)
        dt = T / N [s], decreasing.
    steps : ndarray of int, shape (k,)
    zoh, discrete : ndarray, shape (k,)
        ``E_zoh(dt)`` (continuous energy of ZOH inputs) and ``E_discrete(dt)``
        (the chain's KL metric).
    e_min : float
        Continuous ``E_min``.
    rule : float
        ``RULE_OF_THUMB / ||A||_2`` [s] (inf for A = 0).
    rule_steps : int
        Smallest N with ``T / N <= rule``.

    """

    sample_times: np.ndarray
    steps: np.ndarray
    zoh: np.ndarray
    discrete: np.ndarray
    e_min: float
    rule: float
    rule_steps: int

    def at_steps(self, steps):
        """``(E_zoh, E_discrete)`` at N steps."""
        index = int(np.flatnonzero(self.steps == steps)[0])
        return float(self.zoh[index]), float(self.discrete[index])


def sampling_curve(setup, steps=SAMPLING_STEPS):
    """
    ``E_zoh(T/N)`` and ``E_discrete(T/N)`` for N in ``steps`` and at the rule of thumb.

    Returns
    -------
    SamplingCurve

    """
    model = setup.model
    horizon = model.horizon
    norm = float(np.linalg.norm(model.A, 2))
    rule = RULE_OF_THUMB / norm if norm > 0 else math.inf
    rule_steps = max(1, math.ceil(horizon / rule - 1e-9)) if math.isfinite(rule) else 1
    grid = sorted({int(s) for s in steps} | {rule_steps, setup.steps})
    zoh, discrete = [], []
    for count in grid:
        result = setup.solver.with_model(model.replace(sample_time=horizon / count)).min_energy(
            **setup.probabilities)
        zoh.append(result.e_min_zoh)
        discrete.append(result.e_min_discrete)
    return SamplingCurve(sample_times=horizon / np.array(grid, dtype=float),
                         steps=np.array(grid), zoh=np.array(zoh), discrete=np.array(discrete),
                         e_min=setup.energy.e_min, rule=rule, rule_steps=rule_steps)


def check_sampling(setup, curve=None):
    """
    Check 7: the sampled energies against ``E_min`` and the paper's rule of thumb.

    Theorems tested: ZOH inputs are a subset of L^2, so ``E_zoh(dt) >= E_min``;
    nested grids (N divides N') give ``E_zoh(T/N') <= E_zoh(T/N)``; and by data
    processing the chain's KL of an input never exceeds its continuous KL, so
    ``E_discrete(dt) <= E_zoh(dt)`` when the effort is ``M = B^T Sigma^-1 B``.

    Returns
    -------
    list of Check
        'sampling_zoh' (value: ``E_zoh / E_min`` at the rule of thumb), 'sampling_discrete'
        (value: the largest ``E_discrete / E_zoh``).

    """
    curve = curve or sampling_curve(setup)
    e_min = curve.e_min
    if not e_min > 0:
        return [Check('sampling_zoh', True, 1.0, 1.0, number=7, relation='>=',
                      detail='p1 = p0: every energy is zero')]
    ratios = curve.zoh / e_min
    above = bool(np.all(ratios >= 1.0 - ENERGY_RTOL))
    nested = all(curve.zoh[j] <= curve.zoh[i] * (1.0 + ENERGY_RTOL)
                 for i, a in enumerate(curve.steps) for j, b in enumerate(curve.steps)
                 if b > a and b % a == 0)
    finest = float(ratios[-1])
    rule_zoh, rule_discrete = curve.at_steps(curve.rule_steps)
    rule_ratio = rule_zoh / e_min
    exceeding = curve.sample_times[ratios > 1.05]
    five = (f'the ZOH energy first exceeds E_min by 5 % at dt = {exceeding.min():.3g} s'
            if exceeding.size else 'the ZOH energy stays within 5 % of E_min on this range')
    rule_dt = curve.sample_times[np.flatnonzero(curve.steps == curve.rule_steps)[0]]
    detail = (f'rule of thumb dt <= 0.2/||A|| = {curve.rule:.4g} s (used dt = {rule_dt:.4g} s): '
              f'E_zoh/E_min = {rule_ratio:.6f}, E_discrete/E_min = {rule_discrete / e_min:.6f}; '
              f'the continuous formula under-estimates the sampled energy, never over-estimates '
              f'it; {five}; finest dt = {curve.sample_times[-1]:.3g} s: ratio {finest:.8f}; '
              f'E_zoh >= E_min: {above}, nested grids monotone: {nested}')
    checks = [Check('sampling_zoh', bool(above and nested and finest - 1.0 < 1e-3), rule_ratio,
                    1.0, number=7, relation='>=', detail=detail)]
    if setup.model.R is None:
        largest = float(np.max(curve.discrete / curve.zoh))
        below = float(np.min(curve.discrete / e_min))
        checks.append(Check(
            'sampling_discrete', bool(largest <= 1.0 + 1e-9), largest, 1.0, number=7,
            relation='<=',
            detail=(f'largest E_discrete/E_zoh over {len(curve.steps)} sample times (data '
                    f'processing: the chain KL of an input is at most its continuous KL); '
                    f'smallest E_discrete/E_min = {below:.6f}'
                    + (' (the chain KL falls below E_min)' if below < 1.0 - 1e-6 else ''))))
    else:
        checks.append(Check('sampling_discrete', True, math.nan, 1.0, number=7, relation='<=',
                            detail='not applicable: with an effort weight R the two discrete '
                                   'energies are in different metrics'))
    return checks


# -- running the checks ------------------------------------------------------------------------


@dataclass(frozen=True)
class ValidationReport:
    """
    All checks of one validation run.

    Attributes
    ----------
    passed : bool
        Every check passed.
    checks : tuple of Check
    paths : int
    seed : int
    setup : ValidationSetup
    data : dict
        Material for plots: 'histograms' (check 1), 'sampling' (check 7), 'grid' (checks 2-3).

    """

    passed: bool
    checks: Tuple[Check, ...]
    paths: int
    seed: int
    setup: ValidationSetup = field(repr=False, compare=False)
    data: dict = field(default_factory=dict, repr=False, compare=False)

    def check(self, name):
        """Return the check called ``name``."""
        for item in self.checks:
            if item.name == name:
                return item
        raise KeyError(name)

    def to_dict(self):
        """JSON-ready dict: ``passed``, ``checks`` and the request's figures."""
        setup = self.setup
        energy = setup.energy
        return {
            'passed': bool(self.passed),
            'checks': [item.to_dict() for item in self.checks],
            'paths': self.paths, 'seed': self.seed,
            'p1': setup.target.p, 'q1': setup.target.q, 'p0': setup.baseline.p,
            'q0': setup.baseline.q, 'e_min': _finite(energy.e_min), 'r2': energy.r2,
            'e_min_zoh': _finite(energy.e_min_zoh),
            'e_min_discrete': _finite(energy.e_min_discrete),
            'horizon': setup.model.horizon, 'sample_time': setup.sample_time, 'steps': setup.steps,
            'threshold': setup.model.threshold, 'se_multiple': SE_MULTIPLE,
            'notes': list(setup.notes),
        }


def _selected(checks):
    if checks is None:
        return tuple(CHECKS)
    try:
        chosen = sorted({int(c) for c in checks})
    except (TypeError, ValueError):
        raise ModelError('checks', f'expected check numbers 1-7, got {checks!r}') from None
    if not chosen or chosen[0] < 1 or chosen[-1] > len(CHECKS):
        raise ModelError('checks', f'expected check numbers 1-7, got {checks!r}')
    return tuple(chosen)


def _planned_costs(setup, chosen, fine_steps):
    """Path-steps per path that each check will simulate (for the progress fraction)."""
    steps = setup.steps
    costs = {1: 3 * steps, 2: fine_steps,
             3: (0 if 1 in chosen else 2 * steps) + (0 if 2 in chosen else fine_steps),
             4: 0.02 * steps, 5: (len(INTERVAL_LENGTHS) + 1) * steps,
             6: (RANDOM_DIRECTIONS + 5) * steps, 7: 0.02 * steps}
    return {c: max(costs[c], 0.01 * steps) for c in chosen}


def run_validation(solver, p1=None, q1=None, p0=None, q0=None, paths=DEFAULT_PATHS, seed=0,
                   progress: Optional[Callable[[float, float, float], None]] = None,
                   should_stop: Optional[Callable[[], bool]] = None, checks=None,
                   hold_target=False):
    """
    Run the selected checks (all seven by default) on one request.

    Parameters
    ----------
    solver : Solver
        Solver of the model to validate (its Gramian cache is reused).
    p1, q1, p0, q0 : float, optional
        As for :meth:`Solver.min_energy`; p0 (or q0) also sets the event threshold.
    paths : int
        Paths per simulation.
    seed : int
        Root seed; each check draws from its own stream.
    progress : callable, optional
        ``progress(fraction_done, running_estimate, running_se)`` after every chunk
        of paths: the fraction of the whole run and the running estimate of the
        headline figure of the check in progress (check 1: p1 under the plan, also
        while its no-control paths run).  With ``hold_target``, the p1 estimate of
        check 1 is shown throughout, held at its final value after check 1.
    should_stop : callable, optional
        Checked between chunks and checks; when it returns True,
        :class:`montecarlo.Stopped` is raised with ``checks`` (those finished).
    checks : iterable of int, optional
        Subset of 1-7.
    hold_target : bool
        Report the p1 estimate of check 1 as the running estimate throughout.

    Returns
    -------
    ValidationReport

    Raises
    ------
    ModelError
        Bad input.
    Stopped
        On request by ``should_stop``.

    """
    paths = _check_paths(paths)
    chosen = _selected(checks)
    setup = prepare(solver, p1=p1, q1=q1, p0=p0, q0=q0)
    cache = {}
    if 2 in chosen or 3 in chosen:
        cache['grid'] = fine_grid(setup, paths)
    costs = _planned_costs(setup, chosen, cache['grid'].steps if 'grid' in cache else 0)
    total = sum(costs.values())
    results = []
    held = {'value': None}
    start = 0.0

    def scoped(number):
        if progress is None:
            return None
        width = costs[number] / total
        first = start

        def report(fraction, estimate, se):
            if hold_target:
                if number == 1:
                    held['value'] = (estimate, se)
                elif held['value'] is not None:
                    estimate, se = held['value']
            progress(min(1.0, first + width * fraction), estimate, se)
        return report

    runners = {
        1: lambda cb: check_halfspace(setup, paths, seed, progress=cb, should_stop=should_stop,
                                      cache=cache),
        2: lambda cb: check_continuous(setup, paths, seed, progress=cb, should_stop=should_stop,
                                       cache=cache),
        3: lambda cb: check_kl(setup, paths, seed, progress=cb, should_stop=should_stop,
                               cache=cache),
        4: lambda cb: check_optimality(setup, seed=seed),
        5: lambda cb: check_events(setup, paths, seed, progress=cb, should_stop=should_stop),
        6: lambda cb: check_stress(setup, paths, seed, progress=cb, should_stop=should_stop),
        7: lambda cb: check_sampling(setup, cache.setdefault('sampling', sampling_curve(setup))),
    }
    try:
        for number in chosen:
            _stop_requested(should_stop)
            results.extend(runners[number](scoped(number)))
            start += costs[number] / total
            if progress is not None and held['value'] is not None and hold_target:
                progress(min(1.0, start), *held['value'])
    except Stopped as error:
        error.checks = tuple(results)
        raise
    data = {}
    if 'plan' in cache and 'baseline' in cache:
        data['histograms'] = {'plan': cache['plan'][1].histograms['y'],
                              'baseline': cache['baseline'].histograms['y']}
    if 'sampling' in cache:
        data['sampling'] = cache['sampling']
    if 'grid' in cache:
        data['grid'] = cache['grid']
    if progress is not None:
        final = held['value'] if hold_target and held['value'] else (math.nan, math.nan)
        progress(1.0, *final)
    return ValidationReport(passed=all(c.passed for c in results), checks=tuple(results),
                            paths=paths, seed=int(seed), setup=setup, data=data)


@dataclass(frozen=True)
class QuickValidation:
    """
    The figures of checks 1-3 (the result of the node's ``~/validate`` action).

    Probabilities are of ``{w^T X_T >= a}``; ``energy`` is ``E_min`` (continuous,
    dimensionless) and ``kl_estimate`` its Girsanov estimate from the fine-grid paths.
    """

    passed: bool
    paths: int
    p1_expected: float
    p1_estimate: float
    p1_se: float
    p0_expected: float
    p0_estimate: float
    p0_se: float
    p1_continuous_estimate: float
    p1_continuous_se: float
    energy: float
    kl_estimate: float
    kl_se: float
    check_names: Tuple[str, ...]
    check_passed: Tuple[bool, ...]

    def to_dict(self):
        """Plain dict (tuples as lists)."""
        return {key: (list(value) if isinstance(value, tuple) else value)
                for key, value in self.__dict__.items()}


def validate_quick(solver, p1=None, q1=None, p0=None, q0=None, paths=DEFAULT_PATHS, seed=0,
                   progress=None, should_stop=None):
    """
    Run checks 1-3 only and return the figures of the ``~/validate`` action result.

    ``progress(fraction_done, p1_estimate, p1_se)`` reports the running estimate of
    p1 under the ZOH plan (held once that simulation is done).  Cancel by making
    ``should_stop()`` return True: :class:`montecarlo.Stopped` is raised between chunks.

    Returns
    -------
    QuickValidation

    """
    report = run_validation(solver, p1=p1, q1=q1, p0=p0, q0=q0, paths=paths, seed=seed,
                            progress=progress, should_stop=should_stop, checks=(1, 2, 3),
                            hold_target=True)
    plan, baseline = report.check('halfspace_plan'), report.check('halfspace_no_control')
    continuous, kl = report.check('continuous_plan'), report.check('kl_continuous')
    return QuickValidation(
        passed=report.passed, paths=report.paths, p1_expected=plan.expected,
        p1_estimate=plan.value, p1_se=plan.se, p0_expected=baseline.expected,
        p0_estimate=baseline.value, p0_se=baseline.se, p1_continuous_estimate=continuous.value,
        p1_continuous_se=continuous.se, energy=report.setup.energy.e_min, kl_estimate=kl.value,
        kl_se=kl.se, check_names=tuple(c.name for c in report.checks),
        check_passed=tuple(bool(c.passed) for c in report.checks))


__all__ = ['Check', 'CHECKS', 'check_continuous', 'check_events', 'check_halfspace', 'check_kl',
           'check_optimality', 'check_sampling', 'check_stress', 'DEFAULT_PATHS', 'fine_grid',
           'prepare', 'QuickValidation', 'run_validation', 'SE_MULTIPLE', 'Stopped',
           'ValidationReport', 'ValidationSetup', 'validate_quick']
