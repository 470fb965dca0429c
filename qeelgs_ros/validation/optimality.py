"""
Check 4: optimality; random admissible inputs never cost less than ``E_min``.

Random piecewise-constant inputs with the required terminal mean shift are
drawn on a fine grid; none may have a continuous energy below the engine's
``E_min``.  Deterministic up to the seed of the random inputs.
"""

import math

import numpy as np

from .outcome import Check, ENERGY_RTOL
from .request import seed_sequence
from .simulations import costates

__all__ = ['check_optimality', 'cost', 'NUMBER', 'OPTIMALITY_STEPS', 'OPTIMALITY_TRIALS', 'run',
           'SEED_KEY', 'TITLE']

NUMBER = 4
TITLE = 'optimality against random admissible inputs'
SEED_KEY = 4
#: Grid of the optimality check (piecewise-constant inputs on ``T / OPTIMALITY_STEPS``).
OPTIMALITY_STEPS = 1000
OPTIMALITY_TRIALS = 300


def cost(setup, chosen, fine_steps):
    """Path-step equivalent per path of this check (no simulation: a small share)."""
    return 0.02 * setup.steps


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
    gradient = costates(chain.A_d, model.w, steps) @ chain.B_d   # (K, m): d delta / d U_k
    target = setup.energy.shift
    rng = np.random.Generator(np.random.PCG64(seed_sequence(seed, SEED_KEY)))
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
        number=NUMBER,
        detail=(f'smallest excess E - E_min over {trials} random admissible inputs on '
                f'T/{steps}: {smallest:.3e} (relative {relative:.3e}); the ZOH optimum '
                f'of this grid costs E_min + {floor - e_min:.3e}'))]


def run(setup, paths, seed, progress=None, should_stop=None, cache=None):
    """Run this check as part of a validation (:func:`.run.run_validation`)."""
    return check_optimality(setup, seed=seed)
