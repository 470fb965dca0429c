"""
Independent 50-digit reference for the quantile-energy equality (mpmath only).

This module imports nothing from ``qeelgs_ros`` and no numerical library other
than mpmath, and it deliberately uses other algorithms than the engine:

* ``e^{A t}``: mpmath's Taylor scaling-and-squaring ``expm`` at 50 digits.
* Continuous Gramian ``G = int_0^T e^{A s} Q e^{A^T s} ds``: the Lyapunov
  identity ``A G + G A^T = e^{A T} Q e^{A^T T} - Q``, solved as the Kronecker
  system ``(I (x) A + A (x) I) vec(G) = vec(rhs)`` by LU.  That operator has the
  eigenvalues ``lambda_i + lambda_j``; when one of them is (nearly) zero, e.g.
  for integrators, the Gramian is integrated instead by composite
  Gauss-Legendre quadrature (nodes computed here by Newton on ``P_n``), which
  also serves as a cross-check.
* Discrete Gramian ``S = sum_{j<N} F^j Q F^{jT}``: the plain sum, or the Stein
  equation ``S - F S F^T = Q - F^N Q F^{NT}`` as a Kronecker system.
* ZOH input matrix ``B_d = int_0^dt e^{A s} ds B``: its power series (small
  ``||A|| dt``) or ``A^{-1} (A_d - I) B``.
* Pseudo-inverse of a symmetric PSD weight: symmetric eigendecomposition
  (``mp.eigsy``) with a relative rank cut.
* Normal CDF ``mp.ncdf``; its inverse by Newton's method on ``log Phi``.

Every public function works at :data:`DPS` digits inside its own
``mp.workdps`` block, so the global mpmath precision is left untouched.  Floats
convert exactly (``mp.mpf(x)`` of a double is exact), so the reference answers
the very problem the engine was given, not a rounded neighbour of it.

Matrices are ``mp.matrix``; vectors are ``n x 1`` ``mp.matrix`` columns.
"""

import copy
import functools

from mpmath import mp

#: Working precision in decimal digits.
DPS = 50
#: Relative eigenvalue cut of the pseudo-inverse (far below float resolution).
PINV_RTOL = mp.mpf('1e-30')
#: Smallest ``min |lambda_i + lambda_j| / max(||A||_1, 1)`` for the Lyapunov route.
LYAPUNOV_RTOL = mp.mpf('1e-12')
#: Gauss-Legendre nodes per panel of the quadrature route.
GL_NODES = 40
#: Largest ``||A||_1 * panel length`` of the quadrature route.
PANEL_NORM = 1


def precise(function):
    """Run ``function`` at :data:`DPS` digits (decorator)."""
    @functools.wraps(function)
    def wrapper(*args, **kwargs):
        with mp.workdps(DPS):
            return function(*args, **kwargs)
    return wrapper


# -- conversion ----------------------------------------------------------------------------


def _rows(values):
    if hasattr(values, 'tolist'):
        values = values.tolist()
    return values


def to_mp_matrix(values):
    """Return a nested list / 2-D array of floats as an exact ``mp.matrix``."""
    rows = _rows(values)
    with mp.workdps(DPS):
        return mp.matrix([[mp.mpf(float(x)) for x in row] for row in rows])


def to_mp_vector(values):
    """Return a flat list / 1-D array of floats as an exact ``n x 1`` ``mp.matrix``."""
    flat = _rows(values)
    with mp.workdps(DPS):
        return mp.matrix([[mp.mpf(float(x))] for x in flat])


def to_float_matrix(matrix):
    """Return an ``mp.matrix`` as a nested list of floats (rounded to nearest)."""
    return [[float(matrix[i, j]) for j in range(matrix.cols)] for i in range(matrix.rows)]


def to_float_vector(vector):
    """Return an ``n x 1`` (or ``1 x n``) ``mp.matrix`` as a list of floats."""
    return [float(x) for x in vector]


# -- small matrix helpers ------------------------------------------------------------------


def identity(n):
    """Return the ``n x n`` identity at the working precision."""
    return mp.eye(n)


def transpose(matrix):
    """Return the transpose."""
    return matrix.T


@precise
def symmetrize(matrix):
    """Return ``(X + X^T) / 2``."""
    return (matrix + matrix.T) / 2


@precise
def quadratic(w, matrix):
    """Return the scalar ``w^T X w`` for a column ``w``."""
    return (w.T * matrix * w)[0, 0]


@precise
def frobenius(matrix):
    """Return the Frobenius norm."""
    return mp.sqrt(mp.fsum(x * x for x in matrix))


@precise
def norm1(matrix):
    """Return the maximum absolute column sum."""
    return max(mp.fsum(abs(matrix[i, j]) for i in range(matrix.rows)) for j in range(matrix.cols))


def _vec(matrix):
    """Column-major vectorization as an ``n^2 x 1`` column."""
    n, m = matrix.rows, matrix.cols
    return mp.matrix([[matrix[i, j]] for j in range(m) for i in range(n)])


