"""
The worked mass-spring-damper of ``docs/modeling.md``: printed numbers and their derivation.

Each ``console`` block of the page is run through ``qeelgs`` and must print
exactly what the page shows. The numbers are then recomputed without the
engine: the parameter file from the physical constants (``Sigma = G q G^T``),
the Gramians by adaptive quadrature of their integrands, the ZOH Gramian from
the closed-form integral of ``e^{As} B`` over each step, and ``M = B^T Sigma^+ B``
from numpy's pseudo-inverse of the singular ``Sigma``.
"""

import json
import math
import os
import re
import shlex

import numpy as np
import pytest
from qeelgs_ros.cli.main import main
from qeelgs_ros.params import load_model
import scipy.integrate
import scipy.linalg
from scipy.special import ndtr, ndtri
from support.paths import ROOT

DOC = os.path.join(ROOT, 'docs', 'modeling.md')
PARAMS = os.path.join('config', 'mass_spring_damper.yaml')
#: The physical constants of the page: mass [kg], damping [N s/m], stiffness [N/m],
#: force noise intensity [N^2 s].
MASS, DAMPING, STIFFNESS, FORCE_NOISE = 2.0, 1.0, 8.0, 0.5
W, THRESHOLD, HORIZON, SAMPLE_TIME, P1 = np.array([1.0, 0.0]), 0.2, 2.0, 0.01, 0.9


def doc_text():
    with open(DOC, encoding='utf-8') as handle:
        return handle.read()


def console_blocks():
    """(command, printed lines) of every ``console`` block of the page."""
    blocks = re.findall(r'```console\n(.*?)```', doc_text(), flags=re.S)
    out = []
    for block in blocks:
        lines = block.rstrip('\n').split('\n')
        assert lines[0].startswith('$ qeelgs '), lines[0]
        out.append((lines[0][2:], lines[1:]))
    return out


def run(capsys, argv):
    """Run ``qeelgs argv`` in the repository root; return its standard output."""
    cwd = os.getcwd()
    os.chdir(ROOT)
    try:
        code = main(argv)
    finally:
        os.chdir(cwd)
    out, err = capsys.readouterr()
    assert code == 0, err
    return out


def physical_model():
    """Build A, B, Sigma from the constants, not from the parameter file (noise on x2 only)."""
    A = np.array([[0.0, 1.0], [-STIFFNESS / MASS, -DAMPING / MASS]])
    B = np.array([[0.0], [1.0 / MASS]])
    G = np.array([[0.0], [1.0 / MASS]])
    Sigma = G @ np.array([[FORCE_NOISE]]) @ G.T
    return A, B, Sigma


def gramian(A, Q, T):
    """``∫_0^T e^{As} Q e^{A^T s} ds`` by adaptive quadrature."""
    def integrand(s):
        F = scipy.linalg.expm(A * s)
        return F @ Q @ F.T
    value, _ = scipy.integrate.quad_vec(integrand, 0.0, T, epsabs=0.0, epsrel=1e-13)
    return value


def zoh_gramian(A, B, weight_inv, T, dt):
    """``sum_k g_k M^-1 g_k^T / dt`` with ``g_k = ∫ over step k of e^{A(T - s)} B ds``."""
    steps = round(T / dt)
    step_integral = np.linalg.solve(A, scipy.linalg.expm(A * dt) - np.eye(A.shape[0])) @ B
    total = np.zeros_like(A)
    for k in range(steps):
        g = scipy.linalg.expm(A * (T - (k + 1) * dt)) @ step_integral
        total += g @ weight_inv @ g.T / dt
    return total


@pytest.fixture(scope='module')
def expected():
    """Compute the page's numbers independently of the engine."""
    A, B, Sigma = physical_model()
    assert np.linalg.matrix_rank(Sigma) == 1
    M = B.T @ np.linalg.pinv(Sigma) @ B
    V = gramian(A, Sigma, HORIZON)
    W_c = gramian(A, B @ np.linalg.inv(M) @ B.T, HORIZON)
    v, wc = W @ V @ W, W @ W_c @ W
    p0 = float(ndtr(-THRESHOLD / math.sqrt(v)))  # from rest: the mean stays 0
    gap = float(ndtri(P1) - ndtri(p0))
    r2 = wc / v
    W_zoh = zoh_gramian(A, B, np.linalg.inv(M), HORIZON, SAMPLE_TIME)
    return {'M': M, 'w_v_w': v, 'w_wc_w': wc, 'r2': r2, 'p0': p0, 'z_gap': gap,
            'e_min': gap ** 2 / (2 * r2), 'e_min_zoh': gap ** 2 * v / (2 * (W @ W_zoh @ W)),
            'shift': gap * math.sqrt(v)}


