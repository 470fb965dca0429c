"""
Check 6: random directions and stress plants; prediction and simulation agree.

Random event directions, a near-singular and a rank-truncated effort matrix,
a weakly coupled and an unreachable direction, and a random initial state:
the engine's prediction must match the simulated probability, or the engine
must refuse the request as unreachable.
"""

import math

import numpy as np

from .outcome import aggregate, Case, Check, statistical
from .progress import stop_requested, Tracker
from .request import baseline_arguments, check_paths, DEFAULT_PATHS, prepare, seed_sequence
from .simulations import simulate_inputs
from ..engine.errors import NumericalLimitError
from ..engine.model import Model, ModelError
from ..engine.noise import noise_factor
from ..engine.solver import Solver

__all__ = ['check_stress', 'cost', 'NEAR_SINGULAR', 'NUMBER', 'RANDOM_DIRECTIONS', 'run',
           'SEED_KEY', 'TITLE', 'TRUNCATED', 'UNREACHABLE_COUPLING', 'WEAK_COUPLING']

NUMBER = 6
TITLE = 'random directions and stress plants'
SEED_KEY = 6
#: Random directions.
RANDOM_DIRECTIONS = 5
#: Simulations besides the random directions (two effort matrices, weak, initial state x2).
FIXED_SIMULATIONS = 5
#: Relative size of the nearly parallel extra input column (cond(M) ~ 1e8 and ~ 1e18: B keeps
#: rank 2 in both, the rank being decided from B alone).
NEAR_SINGULAR = 1e-4
TRUNCATED = 1e-9
#: Coupling of the extra state of the weak direction; the unreachable one is not coupled at all
#: (a coupling of 1e-9 is resolved and answered, at its true, huge cost).
WEAK_COUPLING = 1e-3
UNREACHABLE_COUPLING = 0.0


def cost(setup, chosen, fine_steps):
    """Path-steps per path this check simulates."""
    return (RANDOM_DIRECTIONS + FIXED_SIMULATIONS) * setup.steps


def _plan_estimate(setup, paths, tracker, should_stop, seed, *key, zero=False):
    """Simulate the plan (or no control) of ``setup`` on stream ``key`` of this check."""
    if zero:
        inputs = np.zeros((setup.steps, setup.model.input_dim))
    else:
        inputs = setup.solver.plan(**setup.probabilities).u
    stream = seed_sequence(seed, SEED_KEY, *key)
    return simulate_inputs(setup, inputs, paths, stream, tracker, should_stop)['event']


def _stress_model(model, A=None, B=None, Sigma=None, w=None, x0=None, P0=None):
    return Model.create(A=model.A if A is None else A, B=model.B if B is None else B,
                        Sigma=model.Sigma if Sigma is None else Sigma, horizon=model.horizon,
                        w=model.w if w is None else w, threshold=0.0,
                        x0=model.x0 if x0 is None else x0,
                        P0=model.P0 if P0 is None else P0, sample_time=model.sample_time)