def _unvec(column, n):
    out = mp.matrix(n, n)
    for j in range(n):
        for i in range(n):
            out[i, j] = column[j * n + i]
    return out


def _kron(left, right):
    rows, cols = left.rows * right.rows, left.cols * right.cols
    out = mp.matrix(rows, cols)
    for i in range(left.rows):
        for j in range(left.cols):
            a = left[i, j]
            if a == 0:
                continue
            for k in range(right.rows):
                for m in range(right.cols):
                    out[i * right.rows + k, j * right.cols + m] = a * right[k, m]
    return out


@precise
def solve(matrix, rhs):
    """Return ``X`` with ``matrix X = rhs`` (LU, column by column)."""
    columns = [mp.lu_solve(matrix, rhs.column(j)) for j in range(rhs.cols)]
    out = mp.matrix(matrix.cols, rhs.cols)
    for j, column in enumerate(columns):
        for i in range(matrix.cols):
            out[i, j] = column[i]
    return out


@precise
def relative_error(engine, reference):
    """
    Return ``||engine - reference|| / ||reference||`` (Frobenius; scalars: absolute value).

    ``engine`` may be a float, a flat sequence or a nested sequence / array;
    it is converted exactly.  A zero reference gives the absolute error.
    """
    if isinstance(reference, mp.matrix):
        rows = _rows(engine)
        if isinstance(engine, mp.matrix):
            value = engine
        elif reference.cols == 1 and not isinstance(rows[0], (list, tuple)):
            value = to_mp_vector(rows)
        else:
            value = to_mp_matrix(rows)
        scale = frobenius(reference)
        error = frobenius(value - reference)
    else:
        reference = mp.mpf(reference)
        scale = abs(reference)
        value = engine if isinstance(engine, mp.mpf) else mp.mpf(float(engine))
        error = abs(value - reference)
    return error / scale if scale else error


# -- exponentials and Gramians -------------------------------------------------------------


@precise
def expm(A, t=1):
    """Return ``e^{A t}``."""
    return mp.expm(A * mp.mpf(t))


@precise
def eigenvalues(A):
    """Return the (complex) eigenvalues of a square ``mp.matrix``."""
    return list(mp.eig(A, left=False, right=False))


@precise
def lyapunov_margin(A):
    """Return ``min_{i<=j} |lambda_i + lambda_j| / max(||A||_1, 1)``."""
    values = eigenvalues(A)
    scale = max(norm1(A), mp.mpf(1))
    return min(abs(a + b) for i, a in enumerate(values) for b in values[i:]) / scale


@precise
def gramian_lyapunov(A, Q, horizon):
    """
    Return ``int_0^T e^{A s} Q e^{A^T s} ds`` from the Lyapunov identity.

    Raises ``ValueError`` when some ``lambda_i + lambda_j`` is (relatively) below
    :data:`LYAPUNOV_RTOL`, where the Kronecker operator is (nearly) singular.
    """
    n = A.rows
    if lyapunov_margin(A) <= LYAPUNOV_RTOL:
        raise ValueError('lambda_i + lambda_j vanishes: the Lyapunov route does not apply')
    F = expm(A, horizon)
    rhs = F * Q * F.T - Q
    eye = identity(n)
    operator = _kron(eye, A) + _kron(A, eye)
    return symmetrize(_unvec(mp.lu_solve(operator, _vec(rhs)), n))


@functools.lru_cache(maxsize=None)
def _legendre_rule(count, dps):
    """Gauss-Legendre nodes and weights on [-1, 1] (Newton on the three-term recurrence)."""
    with mp.workdps(dps + 10):
        rule = []
        for i in range(1, count + 1):
            x = mp.cos(mp.pi * (i - mp.mpf(1) / 4) / (count + mp.mpf(1) / 2))
            for _ in range(100):
                p_prev, p = mp.mpf(1), x
                for k in range(2, count + 1):
                    p_prev, p = p, ((2 * k - 1) * x * p - (k - 1) * p_prev) / k
                derivative = count * (x * p - p_prev) / (x * x - 1)
                step = p / derivative
                x -= step
                if abs(step) < mp.mpf(10) ** (-(dps + 8)):
                    break
            p_prev, p = mp.mpf(1), x
            for k in range(2, count + 1):
                p_prev, p = p, ((2 * k - 1) * x * p - (k - 1) * p_prev) / k
            derivative = count * (x * p - p_prev) / (x * x - 1)
            rule.append((x, 2 / ((1 - x * x) * derivative * derivative)))
        return tuple(rule)


@precise
def gauss_legendre(a, b, panels=1, count=GL_NODES):
    """Return ``[(node, weight), ...]`` of composite Gauss-Legendre on ``[a, b]``."""
    a, b = mp.mpf(a), mp.mpf(b)
    width = (b - a) / panels
    rule = _legendre_rule(count, DPS)
    nodes = []
    for p in range(panels):
        left = a + p * width
        for x, weight in rule:
            nodes.append((left + width * (x + 1) / 2, weight * width / 2))
    return nodes


