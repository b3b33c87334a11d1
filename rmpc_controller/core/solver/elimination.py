"""Exact elimination of separable variables around the LVI-PDNN (``PdnnOptions.eliminate``).

A variable j of the QP  minimize 1/2 z'Hz + c'z  s.t.  E z <= b,  z_min <= z <= z_max  is
*separable* when no row of E contains it (column j of E is zero), H_jj > 0, and H couples it
to no other separable variable.  Write z = [x, d] with d the separable variables.  For a
given x, each d_j is then found by itself:

    d_j(x) = clip(-(c_j + H_jx x) / H_jj, z_min_j, z_max_j),

which is the equilibrium of the network's d neurons for that x (their projection equation
with the step 1 / H_jj).  Eliminating them is the network's singular-perturbation limit:
the d neurons are taken as infinitely fast, and the network runs on x and the duals only.

The problem left in x is convex and piecewise quadratic.  On a saturation pattern (which
d_j sit at which bound, which are free: S and U) it is the QP

    H_r = H_xx - H_xU diag(1 / H_UU) H_Ux,   c_r = c_x + H_xS d_S - H_xU (c_U / H_UU),

with the rows E_x, b and the box of x unchanged.  H_r is the Schur complement of the free
d's in the PSD H, so it is PSD.  The pattern is settled as a primal-dual active-set method
settles its active set (Hintermüller, Ito & Kunisch 2002, SIAM J. Optim. 13(3)):

1. start from the pattern of the warm start's d (without one: of d(x) at x = 0 in its box);
2. solve the pattern's QP with the network, warm-started at the point so far;
3. take the pattern of d(x) at its solution, and go on at 2 while it changes.

A problem ends when the full problem's residual (eq. 50) meets the stopping test.  That
residual is the pattern QP's when the pattern is the solution's, because the d part is
then exactly 0.  The rows E_x are the same on every pattern and the box of d is not empty,
so an infeasible pattern QP means an infeasible QP, and the network's verdict stands.  A
problem whose network stops for another reason ('max_iter', 'unbounded'), whose pattern
stops changing without passing the test, or that is not settled in ``ELIMINATE_ROUNDS``
rounds is solved by the network on the full problem from where it got to, within what is
left of ``max_iter``.  Every network solve counts against ``max_iter``.

Why (docs/benchmarks.md): in the controller's paper mode (z = [du, d], the
cost ||f + G du + d||_Q^2 + ||du||_R^2, d boxed), cond(H) is 2.6e5 on subsystem 2 and an
explicit network's rate is bound by it.  On the pattern QPs, H_r is 2R where every d is
free and 2(R + G_S' Q_S G_S) where the d's of S sit at their bounds: conditioned like the
``none`` mode's Hessian (at most 4.7e3 on the recorded QPs).

The functions of :data:`FUNCTIONS` are written in loops over plain numpy arrays, like
:mod:`.dual_active_set`: the numpy backend runs them as they are, and
:mod:`.numba_kernel` compiles the same source (one algorithm, the orchestration in
:func:`solve` shared).  Only numpy is imported; the network is passed in.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from .result import ValidatedQP
from .tuning import ELIMINATE_ROUNDS, ELIMINATE_WINDOW, STATUS_NAMES

#: The loop functions :mod:`.numba_kernel` compiles (with the signatures of :data:`SIGNATURES`),
#: and the helpers they call.
FUNCTIONS = ('separable_mask', 'start', 'pattern_qp', 'settle')
HELPERS = ('_h', '_free_d', '_side', '_decide')
#: The argument bundles of those functions (tuples of arrays, each a name below):
#:
#: - ``qp``: the batch's (H (B, n, n), c, E (B, m, n), b, z_min, z_max), as passed;
#: - ``split``: (xi, ji), the indices of the x variables and of the separable ones (d);
#: - ``rounds``: the state of the rounds, (x (B, nx), y (B, m), pattern p (B, k), working
#:   rows w (B, m), slot (B, m), changes (B,), kept (B,), code (B,)), :class:`_Rounds`'s
#:   arrays of those names;
#: - ``pattern``: the pattern QPs' arrays (hr, cr, ex, bx, lox, hix, wx) of ``pattern_qp``;
#: - ``net``: the network's outputs on the pattern QPs (x, y on the slots, status,
#:   iterations, network time);
#: - ``limits``: (tol, max_iter, rounds, window_cap), the stopping tolerance, the iteration
#:   cap, ELIMINATE_ROUNDS and ELIMINATE_WINDOW;
#: - ``out``: the outputs (z, y, converged, iterations, residual, network_time, status),
#:   as the network returns them (:attr:`_Rounds.out`).
BUNDLES = {
    'qp': ('f3', 'f2', 'f3', 'f2', 'f2', 'f2'),
    'split': ('i1', 'i1'),
    'rounds': ('F2', 'F2', 'S2', 'B2', 'I2', 'I1', 'B1', 'S1'),
    'pattern': ('F3', 'F2', 'F3', 'F2', 'F2', 'F2', 'F2'),
    'net': ('f2', 'f2', 's1', 'i1', 'f1'),
    'limits': ('f0', 'i0', 'i0', 'i0'),
    'out': ('F2', 'F2', 'B1', 'I1', 'F1', 'F1', 'S1'),
}
#: Their argument types, for :mod:`.numba_kernel` to compile them with (numba-free codes): a
#: letter for the type (f float64, i int64, s int8, b bool), upper case for an array the
#: function writes, then the number of dimensions (0: a scalar), or the name of a bundle of
#: :data:`BUNDLES` (a tuple of those).  Arrays are of any layout and, when only read,
#: read-only, so that no call compiles them again.
SIGNATURES = {
    'separable_mask': ('i0', 'f3', 'f3', 'B1'),
    'start': (None, 'qp', 'f2', 'b0', 'f0', 'split', 'rounds'),
    'pattern_qp': ('i0', 'qp', 'split', 'i1', 'rounds', 'pattern'),
    'settle': ('i0', 'qp', 'split', 'i1', 'net', 'limits', 'rounds', 'out'),
}
"""Return type first (None: none), then the arguments."""

SOLVED = STATUS_NAMES.index('solved')
INFEASIBLE = STATUS_NAMES.index('infeasible')
MAX_ITER = STATUS_NAMES.index('max_iter')


def separable_mask(h, e, keep):
    """Mark the separable variables of a batch (those of all its problems) in ``keep``.

    j is kept when E[:, j] = 0 and H_jj > 0 in every problem and H couples it to no
    variable kept before it (index order).  Returns the number kept.
    """
    bsz, m, n = e.shape
    count = 0
    for j in range(n):
        ok = True
        for b in range(bsz):
            if not h[b, j, j] > 0.0:
                ok = False
            for i in range(m):
                if e[b, i, j] != 0.0:
                    ok = False
            for k in range(j):
                if keep[k] and (h[b, j, k] != 0.0 or h[b, k, j] != 0.0):
                    ok = False
            if not ok:
                break
        keep[j] = ok
        if ok:
            count += 1
    return count


def _h(h, b, i, j):
    """Entry (i, j) of 0.5 (H + H') of problem b: H as passed, symmetrised where it is read.

    Exactly H_ij for a symmetric H, so data symmetrised before (``validate_qp``) and data
    passed as they are (``trusted_solver``) give the same numbers, without a copy of H.
    """
    return 0.5 * (h[b, i, j] + h[b, j, i])


def _free_d(h, c, xi, b, j, x):
    """-(c_j + H_jx x) / H_jj of problem ``b`` at ``x`` (values of the x variables ``xi``)."""
    s = c[b, j]
    for r in range(xi.size):
        s += _h(h, b, j, xi[r]) * x[r]
    return -s / h[b, j, j]


def _side(d, lo, hi):
    """Pattern of a value: +1 above ``hi``, -1 below ``lo``, else 0."""
    if d > hi:
        return 1
    if d < lo:
        return -1
    return 0


def start(qp, warm, has_warm, tol, split, rounds):
    """Write the starting x, y (B, m), pattern p (B, k) and working rows w (B, m) of ``rounds``.

    The bundles are those of :data:`BUNDLES`.  With ``has_warm``: x and y of ``warm``
    (B, n + m), projected as for the network, and the pattern of the warm d (the bounds it
    sits at).  Else x = 0 in its box, y = 0 and the pattern of d(x).  A row is worked on
    when its y is below -tol or when it is violated, or within tol of it, at the start
    (z = [x, d]; E has no d columns).
    """
    h, c, e, rhs, lo, hi = qp
    xi, ji = split
    x, y, p, w = rounds[0], rounds[1], rounds[2], rounds[3]
    bsz, nx, k, m = x.shape[0], xi.size, ji.size, y.shape[1]
    n = nx + k
    for b in range(bsz):
        for r in range(nx):
            v = warm[b, xi[r]] if has_warm else 0.0
            x[b, r] = min(max(v, lo[b, xi[r]]), hi[b, xi[r]])
        for i in range(m):
            y[b, i] = min(warm[b, n + i], 0.0) if has_warm else 0.0
            s = -rhs[b, i]
            for r in range(nx):
                s += e[b, i, xi[r]] * x[b, r]
            w[b, i] = y[b, i] < -tol or s > -tol
            if not w[b, i]:
                y[b, i] = 0.0
        for q in range(k):
            j = ji[q]
            if has_warm:
                d = warm[b, j]
                p[b, q] = 1 if d >= hi[b, j] else (-1 if d <= lo[b, j] else 0)
            else:
                p[b, q] = _side(_free_d(h, c, xi, b, j, x[b]), lo[b, j], hi[b, j])


def pattern_qp(qp, split, active, rounds, pattern):
    """Write the pattern QPs of the problems ``active`` (module docstring) and their starts.

    The bundles are those of :data:`BUNDLES` (``rounds``: x, y, p and w read, slot written).
    Row a of the outputs of ``pattern`` is problem ``active[a]``: H_r (hr, exactly
    symmetric), c_r (cr), E_x (ex), b (bx), the box of x (lox, hix) and the warm start
    [x, y] (wx).  Only the rows worked on (w) are written, in their order, the first mw of
    ``ex`` and ``bx`` (mw: the most any problem has), and a problem with fewer gets rows
    0 <= 1 after its own, which leave their neurons at y = 0.  ``slot[b, s]`` is the row of
    slot s (-1: such a row).  Returns mw; wx holds [x, y of the slots] in its first nx + mw
    columns.
    """
    h, c, e, rhs, lo, hi = qp
    xi, ji = split
    x, y, p, w, slot = rounds[0], rounds[1], rounds[2], rounds[3], rounds[4]
    hr, cr, ex, bx, lox, hix, wx = pattern
    nx, k, m = xi.size, ji.size, e.shape[1]
    mw = 0
    for a in range(active.size):
        b = active[a]
        count = 0
        for i in range(m):
            if w[b, i]:
                slot[b, count] = i
                count += 1
        mw = max(mw, count)
        for s in range(count, m):
            slot[b, s] = -1
    for a in range(active.size):
        b = active[a]
        for r in range(nx):
            xr = xi[r]
            s = c[b, xr]
            for q in range(k):
                j = ji[q]
                if p[b, q] > 0:
                    s += _h(h, b, xr, j) * hi[b, j]
                elif p[b, q] < 0:
                    s += _h(h, b, xr, j) * lo[b, j]
                else:
                    s -= _h(h, b, xr, j) * (c[b, j] / h[b, j, j])
            cr[a, r] = s
            for t in range(r, nx):
                v = _h(h, b, xr, xi[t])
                for q in range(k):
                    if p[b, q] == 0:
                        j = ji[q]
                        v -= _h(h, b, xr, j) * (_h(h, b, j, xi[t]) / h[b, j, j])
                hr[a, r, t] = v
                hr[a, t, r] = v
            lox[a, r], hix[a, r] = lo[b, xr], hi[b, xr]
            wx[a, r] = x[b, r]
        for s in range(mw):
            i = slot[b, s]
            bx[a, s] = rhs[b, i] if i >= 0 else 1.0
            wx[a, nx + s] = y[b, i] if i >= 0 else 0.0
            for r in range(nx):
                ex[a, s, r] = e[b, i, xi[r]] if i >= 0 else 0.0
    return mw


def settle(qp, split, active, net, limits, rounds, out):
    """Take the network's results on the problems ``active`` (rows a) and decide what next.

    The bundles are those of :data:`BUNDLES`; ``net``: (xa, ya, status, iterations, network
    time), the network's outputs on the pattern QPs (ya on the slots of ``pattern_qp``).
    Writes, for problem b = active[a]:
    x, y (0 on the rows not worked on), the full z = [x, d(x)] (d clipped to its box), the
    full problem's residual of eq. (50) (``res``), its iterations and network time so far,
    the pattern of d(x) (p), the rows z violates added to the working rows (w), and
    ``code[a]``: 0 done (solved, or infeasible as the network found), 1 another round (a new
    pattern or new rows, or the window ran out with iterations left), 2 the network on the
    full problem.  Returns the iteration budget of the next round (-1: no problem goes on).
    """
    h, c, e, rhs, lo, hi = qp
    xi, ji = split
    xa, ya, net_status, net_its, net_time = net
    max_iter, window_cap = limits[1], limits[3]
    x, y, p, w, slot, changes, kept, code = rounds
    z, its, res, ntime = out[0], out[3], out[4], out[5]
    nx, k, m, n = xi.size, ji.size, e.shape[1], z.shape[1]
    most, all_kept, any_on = 0, True, False
    for a in range(active.size):
        b = active[a]
        for r in range(nx):
            x[b, r] = xa[a, r]
            z[b, xi[r]] = xa[a, r]
        for i in range(m):
            y[b, i] = 0.0
        for s in range(ya.shape[1]):
            if slot[b, s] >= 0:
                y[b, slot[b, s]] = ya[a, s]
        moved = False
        for q in range(k):
            j = ji[q]
            d = _free_d(h, c, xi, b, j, xa[a])
            side = _side(d, lo[b, j], hi[b, j])
            moved = moved or side != p[b, q]
            p[b, q] = side
            z[b, j] = min(max(d, lo[b, j]), hi[b, j])
        worst = 0.0
        for i in range(n):          # H z + c - E'y, projected: clip(-F, lo - z, hi - z)
            f = c[b, i]
            for t in range(n):
                f += _h(h, b, i, t) * z[b, t]
            for r in range(m):
                f -= e[b, r, i] * y[b, r]
            worst = max(worst, abs(min(max(-f, lo[b, i] - z[b, i]), hi[b, i] - z[b, i])))
        for r in range(m):          # E z - b: min(-F, -y)
            f = -rhs[b, r]
            for t in range(n):
                f += e[b, r, t] * z[b, t]
            worst = max(worst, abs(min(-f, -y[b, r])))
            if f > 0.0 and not w[b, r]:
                w[b, r] = True
                moved = True
        res[b] = worst
        its[b] += net_its[a]
        ntime[b] += net_time[a]
        code[a] = _decide(b, worst, net_status[a], moved, limits, rounds, out)
        if code[a] == 1:
            any_on = True
            most = max(most, its[b])
            all_kept = all_kept and kept[b]
    if not any_on:
        return -1
    left = max(max_iter - most, 0)
    return left if all_kept else min(left, window_cap)


def _decide(b, worst, net, moved, limits, rounds, out):
    """Return what next for problem b (``settle``'s ``code``); write its status when done."""
    tol, max_iter, most_rounds = limits[0], limits[1], limits[2]
    changes, kept = rounds[5], rounds[6]
    conv, its, status = out[2], out[3], out[6]
    if worst <= tol:
        status[b], conv[b] = SOLVED, True
        return 0
    if net == INFEASIBLE:
        status[b] = INFEASIBLE
        return 0
    if moved:
        changes[b] += 1
    elif net == MAX_ITER:
        kept[b] = True
    on = (net == SOLVED and moved) or (net == MAX_ITER and its[b] < max_iter)
    return 1 if on and changes[b] <= most_rounds else 2


@functools.lru_cache(maxsize=64)
def _inner(options, max_iter):
    """``options`` for one network solve: no elimination, at most ``max_iter`` iterations."""
    return dataclasses.replace(options, eliminate='off', max_iter=max_iter)


class _Rounds:
    """The state of one elimination: the split, the points so far and the outputs."""

    def __init__(self, data, keep, ops, tol):
        self.data, self.ops = data, ops
        bsz, n, m = data.batch_size, data.n, data.m
        self.ji, self.xi = np.flatnonzero(keep), np.flatnonzero(~keep)
        nx, k = self.xi.size, self.ji.size
        self.x, self.y = np.empty((bsz, nx)), np.empty((bsz, m))
        self.p = np.empty((bsz, k), np.int8)
        self.w = np.empty((bsz, m), bool)
        self.changes = np.zeros(bsz, np.int64)   # pattern or row changes so far
        self.kept = np.zeros(bsz, bool)          # a window ran out on a pattern that stayed
        self.code = np.empty(bsz, np.int8)       # what next, per active problem
        self.slot = np.empty((bsz, m), np.int64)  # rows of the pattern QP's slots
        # the bundles of BUNDLES: the data as passed, the split, the rounds' state
        self.qp = (data.H, data.c, data.E, data.b, data.z_min, data.z_max)
        self.split = (self.xi, self.ji)
        self.rounds = (self.x, self.y, self.p, self.w, self.slot, self.changes, self.kept,
                       self.code)
        has_warm = data.warm_start is not None
        warm = data.warm_start if has_warm else np.empty((bsz, n + m))
        ops.start(self.qp, warm, has_warm, tol, self.split, self.rounds)
        # y is the state and the output (each round's network writes it, the next reads it)
        self.out = (np.zeros((bsz, n)), self.y, np.zeros(bsz, bool),
                    np.zeros(bsz, np.int64), np.full(bsz, np.inf), np.zeros(bsz),
                    np.zeros(bsz, np.int8))
        # the pattern QPs' arrays (rows 0 .. active.size - 1 used)
        self.qp_arrays = (np.empty((bsz, nx, nx)), np.empty((bsz, nx)), np.empty((bsz, m, nx)),
                          np.empty((bsz, m)), np.empty((bsz, nx)), np.empty((bsz, nx)),
                          np.empty((bsz, nx + m)))

    def pattern_qp(self, active):
        """Return the pattern QPs of the problems ``active``, warm-started at their points."""
        pattern = tuple(a[:active.size] for a in self.qp_arrays)
        mw = self.ops.pattern_qp(self.qp, self.split, active, self.rounds, pattern)
        hr, cr, ex, bx, lox, hix, wx = pattern
        return ValidatedQP(hr, cr, ex[:, :mw], bx[:, :mw], lox, hix,
                           wx[:, :self.xi.size + mw], True)

    def settle(self, active, r, options):
        """Take the network's results ``r`` on ``active``; return the next round's budget.

        ``self.code[:active.size]`` tells what next (``settle`` of :data:`FUNCTIONS`).
        """
        net = (r[0], r[1], r[6], r[3], r[5])
        limits = (float(options.tol), int(options.max_iter), ELIMINATE_ROUNDS, ELIMINATE_WINDOW)
        return self.ops.settle(self.qp, self.split, active, net, limits, self.rounds, self.out)

    def full(self, idx, options, network):
        """Run the network on the full problems ``idx`` from their points, iterations left."""
        z, y, conv, its, res, ntime, status = self.out
        d = self.data
        budget = max(options.max_iter - int(its[idx].max()), 0)
        warm = np.concatenate([z[idx], y[idx]], axis=1)
        r = network(ValidatedQP(d.H[idx], d.c[idx], d.E[idx], d.b[idx], d.z_min[idx],
                                d.z_max[idx], warm, True), _inner(options, budget))
        z[idx], y[idx], conv[idx] = r[0], r[1], r[2]
        its[idx] += r[3]
        res[idx], status[idx] = r[4], r[6]
        ntime[idx] += r[5]


def solve(data: ValidatedQP, options, network, ops, keep=None):
    """Solve ``data`` by eliminating its separable variables around ``network`` (module doc).

    ``network(data, options)`` returns ``(z, y, converged, iterations, residual,
    network_time, status)`` as ``pdnn._run`` does, and so does this function.  ``ops`` has
    the functions of :data:`FUNCTIONS` (this module, or their compiled copies).  Without
    separable variables, or when all are, it is the network on the whole problem.  ``keep``:
    the mask of ``separable_mask``, when the caller has it.  H may be passed unsymmetrised
    (the functions read 0.5 (H + H'), the kernel's network symmetrises it), the warm start
    must be None or (B, n + m).
    """
    if keep is None:
        keep = np.zeros(data.n, bool)
        ops.separable_mask(data.H, data.E, keep)
    count = int(keep.sum())
    if count == 0 or count == data.n:
        return network(data, options)
    st = _Rounds(data, keep, ops, options.tol)
    active = np.arange(data.batch_size)
    budget = min(options.max_iter, ELIMINATE_WINDOW)
    while True:
        r = network(st.pattern_qp(active), _inner(options, budget))
        budget = st.settle(active, r, options)
        code = st.code[:active.size]
        if (code == 2).any():
            st.full(active[code == 2], options, network)
        if budget < 0:
            return st.out
        active = active[code == 1]