def test_the_parameter_file_is_the_physical_model():
    A, B, Sigma = physical_model()
    model = load_model(os.path.join(ROOT, PARAMS))
    np.testing.assert_array_equal(model.A, A)
    np.testing.assert_array_equal(model.B, B)
    np.testing.assert_array_equal(model.Sigma, Sigma)
    np.testing.assert_array_equal(model.w, W)
    assert (model.threshold, model.horizon, model.sample_time) == (THRESHOLD, HORIZON,
                                                                   SAMPLE_TIME)


def test_every_console_block_is_what_qeelgs_prints(capsys):
    blocks = console_blocks()
    assert len(blocks) == 2
    for command, lines in blocks:
        printed = run(capsys, shlex.split(command)[1:]).rstrip('\n').split('\n')
        assert printed == lines, command


def test_the_printed_energy_is_the_independent_one(capsys, expected):
    record = json.loads(run(capsys, ['energy', '--params', PARAMS, '--p1', str(P1), '--json']))
    for key in ('w_v_w', 'w_wc_w', 'r2', 'p0', 'z_gap', 'e_min', 'shift', 'e_min_zoh'):
        assert record[key] == pytest.approx(expected[key], rel=1e-9), key
    # M = B^T Sigma^+ B = 1 / q: the force enters where the force noise does.
    assert expected['M'][0, 0] == pytest.approx(1.0 / FORCE_NOISE, rel=1e-15)
    # The claims of the page's reading of the output.
    assert round(record['p0'], 4) == 0.0686
    assert round(math.sqrt(record['w_v_w']), 3) == 0.135
    assert round(record['shift'], 3) == 0.372
    # B M^+ B^T = Sigma: W_c = V_T, R_T^2 = 1 and E_min = z_gap^2 / 2.
    assert record['r2'] == pytest.approx(1.0, rel=1e-13)
    assert record['w_wc_w'] == pytest.approx(record['w_v_w'], rel=1e-13)
    assert record['e_min'] == pytest.approx(record['z_gap'] ** 2 / 2, rel=1e-13)
    assert 0.0 < record['e_min_zoh'] / record['e_min'] - 1.0 < 5e-5


def test_the_zoh_quadrature_tends_to_the_continuous_gramian():
    # Checks the checker: on fine steps the ZOH sum approaches W_c from below, as O(dt^2).
    A, B, Sigma = physical_model()
    weight_inv = np.linalg.inv(B.T @ np.linalg.pinv(Sigma) @ B)
    continuous = W @ gramian(A, B @ weight_inv @ B.T, HORIZON) @ W
    for steps in (200, 2000):
        fine = W @ zoh_gramian(A, B, weight_inv, HORIZON, HORIZON / steps) @ W
        assert 0.0 < 1.0 - fine / continuous < 10.0 / steps ** 2


def test_physical_effort_with_r_is_q_times_the_divergence(capsys, tmp_path):
    text = open(os.path.join(ROOT, PARAMS)).read()
    with_r = text.replace('      Sigma: [', '      R: [1.0]\n      Sigma: [', 1)
    assert with_r != text
    path = tmp_path / 'with_r.yaml'
    path.write_text(with_r)
    default = json.loads(run(capsys, ['energy', '--params', PARAMS, '--p1', '0.9', '--json']))
    effort = json.loads(run(capsys, ['energy', '--params', str(path), '--p1', '0.9', '--json']))
    assert effort['e_min'] == pytest.approx(FORCE_NOISE * default['e_min'], rel=1e-12)
    # The chain's divergence does not depend on R.
    assert effort['e_min_discrete'] == pytest.approx(default['e_min_discrete'], rel=1e-12)
    assert f"`e_min {effort['e_min']:.15g}`" in doc_text()  # as the human output prints it