def panels_for(A, length):
    """Return the number of quadrature panels so that ``||A||_1 * panel <= PANEL_NORM``."""
    with mp.workdps(DPS):
        return max(1, int(mp.ceil(norm1(A) * mp.mpf(length) / PANEL_NORM)))


@precise
def gramian_quadrature(A, Q, horizon, panels=None, count=GL_NODES):
    """
    Return ``int_0^T e^{A s} Q e^{A^T s} ds`` by composite Gauss-Legendre.

    The integrand is entire, so the rule converges geometrically; the default
    panel length keeps ``||A|| h <= 1`` (error far below 50 digits).
    """
    horizon = mp.mpf(horizon)
    if panels is None:
        panels = panels_for(A, horizon)
        if panels > 4096:
            raise ValueError('too stiff for the quadrature route')
    width = horizon / panels
    rule = gauss_legendre(0, width, 1, count)
    offsets = [(expm(A, s), weight) for s, weight in rule]
    step = expm(A, width)
    total = mp.matrix(A.rows, A.rows)
    start = identity(A.rows)
    for _ in range(panels):
        for E, weight in offsets:
            factor = start * E
            total += weight * (factor * Q * factor.T)
        start = start * step
    return symmetrize(total)


def gramian(A, Q, horizon):
    """Return the continuous Gramian: Lyapunov route, or quadrature when it does not apply."""
    try:
        return gramian_lyapunov(A, Q, horizon)
    except ValueError:
        return gramian_quadrature(A, Q, horizon)


@precise
def discrete_gramian_sum(F, Q, steps):
    """Return ``sum_{j<N} F^j Q F^{jT}`` by the plain sum."""
    total = mp.matrix(F.rows, F.rows)
    power = identity(F.rows)
    for _ in range(steps):
        total += power * Q * power.T
        power = F * power
    return symmetrize(total)


@precise
def discrete_gramian_stein(F, Q, steps):
    """
    Return ``sum_{j<N} F^j Q F^{jT}`` from ``S - F S F^T = Q - F^N Q F^{NT}``.

    Needs ``lambda_i lambda_j != 1`` for the eigenvalues of F.
    """
    n = F.rows
    power = F ** steps
    rhs = Q - power * Q * power.T
    operator = identity(n * n) - _kron(F, F)
    return symmetrize(_unvec(mp.lu_solve(operator, _vec(rhs)), n))


def discrete_gramian(F, Q, steps):
    """Return the discrete Gramian (plain sum up to 400 steps, else the Stein equation)."""
    if steps <= 400:
        return discrete_gramian_sum(F, Q, steps)
    return discrete_gramian_stein(F, Q, steps)


# -- weights ---------------------------------------------------------------------------------


@precise
def pinv_psd(matrix, rtol=PINV_RTOL):
    """Return ``(X^+, rank)`` of a symmetric PSD matrix by ``mp.eigsy`` with a rank cut."""
    values, vectors = mp.eigsy(symmetrize(matrix))
    largest = max(abs(x) for x in values)
    n = matrix.rows
    out = mp.matrix(n, n)
    rank = 0
    for k in range(n):
        if largest > 0 and values[k] > rtol * largest:
            rank += 1
            column = vectors.column(k)
            out += (column * column.T) / values[k]
    return symmetrize(out), rank


@precise
def effort(B, Sigma, R=None):
    """Return ``(weight, weight^+, B weight^+ B^T, rank)`` for ``M = B^T Sigma^-1 B`` or ``R``."""
    if R is None:
        weight = symmetrize(B.T * solve(Sigma, B))
        pinv, rank = pinv_psd(weight)
    else:
        weight = R
        pinv = symmetrize(mp.inverse(R))
        rank = R.rows
    return weight, pinv, symmetrize(B * pinv * B.T), rank


@precise
def zoh_input(A, B, sample_time):
    """
    Return ``B_d = int_0^dt e^{A s} ds B``.

    Power series ``sum_k A^k dt^{k+1} / (k+1)!`` (extra digits against its
    cancellation) when ``||A|| dt <= 8``; else ``A^{-1} (e^{A dt} - I) B``.
    """
    dt = mp.mpf(sample_time)
    size = norm1(A) * dt
    n = A.rows
    if size <= 8:
        with mp.workdps(DPS + 20):
            term = identity(n) * dt
            total = term.copy()
            k = 1
            while True:
                term = A * term * (dt / (k + 1))
                total += term
                if norm1(term) <= mp.mpf(10) ** (-(DPS + 15)) * norm1(total):
                    break
                k += 1
            return total * B
    return solve(A, (expm(A, dt) - identity(n)) * B)


# -- normal distribution ---------------------------------------------------------------------


@precise
def ncdf(z):
    """Return ``Phi(z)``."""
    return mp.ncdf(z)


@precise
def npdf(z):
    """Return the standard normal density."""
    return mp.npdf(z)