def _nearly_parallel_input(model, epsilon, rng):
    """
    ``B' = [B, b_1 + epsilon |b_1| v]`` with a random unit v orthogonal to ``b_1``, or None.

    For a singular Sigma v is drawn inside range(Sigma) (a column outside it would make
    the model need an explicit R); None when range(Sigma) has no direction besides b_1.
    """
    first = model.B[:, 0]
    v = rng.standard_normal(model.state_dim)
    factor = noise_factor(model.Sigma).root
    if factor.shape[1] < model.state_dim:
        basis = np.linalg.svd(factor, full_matrices=False)[0]
        v = basis @ (basis.T @ v)
    if first.any():
        v -= (v @ first) / (first @ first) * first
    size = np.linalg.norm(v)
    if not size > 1e-8:  # v was a standard normal draw of norm about sqrt(n)
        return None
    extra = first + epsilon * np.linalg.norm(first) * v / size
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
      and one nearly parallel to rounding (``TRUNCATED``: cond(M) ~ 1e18, still rank 2);
    * a weakly coupled extra state (``WEAK_COUPLING``) as w: reachable at a high
      cost, simulated; without coupling the engine must say unreachable;
    * a random initial state ``P0 = P0 + V_T / 2``: without control the simulated
      probability must be the engine's ``Phi((m0 - a) / sqrt(w^T (V_T + Psi P0 Psi^T) w))``
      (the initial spread widens the terminal law), and the plan computed from it must
      reach p1.

    Returns
    -------
    list of Check

    """
    paths = check_paths(paths)
    model = setup.model
    rng = np.random.Generator(np.random.PCG64(seed_sequence(seed, SEED_KEY, 0)))
    tracker = Tracker(progress, (directions + FIXED_SIMULATIONS) * paths * setup.steps)
    baseline = baseline_arguments(setup.baseline)
    target = {'p1': setup.probabilities['p1'], 'q1': setup.probabilities['q1']}
    checks = []
    notes = []

    cases = []
    for index in range(directions):
        w = rng.standard_normal(model.state_dim)
        w /= np.linalg.norm(w)
        sub = prepare(setup.solver.with_model(model.replace(w=w)), **target, **baseline)
        estimate = _plan_estimate(sub, paths, tracker, should_stop, seed, 1, index)
        cases.append(Case(estimate, setup.target, f'w{index} (E_min {sub.energy.e_min:.4g})'))
    if cases:
        checks.append(aggregate('random_directions', NUMBER, cases,
                                f'{directions} random unit w, plan simulated for each'))

    for name, epsilon, key in (('near_singular_M', NEAR_SINGULAR, 2),
                               ('truncated_M', TRUNCATED, 3)):
        stop_requested(should_stop)
        extended = _nearly_parallel_input(model, epsilon, rng)
        if extended is None:
            notes.append(f'{name}: not applicable, range(Sigma) has no direction besides b_1')
            continue
        stressed = _stress_model(model, B=extended)
        try:
            sub = prepare(Solver(stressed), **target, **baseline)
        except NumericalLimitError as error:
            # An honest refusal is not a wrong answer: it is reported, not simulated.
            notes.append(f'{name}: refused by the engine ({error.reason})')
            continue
        effort = sub.solver.cache.effort
        singular = np.linalg.svd(effort.weight, compute_uv=False)
        condition = singular[0] / singular[-1] if singular[-1] > 0 else math.inf
        estimate = _plan_estimate(sub, paths, tracker, should_stop, seed, key)
        note = ' (the effort weight R is dropped: M is tested)' if model.R is not None else ''
        checks.append(statistical(
            name, NUMBER, estimate, setup.target,
            f'extra input column parallel to b_1 up to {epsilon:g}{note}: cond(M) = '
            f'{condition:.2e}, rank used {effort.rank} of {effort.weight.shape[0]}, '
            f'R_T^2 = {sub.energy.r2:.6g}, E_min = {sub.energy.e_min:.6g}'))

    stop_requested(should_stop)
    weak = prepare(Solver(_augmented(model, WEAK_COUPLING)), **target, **baseline)
    estimate = _plan_estimate(weak, paths, tracker, should_stop, seed, 4)
    checks.append(statistical(
        'weak_direction', NUMBER, estimate, setup.target,
        f'extra state coupled by {WEAK_COUPLING:g}: R_T^2 = {weak.energy.r2:.3e}, '
        f'E_min = {weak.energy.e_min:.4e}' + ''.join(f'; {note}' for note in notes)))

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
        number=NUMBER, relation='==',
        detail=(f'extra state coupled by {UNREACHABLE_COUPLING:g} (w^T W_c w = '
                f'{snr.w_wc_w:.2e}): min_energy and plan must refuse it; engine: {reason}')))

    stop_requested(should_stop)
    grams = setup.solver.cache.horizon(model.horizon)
    initial = 0.5 * grams.V if model.P0 is None else model.P0 + 0.5 * grams.V
    randomized = setup.solver.with_model(model.replace(P0=initial))
    sub = prepare(randomized, **target)
    estimate = _plan_estimate(sub, paths, tracker, should_stop, seed, 5, zero=True)
    checks.append(statistical(
        'random_initial_no_control', NUMBER, estimate, sub.energy.p0,
        f'X_0 ~ N(x0, P0 + V_T/2), U = 0: the engine predicts p0 = {sub.baseline.p:.6g} '
        f'(with "V_T unchanged" it would be {setup.baseline.p:.6g})'))
    estimate = _plan_estimate(sub, paths, tracker, should_stop, seed, 6)
    checks.append(statistical(
        'random_initial_plan', NUMBER, estimate, setup.target,
        f'X_0 ~ N(x0, P0 + V_T/2), plan from p0 = {sub.baseline.p:.6g}: '
        f'E_min = {sub.energy.e_min:.6g}'))
    return checks


def run(setup, paths, seed, progress=None, should_stop=None, cache=None):
    """Run this check as part of a validation (:func:`.run.run_validation`)."""
    return check_stress(setup, paths, seed, progress=progress, should_stop=should_stop)
