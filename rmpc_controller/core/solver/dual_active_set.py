"""Dual active-set finisher of the PDNN (Goldfarb & Idnani), one function for both backends.

The PDNN (:mod:`rmpc_controller.core.solver.pdnn`, with polishing) hands a problem to this finisher
when its network stalls (``step='switch'``: the first window of ``FINISH_WINDOW`` iterations
in which the best residual did not halve) or when an answer meets its tolerance without
being an exact KKT point of an active set.  With H semidefinite the same routine also finds
the minimum-norm direction of unbounded descent (:func:`recession`).  The finisher is the
dual method of

    D. Goldfarb, A. Idnani, "A numerically stable dual method for solving strictly convex
    quadratic programs", Mathematical Programming 27 (1983) 1-33,

for

    minimize 1/2 z^T H z + c^T z   subject to   a_k^T z <= b_k   (k: the rows of E and the
                                                                   finite bounds of z)

with H positive definite (plus ``reg`` times the identity).  It starts at the unconstrained
minimum -H^-1 c and adds one violated constraint at a time, each time dropping active
constraints whose multiplier would turn negative, so that every iterate is the optimum of
the QP on the constraints added so far; for a strictly convex QP it ends after finitely
many steps, either at the solution or at a constraint that no step can satisfy (then the
constraints are infeasible and the multipliers of the last step are a Farkas certificate:
``mu >= 0``, ``sum mu_k a_k = 0``, ``sum mu_k b_k < 0``).  The steps are computed densely in
the metric of H (``W = L^-1 N`` for the active normals N, H = L L^T, the Gram matrix W^T W
factorised at every step): for the sizes of the PDNN's problems (n <= 50) that is cheap and
needs no factor updates.

Whatever it returns is checked by the caller: a solution only counts when it meets the
PDNN's own stopping test (eq. 50), and an infeasibility certificate only when it passes the
PDNN's certificate test, so rounding in the finisher can cost a stall more, never a wrong
answer.

The module imports numpy only and its functions use only what numba compiles:
:mod:`~rmpc_controller.core.solver.pdnn` calls them as they are,
:mod:`~rmpc_controller.core.solver.numba_kernel`
compiles the same functions (there is one implementation).
"""

import math

import numpy as np

#: The functions (the kernel compiles them all, :func:`numba_kernel._compiled`).
FUNCTIONS = ('ww_a', 'cholesky', 'forward', 'backward', 'constraint', '_most_violated',
             '_direction', '_drop', '_factor', '_workspace', '_farkas', '_add',
             'dual_active_set', 'recession')
#: Status codes of :func:`dual_active_set`.
DAS_FAILED, DAS_SOLVED, DAS_INFEASIBLE = 0, 1, 2
#: Code of :func:`_add` when the constraint was added (the solve goes on).
ADDED = -1
#: Relative pivot below which H (+ reg I) is not positive definite for the finisher.
CHOL_PIVOT = 1e-14
#: A constraint is violated when a^T z - b > VIOLATION * max(1, |b|) * ||a||.
VIOLATION = 1e-12
#: A dependent violated constraint whose violation is below ROUNDING * max(1, |b|) * ||a|| (a
#: degenerate vertex met to rounding) is set aside instead of declared infeasible.
ROUNDING = 1e-8
#: A new normal is dependent on the active ones when its part orthogonal to them (in the H
#: metric) has a relative norm below DEPENDENT.
DEPENDENT = 1e-10


def cholesky(a, n, out):
    """Lower Cholesky factor of a[:n, :n] into out; False if a pivot is not positive."""
    amax = 0.0
    for i in range(n):
        amax = max(amax, abs(a[i, i]))
    if amax <= 0.0:
        return n == 0
    for j in range(n):
        s = a[j, j]
        for p in range(j):
            s -= out[j, p] * out[j, p]
        if not s > CHOL_PIVOT * amax:
            return False
        d = math.sqrt(s)
        out[j, j] = d
        for i in range(j + 1, n):
            t = a[i, j]
            for p in range(j):
                t -= out[i, p] * out[j, p]
            out[i, j] = t / d
        for i in range(j):
            out[i, j] = 0.0
    return True


def ww_a(a, n):
    """Return the squared norm of a[:n]."""
    s = 0.0
    for j in range(n):
        s += a[j] * a[j]
    return s


def forward(low, n, v, out):
    """Solve L x = v (L lower, n x n) into out."""
    for i in range(n):
        s = v[i]
        for p in range(i):
            s -= low[i, p] * out[p]
        out[i] = s / low[i, i]


def backward(low, n, v, out):
    """Solve L^T x = v (L lower, n x n) into out."""
    for i in range(n - 1, -1, -1):
        s = v[i]
        for p in range(i + 1, n):
            s -= low[p, i] * out[p]
        out[i] = s / low[i, i]