@precise
def ppf(p):
    """Return ``Phi^{-1}(p)`` for ``0 < p < 1``: Newton's method on ``log Phi(z) = log p``."""
    p = mp.mpf(p)
    if not 0 < p < 1:
        raise ValueError('p must lie in (0, 1)')
    if p == mp.mpf(1) / 2:
        return mp.mpf(0)
    if p > mp.mpf(1) / 2:
        return -ppf(1 - p)
    # Abramowitz & Stegun 26.2.23 (|error| < 4.5e-4) as the starting point.
    t = mp.sqrt(-2 * mp.log(p))
    z = -(t - (mp.mpf('2.515517') + mp.mpf('0.802853') * t + mp.mpf('0.010328') * t * t)
          / (1 + mp.mpf('1.432788') * t + mp.mpf('0.189269') * t * t
             + mp.mpf('0.001308') * t ** 3))
    target = mp.log(p)
    tolerance = mp.mpf(10) ** (-(DPS + 5))
    with mp.workdps(DPS + 15):
        for _ in range(200):
            cdf = mp.ncdf(z)
            step = (mp.log(cdf) - target) * cdf / mp.npdf(z)
            z -= step
            if abs(step) <= tolerance * max(1, abs(z)):
                break
        else:
            raise ArithmeticError('quantile iteration did not converge')
    return +z


def isf(q):
    """Return ``Phi^{-1}(1 - q)`` for a complement ``q`` (exact in the upper tail)."""
    with mp.workdps(DPS):
        return -ppf(q)


def quantile(p=None, q=None):
    """Return the quantile of a probability given as ``p`` or as its complement ``q``."""
    if (p is None) == (q is None):
        raise ValueError('give exactly one of p and q')
    return ppf(p) if p is not None else isf(q)


# -- float interface -----------------------------------------------------------------------
#
# For tests and sweeps that hold their data as float arrays: floats (nested lists or arrays)
# in, floats (nested lists) out, the 50-digit work in between.  An ``mp.matrix`` argument is
# taken as it is, without rounding.


def as_mp_matrix(values):
    """Return an ``mp.matrix`` unchanged, or floats (a 1-D sequence is one row) exactly."""
    if isinstance(values, mp.matrix):
        return values
    rows = _rows(values)
    if not isinstance(rows[0], (list, tuple)):
        rows = [rows]
    return to_mp_matrix(rows)


def float_transition(A, t):
    """Return ``e^{A t}`` rounded to floats."""
    return to_float_matrix(expm(as_mp_matrix(A), t))


def float_gramian(A, Q, horizon):
    """Return ``int_0^T e^{A s} Q e^{A^T s} ds`` rounded to floats (:func:`gramian`)."""
    return to_float_matrix(gramian(as_mp_matrix(A), as_mp_matrix(Q), horizon))


def weight_gramian_input(B, Sigma, R=None):
    """Return ``B W^+ B^T`` (W = ``B^T Sigma^-1 B`` or R) as an ``mp.matrix``."""
    return effort(as_mp_matrix(B), as_mp_matrix(Sigma),
                  None if R is None else as_mp_matrix(R))[2]


def float_chain(A, B, Sigma, sample_time):
    """Return the exact ZOH chain ``(A_d, B_d, Sigma_d)`` rounded to floats."""
    a, b, sigma = as_mp_matrix(A), as_mp_matrix(B), as_mp_matrix(Sigma)
    return (to_float_matrix(expm(a, sample_time)), to_float_matrix(zoh_input(a, b, sample_time)),
            to_float_matrix(gramian(a, sigma, sample_time)))


@precise
def initial_state_terms(A, horizon, w, x0=None, P0=None):
    """
    Return ``(w^T e^{AT} x0, w^T e^{AT} P0 e^{A^T T} w)`` (0 for an absent x0 or P0).

    The two terms of the terminal statistic that a random initial state adds.
    """
    costate = expm(as_mp_matrix(A), horizon).T * as_mp_matrix(w).T
    mean = mp.mpf(0) if x0 is None else (costate.T * as_mp_matrix(x0).T)[0, 0]
    spread = mp.mpf(0) if P0 is None else quadratic(costate, as_mp_matrix(P0))
    return mean, spread


@precise
def energy_of_gap(gap, r2):
    """Return ``gap^2 / (2 R^2)`` as a float, the gap taken at full precision."""
    return float(mp.mpf(gap) ** 2 / (2 * mp.mpf(r2)))


# -- the whole problem -----------------------------------------------------------------------


class Reference:
    """
    All reference quantities of one plant, event and initial state, at :data:`DPS` digits.

    Parameters mirror the engine's model: ``A (n x n)``, ``B (n x m)``, ``Sigma``,
    ``horizon``, ``w``, ``threshold``, ``x0``, ``P0``, ``R``, ``sample_time``, all
    floats (or nested lists / arrays of floats), converted exactly.

    Attributes (``mp`` values): ``F = e^{A T}``, ``V`` (noise Gramian), ``W``
    (controllability Gramian of ``B weight^+ B^T``), ``weight``, ``weight_pinv``,
    ``Q``, ``v`` (terminal variance incl. ``F P0 F^T``), ``m0``, ``z0``, ``w_wc_w``,
    ``r2``; with a sample time also ``A_d``, ``B_d``, ``Sigma_d``, ``steps``,
    ``V_N``, ``W_zoh``, ``M_d``, ``M_d_pinv``, ``W_discrete``, ``w_wzoh_w``,
    ``w_wd_w``.
    """

    def __init__(self, A, B, Sigma, horizon, w, threshold=0.0, x0=None, P0=None, R=None,
                 sample_time=None, steps=None):
        with mp.workdps(DPS):
            self.A = to_mp_matrix(A)
            self.B = to_mp_matrix(B)
            self.Sigma = to_mp_matrix(Sigma)
            self.R = None if R is None else to_mp_matrix(R)
            self.horizon = mp.mpf(float(horizon))
            self.w = to_mp_vector(w)
            self.threshold = mp.mpf(float(threshold))
            n = self.A.rows
            self.x0 = mp.matrix(n, 1) if x0 is None else to_mp_vector(x0)
            self.P0 = None if P0 is None else to_mp_matrix(P0)
            self.F = expm(self.A, self.horizon)
            self.weight, self.weight_pinv, self.Q, self.rank = effort(self.B, self.Sigma, self.R)
            self.V = gramian(self.A, self.Sigma, self.horizon)
            self.W = gramian(self.A, self.Q, self.horizon)
            self.w_v_w_noise = quadratic(self.w, self.V)
            total = self.V
            if self.P0 is not None:
                total = self.V + self.F * self.P0 * self.F.T
            self.v = quadratic(self.w, total)
            self.m0 = (self.w.T * self.F * self.x0)[0, 0]
            self.w_wc_w = quadratic(self.w, self.W)
            self.r2 = self.w_wc_w / self.v
            self.sample_time = None
            if sample_time is not None:
                self._sample(mp.mpf(float(sample_time)), steps)

    @property
    def z0(self):
        """Model baseline quantile ``(m0 - threshold) / sqrt(v)``."""
        with mp.workdps(DPS):
            return (self.m0 - self.threshold) / mp.sqrt(self.v)

    def with_threshold(self, threshold):
        """Return a copy for another event level (the Gramians are shared)."""
        other = copy.copy(self)
        other.threshold = mp.mpf(float(threshold))
        return other

    def with_sample_time(self, sample_time, steps=None):
        """Return a copy with the sampled-data quantities for ``dt`` (and N steps)."""
        other = copy.copy(self)
        with mp.workdps(DPS):
            other._sample(mp.mpf(float(sample_time)), steps)
        return other

    def _sample(self, dt, steps):
        if steps is None:
            steps = int(mp.nint(self.horizon / dt))
        self.sample_time = dt
        self.steps = steps
        self.A_d = expm(self.A, dt)
        self.B_d = zoh_input(self.A, self.B, dt)
        self.Sigma_d = gramian(self.A, self.Sigma, dt)
        self.V_N = discrete_gramian(self.A_d, self.Sigma_d, steps)
        self.Q_zoh = symmetrize(self.B_d * self.weight_pinv * self.B_d.T / dt)
        self.W_zoh = discrete_gramian(self.A_d, self.Q_zoh, steps)
        self.M_d = symmetrize(self.B_d.T * solve(self.Sigma_d, self.B_d))
        self.M_d_pinv, self.rank_d = pinv_psd(self.M_d)
        self.Q_d = symmetrize(self.B_d * self.M_d_pinv * self.B_d.T)
        self.W_discrete = discrete_gramian(self.A_d, self.Q_d, steps)
        self.w_wzoh_w = quadratic(self.w, self.W_zoh)
        self.w_wd_w = quadratic(self.w, self.W_discrete)

    # -- probabilities and energies --------------------------------------------------------

    @precise
    def baseline(self, p0=None, q0=None):
        """Return ``(z0, p0, q0)``: from the given p0 or q0, else from the model."""
        if p0 is not None or q0 is not None:
            z0 = quantile(p0, q0)
        else:
            z0 = self.z0
        return z0, ncdf(z0), ncdf(-z0)

    @precise
    def min_energy(self, p1=None, q1=None, p0=None, q0=None):
        """Return a dict of ``z_gap, e_min, beta, shift, p0, q0`` (and sampled energies)."""
        z0, base_p, base_q = self.baseline(p0, q0)
        gap = quantile(p1, q1) - z0
        out = {'z0': z0, 'p0': base_p, 'q0': base_q, 'z_gap': gap,
               'e_min': gap * gap / (2 * self.r2), 'beta': gap * mp.sqrt(self.v) / self.w_wc_w,
               'shift': gap * mp.sqrt(self.v), 'r2': self.r2, 'w_v_w': self.v,
               'w_wc_w': self.w_wc_w}
        if self.sample_time is not None:
            out['e_min_zoh'] = gap * gap * self.v / (2 * self.w_wzoh_w)
            out['e_min_discrete'] = gap * gap * self.v / (2 * self.w_wd_w)
        return out

    @precise
    def probability_at_energy(self, energy, p0=None, q0=None):
        """Return a dict of ``p1_max, q1_max, p1_min, q1_min, z_shift``."""
        z0, base_p, base_q = self.baseline(p0, q0)
        shift = mp.sqrt(2 * mp.mpf(float(energy)) * self.r2)
        return {'z_shift': shift, 'p0': base_p, 'q0': base_q,
                'p1_max': ncdf(z0 + shift), 'q1_max': ncdf(-(z0 + shift)),
                'p1_min': ncdf(z0 - shift), 'q1_min': ncdf(-(z0 - shift))}

    # -- controls --------------------------------------------------------------------------

    @precise
    def control(self, beta, t):
        """Return the matched filter ``u(t) = beta weight^+ B^T e^{A^T (T - t)} w`` (m x 1)."""
        costate = expm(self.A.T, self.horizon - mp.mpf(t)) * self.w
        return mp.mpf(beta) * (self.weight_pinv * self.B.T * costate)

    @precise
    def continuous_energy_and_shift(self, times, weights, controls):
        """
        Return ``(1/2 sum_k c_k u_k^T weight u_k, sum_k c_k w^T e^{A (T - t_k)} B u_k)``.

        ``times`` are floats (taken exactly), ``weights`` the quadrature weights
        (mp), ``controls`` the engine's ``u(t_k)`` rows (floats, taken exactly).
        """
        energy = mp.mpf(0)
        shift = mp.mpf(0)
        for t, c, row in zip(times, weights, controls):
            u = to_mp_vector(row)
            energy += c * quadratic(u, self.weight) / 2
            costate = expm(self.A.T, self.horizon - mp.mpf(float(t))) * self.w
            shift += c * (costate.T * self.B * u)[0, 0]
        return energy, shift

    @precise
    def zoh_energy_and_shift(self, controls, mode):
        """
        Return ``(energy, shift)`` of a ZOH sequence (rows of floats, taken exactly).

        ``energy`` is ``1/2 sum dt U^T weight U`` (mode 'zoh') or ``1/2 sum U^T M_d U``
        ('discrete'); ``shift = sum_k w^T A_d^{N-1-k} B_d U_k``.
        """
        metric = self.weight * self.sample_time if mode == 'zoh' else self.M_d
        rows = [to_mp_vector(row) for row in _rows(controls)]
        energy = mp.fsum(quadratic(u, metric) for u in rows) / 2
        costate = self.w
        shift = mp.mpf(0)
        for u in reversed(rows):
            shift += (costate.T * self.B_d * u)[0, 0]
            costate = self.A_d.T * costate
        return energy, shift

    @precise
    def zoh_sequence(self, shift, mode):
        """Return the optimal ZOH rows ``U_k`` (list of m x 1) reaching a terminal mean shift."""
        if mode == 'zoh':
            gain = self.weight_pinv * self.B_d.T / self.sample_time
            scale = shift / self.w_wzoh_w
        else:
            gain = self.M_d_pinv * self.B_d.T
            scale = shift / self.w_wd_w
        rows = []
        costate = self.w
        for _ in range(self.steps):
            rows.append(scale * (gain * costate))
            costate = self.A_d.T * costate
        return rows[::-1]