def constraint(es, b, lo, hi, n, m, k, a):
    """Fill in the normal a of constraint k and return its right-hand side.

    k < m: row k of E; then z_i <= hi_i; then -z_i <= -lo_i.
    """
    if k < m:
        for j in range(n):
            a[j] = es[k, j]
        return b[k]
    for j in range(n):
        a[j] = 0.0
    if k < m + n:
        a[k - m] = 1.0
        return hi[k - m]
    a[k - m - n] = -1.0
    return -lo[k - m - n]


def _most_violated(es, b, lo, hi, n, m, z, active, a):
    """Index of the most violated constraint (violation over ||a||) not active, or -1."""
    best, worst = -1, 0.0
    for k in range(m + 2 * n):
        if active[k]:
            continue
        bk = constraint(es, b, lo, hi, n, m, k, a)
        if not math.isfinite(bk):
            continue
        s, na = -bk, 0.0
        for j in range(n):
            s += a[j] * z[j]
            na += a[j] * a[j]
        na = math.sqrt(na)
        if na == 0.0:
            continue
        if s > VIOLATION * max(1.0, abs(bk)) * na and s / na > worst:
            best, worst = k, s / na
    return best


def _direction(low, w, na, wp, n, gram, lg, r, v, dz, tmp):
    """Set r = (W^T W)^-1 W^T wp, v = wp - W r, dz = -L^-T v; False if W^T W is singular."""
    for i in range(na):
        for j in range(na):
            s = 0.0
            for p in range(n):
                s += w[p, i] * w[p, j]
            gram[i, j] = s
    if not cholesky(gram, na, lg):
        return False
    for i in range(na):
        s = 0.0
        for p in range(n):
            s += w[p, i] * wp[p]
        tmp[i] = s
    forward(lg, na, tmp, r)
    backward(lg, na, r, tmp)
    for i in range(na):
        r[i] = tmp[i]
    for p in range(n):
        s = wp[p]
        for i in range(na):
            s -= w[p, i] * r[i]
        v[p] = s
    backward(low, n, v, dz)
    for p in range(n):
        dz[p] = -dz[p]
    return True


def _drop(w, act, lam, na, j, n):
    """Remove active position j (columns of W, act, lam shift left); returns na - 1."""
    for i in range(j, na - 1):
        act[i] = act[i + 1]
        lam[i] = lam[i + 1]
        for p in range(n):
            w[p, i] = w[p, i + 1]
    return na - 1


def _factor(h, n, reg, low):
    """Lower Cholesky factor of 0.5 (H + H^T) + reg I into low; False if not definite."""
    hr = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            hr[i, j] = 0.5 * (h[i, j] + h[j, i])
        hr[i, i] += reg
    return cholesky(hr, n, low)


def _workspace(n, m):
    """Return the arrays of one solve (the order :func:`_add` unpacks them in).

    W = L^-1 N (one column per active constraint), the active constraint indices and their
    multipliers (>= 0), the active flags of the m + 2 n constraints, and scratch vectors.
    """
    return (np.zeros((n, n + 1)), np.zeros(n + 1, np.int64), np.zeros(n + 1),
            np.zeros(m + 2 * n, np.bool_), np.empty(n), np.empty(n), np.empty(n), np.empty(n),
            np.empty(n + 1), np.empty(n + 1), np.empty((n + 1, n + 1)),
            np.zeros((n + 1, n + 1)))


def _farkas(cert, m, p, act, r, na):
    """Write the rows' part of the Farkas multipliers of the infeasible constraint p."""
    for i in range(m):
        cert[i] = 0.0
    if p < m:
        cert[p] = 1.0
    for i in range(na):
        if act[i] < m:
            cert[act[i]] = max(-r[i], 0.0)


def _add(qp, dims, p, low, z, ws, na, steps, cert):
    """Make the violated constraint p active: the inner loop of Goldfarb-Idnani.

    ``dims`` = (n, m, max_steps).  Steps along the direction that satisfies p, dropping
    the active constraints whose multiplier reaches 0 on the way, until p is met.  Returns
    (ADDED, DAS_INFEASIBLE or DAS_FAILED, the active count, the steps so far).
    """
    h, c, es, b, lo, hi = qp
    n, m, max_steps = dims
    w, act, lam, active, a, wp, v, dz, tmp, r, gram, lg = ws
    bp = constraint(es, b, lo, hi, n, m, p, a)
    forward(low, n, a, wp)
    lam_p = 0.0
    while True:
        steps += 1
        if steps > max_steps:
            return DAS_FAILED, na, steps
        if not _direction(low, w, na, wp, n, gram, lg, r, v, dz, tmp):
            return DAS_FAILED, na, steps
        vv, ww = 0.0, 0.0
        for q in range(n):
            vv += v[q] * v[q]
            ww += wp[q] * wp[q]
        s = -bp
        for q in range(n):
            s += a[q] * z[q]
        t2 = s / vv if vv > DEPENDENT * DEPENDENT * ww else math.inf
        t1, jdrop = math.inf, -1
        for i in range(na):
            if r[i] > 0.0 and lam[i] / r[i] < t1:
                t1, jdrop = lam[i] / r[i], i
        if t1 == math.inf and t2 == math.inf:
            if s <= ROUNDING * max(1.0, abs(bp)) * math.sqrt(ww_a(a, n)):
                active[p] = True     # dependent and met to rounding: set aside
                return ADDED, na, steps
            _farkas(cert, m, p, act, r, na)
            return DAS_INFEASIBLE, na, steps
        t = min(t1, t2)
        if t2 < math.inf:
            for q in range(n):
                z[q] += t * dz[q]
        for i in range(na):
            lam[i] -= t * r[i]
        lam_p += t
        if t2 <= t1:
            act[na] = p
            lam[na] = lam_p
            for q in range(n):
                w[q, na] = wp[q]
            active[p] = True
            return ADDED, na + 1, steps
        active[act[jdrop]] = False
        na = _drop(w, act, lam, na, jdrop, n)