# -- closed-loop (feedback) optimum ----------------------------------------------------------
#
# Appended for the feedback engine.  Independent of it: the binary divergence from its
# definition, and the Doob h-transform multiplier ``kappa d/dz log h`` from Phi and phi
# directly (the engine uses Mills ratios), both at 50 digits.


@precise
def binary_kl(p1=None, p0=None, q1=None, q0=None):
    """Return ``kl(p1 || p0) = p1 log(p1/p0) + q1 log(q1/q0)``; probabilities as p or q."""
    p1 = mp.mpf(p1) if p1 is not None else 1 - mp.mpf(q1)
    q1 = mp.mpf(q1) if q1 is not None else 1 - p1
    p0 = mp.mpf(p0) if p0 is not None else 1 - mp.mpf(q0)
    q0 = mp.mpf(q0) if q0 is not None else 1 - p0
    return p1 * mp.log(p1 / p0) + q1 * mp.log(q1 / q0)


def _h_parts(p1, q1, p0, q0, remaining, z):
    s = mp.sqrt(remaining)
    up, down = mp.ncdf(z / s), mp.ncdf(-z / s)
    h = (p1 / p0) * up + (q1 / q0) * down
    dh = (p1 / p0 - q1 / q0) * mp.npdf(z / s) / s
    return h, dh


@precise
def h_transform_multiplier(kappa, p1, q1, p0, q0, remaining, z):
    """Return ``kappa d/dz log h(u, z)`` (normalized units) at 50 digits."""
    h, dh = _h_parts(mp.mpf(p1), mp.mpf(q1), mp.mpf(p0), mp.mpf(q0), mp.mpf(remaining),
                     mp.mpf(z))
    return mp.mpf(kappa) * dh / h


# -- piecewise-constant plants (schedules) -----------------------------------------------------
#
# Appended for the schedule engine.  Independent of its composition and doubling: the sampled
# chain is built step by step from the definition (each grid step cut at the boundaries it
# crosses, its sub-interval exponentials, ZOH inputs and noise Gramians at 50 digits) and the
# discrete Gramians are the plain sums over the steps.


def _segment_parts(segment):
    """Return ``(duration, A, B, Sigma, R)`` of a segment given as a dict of floats, exactly."""
    return (mp.mpf(float(segment['duration'])), as_mp_matrix(segment['A']),
            as_mp_matrix(segment['B']), as_mp_matrix(segment['Sigma']),
            None if segment.get('R') is None else as_mp_matrix(segment['R']))


class ScheduleReference:
    """
    Reference quantities of a piecewise-constant plant at :data:`DPS` digits.

    Attributes (``mp`` values): ``F`` (``Psi(T, 0)``), ``V``, ``W`` (each segment's Gramian
    moved to T by the later segments' exponentials), ``v``, ``m0``, ``w_wc_w``, ``r2``; with
    a sample time ``steps``, ``chain`` (per step ``(A_d, B_d, Sigma_d, M_step)``), ``V_N``,
    ``W_zoh``, ``W_discrete``, ``w_wzoh_w``, ``w_wd_w``.

    Parameters
    ----------
    segments : list of dict
        In time order, each with ``duration``, ``A``, ``B``, ``Sigma`` and optionally
        ``R`` (floats, converted exactly).
    w, threshold, x0 :
        The event and the initial mean (floats).
    sample_time : float, optional
        dt; the grid is ``j T / N`` with ``N = round(T / dt)``.

    """

    def __init__(self, segments, w, threshold=0.0, x0=None, sample_time=None):
        with mp.workdps(DPS):
            self.segments = [_segment_parts(segment) for segment in segments]
            self.horizon = mp.fsum(part[0] for part in self.segments)
            self.boundaries = [mp.mpf(0)]
            for part in self.segments:
                self.boundaries.append(self.boundaries[-1] + part[0])
            self.w = to_mp_vector(w)
            n = self.w.rows
            self.threshold = mp.mpf(float(threshold))
            self.x0 = mp.matrix(n, 1) if x0 is None else to_mp_vector(x0)
            self.weights = [effort(B, Sigma, R) for _, _, B, Sigma, R in self.segments]
            self.F = identity(n)
            self.V = mp.matrix(n, n)
            self.W = mp.matrix(n, n)
            for (duration, A, _, Sigma, _), weight in zip(self.segments, self.weights):
                step = expm(A, duration)
                self.V = step * self.V * step.T + gramian(A, Sigma, duration)
                self.W = step * self.W * step.T + gramian(A, weight[2], duration)
                self.F = step * self.F
            self.V, self.W = symmetrize(self.V), symmetrize(self.W)
            self.v = quadratic(self.w, self.V)
            self.m0 = (self.w.T * self.F * self.x0)[0, 0]
            self.w_wc_w = quadratic(self.w, self.W)
            self.r2 = self.w_wc_w / self.v
            self.sample_time = None
            if sample_time is not None:
                self._sample(float(sample_time))

    @property
    def z0(self):
        """Model baseline quantile ``(m0 - threshold) / sqrt(v)``."""
        with mp.workdps(DPS):
            return (self.m0 - self.threshold) / mp.sqrt(self.v)

    @precise
    def transition(self, t, s):
        """Return ``Psi(t, s)`` for ``0 <= s <= t <= T`` (product over the segments between)."""
        t, s = mp.mpf(float(t)), mp.mpf(float(s))
        out = identity(self.w.rows)
        for (_, A, _, _, _), start, end in zip(self.segments, self.boundaries,
                                               self.boundaries[1:]):
            length = min(end, t) - max(start, s)
            if length > 0:
                out = expm(A, length) * out
        return out

    @precise
    def min_energy(self, p1):
        """Return ``(gap, e_min)`` from the model baseline to p1 (continuous)."""
        gap = ppf(p1) - self.z0
        return gap, gap * gap / (2 * self.r2)

    def _pieces(self, start, end):
        """Return the (segment index, length) sub-intervals of ``[start, end]``."""
        out = []
        for index, (low, high) in enumerate(zip(self.boundaries, self.boundaries[1:])):
            length = min(high, end) - max(low, start)
            if length > 0:
                out.append((index, length))
        return out

    def _sample(self, dt):
        steps = int(mp.nint(self.horizon / mp.mpf(dt)))
        dt = self.horizon / steps
        # A boundary within 16 roundings of a grid point lies on it (the engine's rule).
        snapped = []
        unit = 16 * mp.mpf(2) ** -52
        for boundary in self.boundaries:
            nearest = mp.nint(boundary / dt)
            near = abs(boundary / dt - nearest) <= unit * max(1, nearest)
            snapped.append(nearest * dt if near else boundary)
        saved, self.boundaries = self.boundaries, snapped
        n = self.w.rows
        cache = {}

        def piece(index, length):
            key = (index, mp.nstr(length, 40))
            if key not in cache:
                _, A, B, Sigma, _ = self.segments[index]
                cache[key] = (expm(A, length), zoh_input(A, B, length),
                              gramian(A, Sigma, length))
            return cache[key]

        self.chain = []
        for j in range(steps):
            A_d, B_d, Sigma_d = identity(n), None, mp.matrix(n, n)
            M_step = None
            for index, length in self._pieces(j * dt, (j + 1) * dt):
                E, G, S = piece(index, length)
                B_d = G if B_d is None else E * B_d + G
                Sigma_d = E * Sigma_d * E.T + S
                A_d = E * A_d
                term = self.weights[index][0] * length
                M_step = term if M_step is None else M_step + term
            self.chain.append((A_d, B_d, symmetrize(Sigma_d), symmetrize(M_step)))
        self.boundaries = saved
        self.sample_time, self.steps = dt, steps
        self.V_N = mp.matrix(n, n)
        self.W_zoh = mp.matrix(n, n)
        self.W_discrete = mp.matrix(n, n)
        for A_d, B_d, Sigma_d, M_step in self.chain:
            M_d = symmetrize(B_d.T * solve(Sigma_d, B_d))
            Q_zoh = B_d * pinv_psd(M_step)[0] * B_d.T
            Q_d = B_d * pinv_psd(M_d)[0] * B_d.T
            self.V_N = A_d * self.V_N * A_d.T + Sigma_d
            self.W_zoh = A_d * self.W_zoh * A_d.T + Q_zoh
            self.W_discrete = A_d * self.W_discrete * A_d.T + Q_d
        self.V_N, self.W_zoh = symmetrize(self.V_N), symmetrize(self.W_zoh)
        self.W_discrete = symmetrize(self.W_discrete)
        self.w_wzoh_w = quadratic(self.w, self.W_zoh)
        self.w_wd_w = quadratic(self.w, self.W_discrete)