def dual_active_set(qp, n, m, reg, max_steps, z, y, cert):
    """Goldfarb-Idnani on min 1/2 z^T (H + reg I) z + c^T z, E z <= b, lo <= z <= hi.

    ``qp`` = (H, c, E, b, lo, hi).  Writes z (n,) and y (m,) (the PDNN's sign convention:
    y = -multiplier <= 0); with an infeasible result, cert (m,) holds the rows' part of the
    Farkas multipliers (>= 0, the bounds' part is implied by the box).  Returns DAS_SOLVED,
    DAS_INFEASIBLE or DAS_FAILED (H + reg I not positive definite, a singular active set,
    or max_steps reached).
    """
    h, c, es, b, lo, hi = qp
    low = np.zeros((n, n))
    if not _factor(h, n, reg, low):
        return DAS_FAILED
    ws = _workspace(n, m)
    act, lam, active, a, tmp = ws[1], ws[2], ws[3], ws[4], ws[8]
    forward(low, n, c, tmp)          # the unconstrained minimum -H^-1 c
    backward(low, n, tmp[:n], z)
    for j in range(n):
        z[j] = -z[j]
    na = 0
    steps = 0
    while True:
        p = _most_violated(es, b, lo, hi, n, m, z, active, a)
        if p < 0:
            break
        status, na, steps = _add(qp, (n, m, max_steps), p, low, z, ws, na, steps, cert)
        if status != ADDED:
            return status
    for i in range(m):
        y[i] = 0.0
    for i in range(na):
        if act[i] < m:
            y[act[i]] = -lam[i]
    return DAS_SOLVED


def recession(c, e, zmin, zmax, n, m, basis, p, max_steps, dz):
    """Minimum-norm direction of unbounded descent of the QP in the span of basis[:, :p].

    ``basis`` holds an orthonormal basis of the null space of H (p columns), so every d = N w
    has H d = 0 and the QP is unbounded below exactly if some d has c^T d < 0, E d <= 0 and
    d_i <= 0 / >= 0 where z_max_i / z_min_i is finite.  Solves, with
    :func:`dual_active_set` (H = I: strictly convex),

        minimize 1/2 |w|^2   subject to   c^T N w <= -1,  E N w <= 0,
                                          (N w)_i <= 0 (z_max_i finite),
                                          -(N w)_i <= 0 (z_min_i finite),

    and writes dz = N w (unique: the minimum-norm point of a closed convex set).  Returns
    True if found, False if there is none (the constraints are infeasible: the QP is
    bounded below on its recession cone) or the routine failed.  The caller still checks
    dz with its certificate test.
    """
    if p == 0:
        return False
    nr = 1 + m
    for i in range(n):
        if zmax[i] < math.inf:
            nr += 1
        if zmin[i] > -math.inf:
            nr += 1
    a = np.zeros((nr, p))
    rb = np.zeros(nr)
    for q in range(p):
        s = 0.0
        for i in range(n):
            s += c[i] * basis[i, q]
        a[0, q] = s
    rb[0] = -1.0
    for k in range(m):
        for q in range(p):
            s = 0.0
            for i in range(n):
                s += e[k, i] * basis[i, q]
            a[1 + k, q] = s
    r = 1 + m
    for i in range(n):
        if zmax[i] < math.inf:
            for q in range(p):
                a[r, q] = basis[i, q]
            r += 1
        if zmin[i] > -math.inf:
            for q in range(p):
                a[r, q] = -basis[i, q]
            r += 1
    eye = np.zeros((p, p))
    for q in range(p):
        eye[q, q] = 1.0
    w, y, cert = np.zeros(p), np.zeros(nr), np.zeros(nr)
    free_lo, free_hi = np.full(p, -math.inf), np.full(p, math.inf)
    if dual_active_set((eye, np.zeros(p), a, rb, free_lo, free_hi), p, nr, 0.0, max_steps, w,
                       y, cert) != DAS_SOLVED:
        return False
    for i in range(n):
        s = 0.0
        for q in range(p):
            s += basis[i, q] * w[q]
        dz[i] = s
    return True