# -- positive semidefinite noise -------------------------------------------------------------
#
# Appended for a singular Sigma.  ``Sigma^+`` comes from ``mp.eigsy`` at 50 digits with the
# rank cut of :func:`pinv_psd` (exact zeros of the data come out near 1e-50), independent of
# the engine's correlation-matrix factor and its pseudo-inverse of the factor.


@precise
def effort_semidefinite(B, Sigma, rtol=PINV_RTOL):
    """Return ``(M, M^+, B M^+ B^T, rank)`` for ``M = B^T Sigma^+ B`` (Sigma PSD)."""
    sigma_pinv, _ = pinv_psd(Sigma, rtol)
    weight = symmetrize(B.T * sigma_pinv * B)
    pinv, rank = pinv_psd(weight)
    return weight, pinv, symmetrize(B * pinv * B.T), rank


@precise
def range_defect(B, Sigma, rtol=PINV_RTOL):
    """Return ``|(I - Sigma Sigma^+) B|_F / |B|_F``: how far range(B) leaves range(Sigma)."""
    b, sigma = as_mp_matrix(B), as_mp_matrix(Sigma)
    sigma_pinv, _ = pinv_psd(sigma, rtol)
    outside = b - sigma * sigma_pinv * b
    return frobenius(outside) / frobenius(b)


@precise
def controllability_form(A, B, R, horizon, w):
    """Return ``w^T W_c w`` with ``W_c = int_0^T e^{As} B R^-1 B^T e^{A^T s} ds`` (R given)."""
    b, weight = as_mp_matrix(B), as_mp_matrix(R)
    Q = symmetrize(b * mp.inverse(weight) * b.T)
    return quadratic(to_mp_vector(w), gramian(as_mp_matrix(A), Q, horizon))


class SemidefiniteReference(Reference):
    """
    :class:`Reference` for a positive semidefinite Sigma.

    Without R the effort is ``M = B^T Sigma^+ B`` (:func:`effort_semidefinite`); with R,
    R.  The noise Gramian, the terminal variance and the mean are the parent's (they
    need no inverse).  The sampled chain's ``M_d = B_d^T Sigma_d^-1 B_d`` is the
    parent's too: ``Sigma_d`` is positive definite whenever A spreads the noise to every
    state, which the plants of these references do.  The direction must have a
    terminal variance (``v > 0``).
    """

    def __init__(self, A, B, Sigma, horizon, w, R=None, sample_time=None, steps=None,
                 **initial):
        # The parent with R standing in for the effort (no inverse of Sigma is formed),
        # then the effort of Sigma^+ in its place.
        inputs = len(_rows(B)[0])
        stand_in = R if R is not None else [[1.0 if i == j else 0.0 for j in range(inputs)]
                                            for i in range(inputs)]
        super().__init__(A, B, Sigma, horizon, w, R=stand_in, **initial)
        with mp.workdps(DPS):
            if R is None:
                self.R = None
                self.weight, self.weight_pinv, self.Q, self.rank = effort_semidefinite(
                    self.B, self.Sigma)
                self.W = gramian(self.A, self.Q, self.horizon)
                self.w_wc_w = quadratic(self.w, self.W)
                self.r2 = self.w_wc_w / self.v
            if sample_time is not None:
                self._sample(mp.mpf(float(sample_time)), steps)
