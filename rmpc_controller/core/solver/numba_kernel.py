"""Compiled (numba) backend of the LVI-PDNN solver of :mod:`rmpc_controller.core.solver.pdnn`.

The same algorithm as the numpy reference in :mod:`~rmpc_controller.core.solver.pdnn` (Ruiz
scaling, Lanczos estimate of the fixed step, forward-Euler steps of eq. (51), safeguarded
Anderson extrapolation, optional active-set polishing), written as one loop per problem and
compiled with numba.  :func:`solve_one` runs the phases of
:data:`~rmpc_controller.core.solver.tuning.PHASES` (functions of the same names as
``pdnn``'s, without the underscore) on a state held in ``sc[S_*]`` (scalars) and
``vs[V_*]`` (vectors), named as ``pdnn._State``'s attributes; the options come as
``PdnnOptions.vector()`` (``ko[O_TOL]`` is the option ``tol``) and the constants of
:mod:`.tuning` as :data:`CONSTANTS` (``kc[K_GAMMA]`` is ``tuning.GAMMA``).  Arguments that
travel together are tuples, so that no function takes more than a dozen: a QP as
``(H, c, E, b, z_min, z_max)`` (``raw``), its scaled data as the problem tuple of
:func:`scale` (``sp``), the polish's tolerances as one tuple; the options, the warm-start
flag and the constants reach :func:`solve_one` as one vector (:func:`parameters`).  Every
problem of a batch runs the
identical per-problem code, so a batched solve equals the single solves bitwise; a problem
stops as soon as it meets the stopping test (no compaction is needed).  Batches of
``PARALLEL_FROM`` problems or more are spread over the cores (numba ``prange``).

Agreement with the numpy backend: the operations are the same but the summation order
differs (plain loops instead of BLAS) and the small linear systems use an own LU (and,
for the polish, an own Cholesky in a minimum-degree order) and the Lanczos eigenvalue a
Sturm bisection instead of LAPACK.  Without Anderson
acceleration (``accel='none'``) the iterates agree to ~1e-12.  With it, the safeguard's
accept / restart decisions can flip on rounding-level differences, so the two backends
take slightly different paths (iteration counts differ by a few percent) and end at
different points that both meet the stopping test: on the test QPs they agree to
``<= 100 * tol`` (in z, at tol = 1e-9 about 1e-8 worst case, 1e-9 typical).

This module imports numba (which also imports scipy) at import time; :mod:`.pdnn`
imports it lazily, on the first solve, so that ``import rmpc_controller.core`` stays
numpy-only.  Compiled code is cached on disk (``cache=True``, numba's cache directory
rules).  The drivers are compiled for one signature (:func:`signature`); the first solve on
a fresh install compiles them, about 3 min for the serial and 1 min more for the threaded
driver on a 2-core VM, unless ``rmpc_compile`` (:func:`compile_drivers`) did it at install.
"""

import math
import time
import types

import numba
from numba import njit, prange
import numpy as np

from . import dual_active_set as finisher_source
from . import elimination, tuning
from .dual_active_set import DAS_FAILED, DAS_INFEASIBLE, DAS_SOLVED
from .tuning import (  # noqa: F401
    K_AA_REGULARIZATION,
    K_AA_SAFEGUARD,
    K_AA_STEP_LIMIT,
    K_BETA_FACTOR,
    K_BETA_HIGH,
    K_BETA_LOW,
    K_BETA_MAX,
    K_BETA_MIN,
    K_DETECT_EVERY,
    K_DETECT_TOL,
    K_DETECT_TOL_H,
    K_DUAL_SCALE,
    K_FINISH_EXACT,
    K_FINISH_REG,
    K_FINISH_STEPS,
    K_FINISH_WINDOW,
    K_GAMMA,
    K_LANCZOS_MARGIN,
    K_LANCZOS_STEPS,
    K_POLISH_EVERY,
    K_POLISH_INDEPENDENT,
    K_POLISH_NEWTON,
    K_POLISH_PIVOT,
    K_POLISH_REG,
    K_RUIZ_ITERATIONS,
    K_SCALE_MAX,
    K_SCALE_MIN,
    K_SWITCH_PROGRESS,
    K_SWITCH_WINDOW,
    N_OPTIONS,
    O_ANDERSON,
    O_MAX_ITER,
    O_MEMORY,
    O_POLISH,
    O_RUIZ,
    O_STEP,
    O_THETA,
    O_TOL,
    STEP_ADAPTIVE,
    STEP_SWITCH,
)

__all__ = ['run', 'run_trusted', 'trusted_runner', 'compile_drivers', 'cache_dir', 'VERSION',
           'PARALLEL_FROM', 'ELIMINATE']

#: numba version that compiled the kernel.
VERSION = numba.__version__
#: Batch size from which the threaded driver is used.
PARALLEL_FROM = 64

# The tuning constants of :mod:`.tuning` reach the compiled code as an argument
# (this vector), never as globals: numba freezes globals into its on-disk cache, which is
# keyed on this file's content only, so a changed constant would otherwise keep running with
# its old value.  The positions K_<NAME> (constant <NAME>) and O_<NAME> (option <name>) are
# defined in tuning and frozen into the compiled code, so the layouts are written out here
# too: a change of either in tuning fails at import until this file (and with it the cache
# key) changes with it.
#: The constants of the vector, in its order (tuning.KERNEL_NAMES as this file was written).
CONSTANT_LAYOUT = ('GAMMA', 'DUAL_SCALE', 'RUIZ_ITERATIONS', 'SCALE_MIN', 'SCALE_MAX',
                   'LANCZOS_STEPS', 'LANCZOS_MARGIN', 'BETA_LOW', 'BETA_HIGH', 'BETA_FACTOR',
                   'BETA_MIN', 'BETA_MAX', 'AA_SAFEGUARD', 'AA_REGULARIZATION',
                   'POLISH_EVERY', 'POLISH_NEWTON', 'POLISH_PIVOT', 'SWITCH_WINDOW',
                   'SWITCH_PROGRESS', 'DETECT_EVERY', 'DETECT_TOL', 'DETECT_TOL_H',
                   'AA_STEP_LIMIT', 'POLISH_INDEPENDENT', 'FINISH_STEPS', 'FINISH_REG',
                   'FINISH_EXACT', 'POLISH_REG', 'FINISH_WINDOW')
#: The options of the option vector, in its order (tuning.OPTION_NAMES as written for).
OPTION_LAYOUT = ('theta', 'step', 'tol', 'max_iter', 'ruiz', 'anderson', 'memory', 'polish')


def _check_layout():
    """Raise RuntimeError unless tuning's vectors are laid out as this file was written for."""
    ok = tuning.KERNEL_NAMES == CONSTANT_LAYOUT and tuning.OPTION_NAMES == OPTION_LAYOUT
    ok = ok and all(getattr(tuning, 'K_' + name) == i for i, name in enumerate(CONSTANT_LAYOUT))
    ok = ok and all(getattr(tuning, 'O_' + name.upper()) == i
                    for i, name in enumerate(OPTION_LAYOUT)) and N_OPTIONS == len(OPTION_LAYOUT)
    if not ok:
        raise RuntimeError('tuning.KERNEL_NAMES / OPTION_NAMES or their positions changed: '
                           'update CONSTANT_LAYOUT / OPTION_LAYOUT in numba_kernel.py too')


_check_layout()


def constants() -> np.ndarray:
    """Return the vector of :mod:`.tuning` in the kernel order (read now)."""
    return np.array(tuning.vector(), dtype=np.float64)


def _compiled(module, names):
    """Compile the functions ``names`` of ``module`` (numpy-only code) with the kernel's options.

    Each copy gets a globals dict in which the module's functions are the compiled copies, so
    their calls to each other stay in compiled code; the source stays in one place.
    """
    space = dict(vars(module))
    for name in names:
        f = getattr(module, name)
        space[name] = njit(**opts)(types.FunctionType(f.__code__, space, name, f.__defaults__))
    return space


#: The constants as read at import (``run_trusted`` passes them; tests may replace it).
CONSTANTS = constants()
inf = np.inf

opts = dict(cache=True, nogil=True, error_model='numpy', fastmath=False)
#: The dual active-set finisher, compiled from :mod:`.dual_active_set`.
_DAS = _compiled(finisher_source, finisher_source.FUNCTIONS)
dual_active_set = _DAS['dual_active_set']
#: The minimum-norm direction of unbounded descent (the same routine on the null space of H).
recession = _DAS['recession']
#: SHA-256 of dual_active_set.py.  Its compiled code is linked into this file's cached
#: functions, and numba keys that cache on this file alone: a change of the finisher must
#: change this line too, or the kernel would keep the old finisher (test_dual_active_set
#: checks that it matches).
DUAL_ACTIVE_SET_SHA256 = 'c109b5f067e546002feb044354e70b5bc6e3a2d1b601a370748f2b54f67bab5c'


def _eliminate_signature(name):
    """Return the numba signature of :data:`elimination.SIGNATURES` ``[name]``.

    A bundle of :data:`elimination.BUNDLES` is a tuple of its members' types.
    """
    t = numba.types
    kinds = {'f': t.float64, 'i': t.int64, 's': t.int8, 'b': t.boolean}

    def one(code):
        if code is None:
            return t.void
        if code in elimination.BUNDLES:
            return t.Tuple([one(member) for member in elimination.BUNDLES[code]])
        kind, nd = kinds[code[0].lower()], int(code[1])
        return kind if nd == 0 else t.Array(kind, nd, 'A', readonly=code[0].islower())
    ret, *args = elimination.SIGNATURES[name]
    return one(ret)(*[one(a) for a in args])


def _compiled_eliminate():
    """Compile the loop functions of :mod:`.elimination` for their signatures (now).

    The helpers first (compiled when a caller is), then :data:`elimination.FUNCTIONS`
    with :data:`elimination.SIGNATURES` (any layout, so that no call compiles again).
    They are cached on disk like the kernel; numba keys that cache on elimination.py,
    and nothing in this file calls them from compiled code.
    """
    space = dict(vars(elimination))

    def copy(name):
        f = getattr(elimination, name)
        return types.FunctionType(f.__code__, space, name, f.__defaults__)
    for name in elimination.HELPERS:
        space[name] = njit(**opts)(copy(name))
    for name in elimination.FUNCTIONS:
        space[name] = njit(_eliminate_signature(name), **opts)(copy(name))
        space[name].disable_compile()
    return types.SimpleNamespace(**{name: space[name] for name in elimination.FUNCTIONS})


class _Eliminate(types.SimpleNamespace):
    """:func:`_compiled_eliminate`'s functions, compiled (or loaded from the cache) on first use.

    Not at import: the controller's configuration (polishing on) never eliminates, so
    ``rmpc_node`` and ``rmpc_compile --serial-only`` need not wait for them.  The first
    attribute read compiles them all and keeps them as attributes (later reads find them).
    """

    def __getattr__(self, name):
        if name.startswith('__') or name not in elimination.FUNCTIONS:
            raise AttributeError(name)
        vars(self).update(vars(_compiled_eliminate()))
        return vars(self)[name]


#: The elimination's loop functions, compiled on first use
#: (``elimination.solve(..., ops=ELIMINATE)``).
ELIMINATE = _Eliminate()


@njit(**opts)
def limit(x, kc):
    smin, smax = kc[K_SCALE_MIN], kc[K_SCALE_MAX]
    if x < smin:
        x = 1.0
    return min(max(x, smin), smax)


@njit(**opts)
def mz(gt, es, n, m, zeta, eta, out):
    """Set out = M zeta + eta (scaled).

    A zero entry of zeta skips its row of gt or es (the duals of inactive rows, variables
    at 0): adding 0 * a changes nothing but the sign of a zero sum.
    """
    k = n + m
    for j in range(k):
        out[j] = 0.0
    for i in range(n):
        zi = zeta[i]
        if zi != 0.0:
            for j in range(k):
                out[j] += zi * gt[i, j]
    for i in range(m):
        yi = zeta[n + i]
        if yi != 0.0:
            for j in range(n):
                out[j] -= yi * es[i, j]
    for j in range(k):
        out[j] += eta[j]


@njit(**opts)
def mtz(gt, es, n, m, e, out):
    """Set out = M^T e (scaled)."""
    k = n + m
    for j in range(k):
        out[j] = 0.0
    for i in range(n):
        ei = e[i]
        if ei != 0.0:
            for j in range(k):
                out[j] += ei * gt[i, j]
    for i in range(m):
        yi = e[n + i]
        if yi != 0.0:
            for j in range(n):
                out[j] += yi * es[i, j]
    for j in range(n, k):
        out[j] = -out[j]


@njit(**opts)
def residual(zeta, u, xs, fs, lo_u, hi_u, k):
    r = 0.0
    for j in range(k):
        zu = xs[j] * zeta[j]
        fu = u[j] / fs[j]
        v = min(max(-fu, lo_u[j] - zu), hi_u[j] - zu)
        a = abs(v)
        if a > r or a != a:
            r = a
    return r


@njit(**opts)
def residual_vector(zeta, u, xs, fs, lo_u, hi_u, k, out):
    """Set out = P_Omega(zeta - F) - zeta, unscaled (as pdnn._Problem.residual_vector)."""
    for j in range(k):
        zu = xs[j] * zeta[j]
        out[j] = min(max(-(u[j] / fs[j]), lo_u[j] - zu), hi_u[j] - zu)


@njit(**opts)
def null_basis(h, n, tol):
    """Eigenvectors of H (columns) with eigenvalue <= tol * the largest, and their count."""
    lam, vec = np.linalg.eigh(h)
    out = np.zeros((n, n))
    p = 0
    for j in range(n):
        if lam[j] <= tol * max(lam[n - 1], 0.0):
            for i in range(n):
                out[i, p] = vec[i, j]
            p += 1
    return out, p


@njit(**opts)
def certificate(h, c, e, b, zmin, zmax, n, m, du, kc, nb, npn):
    """0, or 2 (infeasible) / 3 (unbounded) if ``du`` is a certificate (pdnn._certificates)."""
    tol = kc[K_DETECT_TOL]
    if m:
        nl = 0.0
        emax = 0.0
        bmax = 0.0
        for i in range(m):
            nl = max(nl, max(-du[n + i], 0.0))
            bmax = max(bmax, abs(b[i]))
            for j in range(n):
                emax = max(emax, abs(e[i, j]))
        if nl > 0.0:
            tg = tol * nl * emax
            ok = True
            val = 0.0
            for j in range(n):
                g = 0.0
                for i in range(m):
                    g += max(-du[n + i], 0.0) * e[i, j]
                big = abs(g) > tg
                fin = math.isfinite(zmin[j]) if g > 0 else math.isfinite(zmax[j])
                if big and not fin:
                    ok = False
                    break
                if big or fin:
                    if g > 0:
                        val += g * (zmin[j] if math.isfinite(zmin[j]) else 0.0)
                    else:
                        val += g * (zmax[j] if math.isfinite(zmax[j]) else 0.0)
            if ok:
                for i in range(m):
                    val -= max(-du[n + i], 0.0) * b[i]
                if val > tol * nl * max(1.0, bmax):
                    return 2
    if npn == 0:          # H has no null space: the QP is bounded below
        return 0
    # the direction projected onto the null space of H (as pdnn._certificates)
    coef = np.zeros(npn)
    for q in range(npn):
        for j in range(n):
            coef[q] += nb[j, q] * du[j]
    dz = np.zeros(n)
    for j in range(n):
        for q in range(npn):
            dz[j] += nb[j, q] * coef[q]
    for j in range(n):
        du[j] = dz[j]
    nz = 0.0
    cmax = 0.0
    for j in range(n):
        nz = max(nz, abs(du[j]))
        cmax = max(cmax, abs(c[j]))
    if not nz > 0.0:
        return 0
    tz = tol * nz
    cd = 0.0
    for i in range(n):
        cd += c[i] * du[i]
        if (math.isfinite(zmin[i]) and du[i] < -tz) or (math.isfinite(zmax[i]) and du[i] > tz):
            return 0
    if not cd < -tz * cmax:
        return 0
    emax = 0.0
    for i in range(m):
        for j in range(n):
            emax = max(emax, abs(e[i, j]))
    for i in range(m):
        ed = 0.0
        for j in range(n):
            ed += e[i, j] * du[j]
        if ed > tz * emax:
            return 0
    return 3


@njit(**opts)
def ritz_max(diag, off, steps):
    """Largest eigenvalue of the symmetric tridiagonal matrix (bisection, Sturm)."""
    lo = inf
    hi = -inf
    for i in range(steps):
        rad = 0.0
        if i > 0:
            rad += abs(off[i - 1])
        if i + 1 < steps:
            rad += abs(off[i])
        lo = min(lo, diag[i] - rad)
        hi = max(hi, diag[i] + rad)
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid <= lo or mid >= hi:
            break
        # number of eigenvalues > mid
        cnt = 0
        q = 1.0
        for i in range(steps):
            b2 = off[i - 1] * off[i - 1] if i > 0 else 0.0
            q = diag[i] - mid - (b2 / q if i > 0 else 0.0)
            if q == 0.0:
                q = -1e-300
            if q < 0.0:
                cnt += 1
        if cnt == steps:      # every eigenvalue < mid
            hi = mid
        else:
            lo = mid
    return hi


@njit(**opts)
def lu_solve(a, rhs, sz, piv_tol):
    """Solve a x = rhs in place (:func:`lu_factor`, then :func:`lu_apply`); ok flag.

    False when a pivot is not above ``piv_tol * max|a|``; rhs is then left as it was.
    """
    piv = np.empty(sz, np.int64)
    if not lu_factor(a, sz, piv_tol, piv):
        return False
    lu_apply(a, sz, piv, rhs, False)
    return True


@njit(**opts)
def cholesky_solve(a, rhs, sz, piv_tol, amax, first):
    """Solve a x = rhs in place for a symmetric positive definite a (its upper triangle).

    a = U^T U by rows of U over each row's envelope: ``first[i]`` is the first column
    q > i where row i of a is nonzero (sz if none), every entry between the diagonal and
    it being 0; a row updated by an earlier one gets its envelope from the diagonal on
    (``first`` is updated in place).  The loops stay contiguous, and a sparse a whose
    sparse variables come first (the paper's robust mode's arrowhead in the minimum-degree
    order of :func:`polish_free`) costs its envelope instead of sz^3 / 3: half the time on
    subsystem 2.  A profile (envelope) Cholesky, as in George & Liu, "Computer Solution of
    Large Sparse Positive Definite Systems" (1981), ch. 4.  Indexed in two dimensions (a
    row view costs a reference count per row).  False, with nothing solved, when a pivot is
    not above ``piv_tol * max|a|`` (not positive definite enough: the caller takes the
    LU).  ``amax``: max |a| (its upper triangle), known to the caller that assembled a.
    """
    for j in range(sz):
        d = a[j, j]
        if not (d > piv_tol * amax):
            return False
        d = math.sqrt(d)
        a[j, j] = d
        inv = 1.0 / d
        f0 = first[j]
        for q in range(f0, sz):
            a[j, q] *= inv
        for i in range(f0, sz):
            f = a[j, i]
            if f != 0.0:
                for q in range(i, sz):
                    a[i, q] -= f * a[j, q]
                if first[i] > i + 1:
                    first[i] = i + 1
    for j in range(sz):          # U^T w = rhs, by rows of U
        rhs[j] /= a[j, j]
        wj = rhs[j]
        if wj != 0.0:
            for i in range(first[j], sz):
                rhs[i] -= a[j, i] * wj
    for i in range(sz - 1, -1, -1):   # U x = w
        s = rhs[i]
        for q in range(first[i], sz):
            s -= a[i, q] * rhs[q]
        rhs[i] = s / a[i, i]
    return True


@njit(**opts)
def upper_envelope(a, sz):
    """Return ``first`` of a's upper triangle for :func:`cholesky_solve`."""
    first = np.empty(sz, np.int64)
    for i in range(sz):
        first[i] = sz
        for q in range(i + 1, sz):
            if a[i, q] != 0.0:
                first[i] = q
                break
    return first


@njit(**opts)
def release_bounds(es, eta, lo, hi, act, n, m, tol):
    """Free the fixed variables of a predicted active row they violate (pdnn._release_bounds)."""
    for i in range(m):
        if act[n + i] == 0:
            continue
        nfree = 0.0
        nrow = 0.0
        viol = eta[n + i]
        for j in range(n):
            nrow += es[i, j] * es[i, j]
            if act[j] == 0:
                nfree += es[i, j] * es[i, j]
            elif act[j] < 0:
                viol += es[i, j] * lo[j]
            else:
                viol += es[i, j] * hi[j]
        if math.sqrt(nfree) > tol * math.sqrt(nrow):
            continue
        if viol > tol * max(1.0, abs(eta[n + i])):
            for j in range(n):
                if es[i, j] != 0.0:
                    act[j] = 0


@njit(**opts)
def _after(a, b):
    """Tell whether a sorts after b in numpy's order of floats (NaN last)."""
    return a > b or (a != a and b == b)


@njit(**opts)
def independent_rows(es, act, zeta, u, n, m, tol):
    """Keep an independent subset of the predicted active rows (pdnn._independent_rows)."""
    # the active rows in the stable order of w = y - (E z - b): an insertion sort of the
    # few active rows, the order np.argsort(w, kind='stable') gives them (NaN last), without
    # sorting all m rows (1.2 µs for the 92 rows of subsystem 2 here, against 0.08 µs)
    na = 0
    for i in range(m):
        na += act[n + i] != 0
    if na == 0:
        return
    order = np.empty(na, np.int64)
    na = 0
    for i in range(m):
        if act[n + i] == 0:
            continue
        wi = zeta[n + i] - u[n + i]
        j = na
        while j > 0 and _after(zeta[n + order[j - 1]] - u[n + order[j - 1]], wi):
            order[j] = order[j - 1]
            j -= 1
        order[j] = i
        na += 1
    blk = np.empty((min(n, m) + 1, n))      # the basis and, in its last row, v
    basis = blk
    nb = 0
    v = blk[min(n, m)]
    for i in order:
        nv = 0.0
        for j in range(n):
            v[j] = es[i, j] if act[j] == 0 else 0.0
            nv += v[j] * v[j]
        nv = math.sqrt(nv)
        for q in range(nb):
            d = 0.0
            for j in range(n):
                d += basis[q, j] * v[j]
            for j in range(n):
                v[j] -= d * basis[q, j]
        nr = 0.0
        for j in range(n):
            nr += v[j] * v[j]
        nr = math.sqrt(nr)
        if nr > tol * nv and nr > 0.0 and nb < n:
            for j in range(n):
                basis[nb, j] = v[j] / nr
            nb += 1
        else:
            act[n + i] = 0


@njit(**opts)
def predict_active(es, eta, lo, hi, zeta, u, n, m, act, indep):
    """Set act to the active set predicted by P(zeta - u) (pdnn._polish_one's prediction).

    act (k,) int8: 0 free / inactive, -1 at the lower bound, +1 at the upper bound (z),
    1 active row (y); then the bounds a predicted row contradicts are released and a
    linearly independent subset of the rows is kept.
    """
    for i in range(n):
        w = zeta[i] - u[i]
        act[i] = -1 if w < lo[i] else (1 if w > hi[i] else 0)
    for i in range(m):
        act[n + i] = 1 if zeta[n + i] - u[n + i] < 0.0 else 0
    release_bounds(es, eta, lo, hi, act, n, m, indep)
    independent_rows(es, act, zeta, u, n, m, indep)


@njit(**opts)
def free_row(a, i, eta_i, act, n, out, kkt, r):
    """Write row i of a on the free variables into kkt[r, :nf]; return its rhs.

    The row  sum_{j free} a_ij z_j = -eta_i - sum_fixed a_ij z_j  (out holds the fixed z):
    with a = H a stationarity row of the polish's KKT system (eta_i = c_i), with a = E an
    active row of it or of a vertex's system B z_f = b_a - E_ax z_x (eta_y = -b).
    """
    s = -eta_i
    col = 0
    for j in range(n):
        if act[j] == 0:
            kkt[r, col] = a[i, j]
            col += 1
        else:
            s -= a[i, j] * out[j]
    return s


@njit(**opts)
def assemble_kkt(hs, es, eta, act, n, m, out, kkt, rhs, sz):
    """Reduced KKT system on the set act: free z, then active y (out holds the fixed z)."""
    rows = np.empty(m, np.int64)       # the active rows, listed once (not m tests per z)
    na = 0
    for ll in range(m):
        if act[n + ll] != 0:
            rows[na] = ll
            na += 1
    r = 0
    for i in range(n):
        if act[i] != 0:
            continue
        # row: sum_{j free} H_ij z_j - sum_{l active} E_li y_l = -c_i - sum_fixed H_ij z_j
        rhs[r] = free_row(hs, i, eta[i], act, n, out, kkt, r)
        for q in range(na):
            kkt[r, sz - na + q] = -es[rows[q], i]
        r += 1
    for q in range(na):
        rhs[r] = free_row(es, rows[q], eta[n + rows[q]], act, n, out, kkt, r)
        for c2 in range(sz - na, sz):
            kkt[r, c2] = 0.0
        r += 1


@njit(**opts)
def polish_free(hs, eta, act, n, out, kkt, rhs, nf, piv_tol):
    """Solve the polish without active rows, H_ff z_f = -c_f - H_fx z_x, by Cholesky; ok.

    The free variables are taken in the order of their number of nonzeros in H_ff (the
    fewest first, ties by index): a static minimum-degree order, so that the Cholesky
    factor of a sparse H keeps its zeros (the paper's robust mode: each of the 30
    disturbance variables of subsystem 2 couples only to some of the 8 inputs, an
    arrowhead whose factor has no fill), and the factorisation runs over each row's
    envelope, found as H_ff is gathered.  A symmetric permutation leaves the Cholesky
    factorisation stable.  False when H_ff is not positive definite enough (the caller
    then solves by LU, as with active rows).
    """
    order = np.empty(n + nf, np.int64)
    free, deg, fixed = order[:nf], order[nf:2 * nf], order[2 * nf:]   # fixed: n - nf
    nx = 0
    r = 0
    for i in range(n):           # the free variables in index order first
        if act[i] != 0:
            fixed[nx] = i
            nx += 1
        else:
            free[r] = i
            r += 1
    for r in range(nf):
        i = free[r]
        d = 0
        for j in range(n):       # contiguous and without branches
            d += (act[j] == 0) & (hs[i, j] != 0.0)
        deg[r] = d
    for r in range(1, nf):       # stable insertion sort by degree
        i, d = free[r], deg[r]
        q = r
        while q > 0 and deg[q - 1] > d:
            free[q] = free[q - 1]
            deg[q] = deg[q - 1]
            q -= 1
        free[q] = i
        deg[q] = d
    first = deg                  # reused: the envelope of each row
    amax = 0.0
    for r in range(nf):
        i = free[r]
        s = -eta[i]
        for q in range(nx):
            s -= hs[i, fixed[q]] * out[fixed[q]]
        rhs[r] = s
        first[r] = nf
        for q in range(r, nf):
            v = hs[i, free[q]]
            kkt[r, q] = v
            amax = max(amax, abs(v))
            if v != 0.0 and q > r and first[r] == nf:
                first[r] = q
    if not cholesky_solve(kkt, rhs, nf, piv_tol, amax, first):
        return False
    for r in range(nf):
        out[free[r]] = rhs[r]
    return True


@njit(**opts)
def lu_factor(a, sz, piv_tol, piv):
    """P a = L U in place (partial pivoting, whole rows swapped, L unit below the diagonal).

    The row swapped into position ``col`` is ``piv[col]``; False when a pivot is not above
    ``piv_tol * max|a|`` (singular).
    """
    amax = 0.0
    for i in range(sz):
        for j in range(sz):
            amax = max(amax, abs(a[i, j]))
    for col in range(sz):
        p = col
        best = abs(a[col, col])
        for i in range(col + 1, sz):
            if abs(a[i, col]) > best:
                best = abs(a[i, col])
                p = i
        if not (best > piv_tol * amax):
            return False
        piv[col] = p
        if p != col:
            for j in range(sz):
                t = a[col, j]
                a[col, j] = a[p, j]
                a[p, j] = t
        inv = 1.0 / a[col, col]
        for i in range(col + 1, sz):
            f = a[i, col] * inv
            a[i, col] = f
            if f != 0.0:
                for j in range(col + 1, sz):
                    a[i, j] -= f * a[col, j]
    return True


@njit(**opts)
def lu_apply(a, sz, piv, x, transposed):
    """Solve with the factors of :func:`lu_factor`: a x = rhs, or a^T x = rhs; x in place."""
    if not transposed:
        for col in range(sz):            # P rhs (the swaps moved L's rows too)
            p = piv[col]
            if p != col:
                t = x[col]
                x[col] = x[p]
                x[p] = t
        for col in range(sz):            # L w = P rhs (a zero multiplier skipped)
            for i in range(col + 1, sz):
                f = a[i, col]
                if f != 0.0:
                    x[i] -= f * x[col]
        for i in range(sz - 1, -1, -1):
            s = x[i]
            for j in range(i + 1, sz):
                s -= a[i, j] * x[j]
            x[i] = s / a[i, i]
        return
    for i in range(sz):                  # U^T w = rhs
        s = x[i]
        for j in range(i):
            s -= a[j, i] * x[j]
        x[i] = s / a[i, i]
    for i in range(sz - 1, -1, -1):      # L^T v = w
        s = x[i]
        for j in range(i + 1, sz):
            s -= a[j, i] * x[j]
        x[i] = s
    for col in range(sz - 1, -1, -1):    # x = P^T v
        p = piv[col]
        if p != col:
            t = x[col]
            x[col] = x[p]
            x[p] = t


@njit(**opts)
def polish_vertex(hs, es, eta, act, n, m, out, kkt, rhs, nf, piv_tol):
    """Solve the polish of a vertex, as many independent active rows as free variables; ok.

    The active rows fix z_f alone: B z_f = b_a - E_ax z_x with B = E_af square, then
    B^T y_a = H_f. z + c_f (the stationarity rows); one LU of B (nf^3 / 3 flops) instead
    of the LU of the whole KKT system (8 nf^3 / 3).  False when B is singular (the caller
    then solves the KKT system by LU).
    """
    idx = np.empty(3 * nf, np.int64)
    free, rows, piv = idx[:nf], idx[nf:2 * nf], idx[2 * nf:]
    r = 0
    for i in range(n):
        if act[i] == 0:
            free[r] = i
            r += 1
    r = 0
    for ll in range(m):
        if act[n + ll] != 0:
            rows[r] = ll
            r += 1
    for q in range(nf):
        rhs[q] = free_row(es, rows[q], eta[n + rows[q]], act, n, out, kkt, q)
    if not lu_factor(kkt, nf, piv_tol, piv):
        return False
    lu_apply(kkt, nf, piv, rhs, False)
    for r in range(nf):
        out[free[r]] = rhs[r]
    for r in range(nf):                  # H_f. z + c_f = E_af^T y_a
        i = free[r]
        s = eta[i]
        for j in range(n):
            s += hs[i, j] * out[j]
        rhs[r] = s
    lu_apply(kkt, nf, piv, rhs, True)
    for q in range(nf):
        out[n + rows[q]] = rhs[q]
    return True


@njit(**opts)
def polish(hs, es, eta, lo, hi, zeta, u, out, kkt, rhs, act, tols):
    """Exact KKT solution on the active set predicted by P(zeta - u); ok flag.

    ``tols`` = (pivot, independence, regularisation): POLISH_PIVOT, POLISH_INDEPENDENT and
    POLISH_REG.  act (k,) int8: 0 free / inactive, -1 at the lower bound, +1 at the upper
    bound (z), 1 active row (y).
    """
    piv_tol, indep, reg = tols
    n = hs.shape[0]
    k = eta.shape[0]
    m = k - n
    predict_active(es, eta, lo, hi, zeta, u, n, m, act, indep)
    nf = 0
    na = 0
    for i in range(k):
        if act[i] == 0 and i < n:
            nf += 1
        elif act[i] != 0 and i >= n:
            na += 1
    if na > nf:      # more active rows than free variables: the KKT matrix is singular
        return False
    sz = nf + na
    # z fixed at its bound, y = 0 on inactive rows
    for i in range(n):
        if act[i] < 0:
            out[i] = lo[i]
        elif act[i] > 0:
            out[i] = hi[i]
        else:
            out[i] = 0.0
    for i in range(m):
        out[n + i] = 0.0
    if sz == 0:
        return True
    if (na == 0 and polish_free(hs, eta, act, n, out, kkt, rhs, nf, piv_tol)) or (
            na == nf and polish_vertex(hs, es, eta, act, n, m, out, kkt, rhs, nf, piv_tol)):
        for i in range(k):
            if out[i] != out[i]:
                return False
        return True
    assemble_kkt(hs, es, eta, act, n, m, out, kkt, rhs, sz)
    if not lu_solve(kkt, rhs, sz, piv_tol):
        # singular: with H semidefinite on the free variables, the minimiser of
        # 1/2 z^T (H + reg I) z + c^T z on the set (its point is taken only if it passes)
        assemble_kkt(hs, es, eta, act, n, m, out, kkt, rhs, sz)
        amax = 0.0
        for i in range(sz):
            for j in range(sz):
                amax = max(amax, abs(kkt[i, j]))
        for i in range(nf):
            kkt[i, i] += reg * amax
        if not lu_solve(kkt, rhs, sz, piv_tol):
            return False
    r = 0
    for i in range(n):
        if act[i] == 0:
            out[i] = rhs[r]
            r += 1
    for ll in range(m):
        if act[n + ll] != 0:
            out[n + ll] = rhs[r]
            r += 1
    for i in range(k):
        if out[i] != out[i]:
            return False
    return True


@njit(**opts)
def finish(zeta, xs, n, m, z_out, y_out, info, status, it, res, ntime):
    """Write the unscaled result of ``zeta`` and the info vector."""
    for j in range(n):
        z_out[j] = zeta[j] * xs[j]
    for i in range(m):
        y_out[i] = zeta[n + i] * xs[n + i]
    info[0] = 1.0 if status == 1 else 0.0
    info[1] = it
    info[2] = res
    info[3] = ntime
    info[4] = status


@njit(**opts)
def polish_chain(sp, zeta, u, ws, acts, skip_repeat, tol, kc):
    """Polish from zeta and the chain of active-set updates (pdnn._polish_chain).

    Returns the residual of the polished point ws[0] (inf if none).  ``acts`` holds the
    sets (act, act_n, last_act); with ``skip_repeat`` a first active set equal to
    ``last_act`` (tried before) is not tried again.
    """
    hs, gt, es, eta, lo, hi, lo_u, hi_u, xs, fs = sp
    newton = int(kc[K_POLISH_NEWTON])
    tols = (kc[K_POLISH_PIVOT], kc[K_POLISH_INDEPENDENT], kc[K_POLISH_REG])
    act, act_n, last_act = acts[0], acts[1], acts[2]
    n = hs.shape[0]
    k = eta.shape[0]
    m = k - n
    zp, up, zc = ws[0], ws[1], ws[2]
    kkt = np.empty((min(2 * n, k), min(2 * n, k)))
    prhs = ws[3]
    if not polish(hs, es, eta, lo, hi, zeta, u, zp, kkt, prhs, act, tols):
        return inf
    same = True
    for j in range(k):
        if act[j] != last_act[j]:
            same = False
        last_act[j] = act[j]
    if same and skip_repeat:
        return inf
    mz(gt, es, n, m, zp, eta, up)
    rp = residual(zp, up, xs, fs, lo_u, hi_u, k)
    for _ in range(newton):    # active-set updates from the polished point
        if rp <= tol:
            break
        for j in range(k):
            zc[j] = zp[j]
        if not polish(hs, es, eta, lo, hi, zc, up, zp, kkt, prhs, act_n, tols):
            break
        same = True
        for j in range(k):
            if act_n[j] != act[j]:
                same = False
            act[j] = act_n[j]
        if same:
            break
        mz(gt, es, n, m, zp, eta, up)
        rp = residual(zp, up, xs, fs, lo_u, hi_u, k)
    return rp


@njit(**opts)
def lanczos_alpha(gt, es, n, m, w1, w2, kc):
    """GAMMA / L, L = ||I + M^T||_2^2 estimated as pdnn._lanczos_norm_sq (beta = 1)."""
    k = n + m
    beta = 1.0
    steps = min(int(kc[K_LANCZOS_STEPS]), k)
    q = np.empty(k)
    qn = 0.0
    for j in range(k):
        q[j] = 1.0 + 0.5 * math.sin(1.0 + 7.0 * j)
        qn += q[j] * q[j]
    qn = math.sqrt(qn)
    for j in range(k):
        q[j] /= qn
    q_prev = np.zeros(k)
    b_prev = 0.0
    diag = np.zeros(steps)
    off = np.zeros(steps)
    for jj in range(steps):
        mz(gt, es, n, m, q, np.zeros(k), w1)
        for j in range(k):
            w1[j] = q[j] + beta * w1[j]
        mtz(gt, es, n, m, w1, w2)
        a = 0.0
        for j in range(k):
            w1[j] = w1[j] + beta * w2[j]
            a += q[j] * w1[j]
        bj = 0.0
        for j in range(k):
            w1[j] = w1[j] - a * q[j] - b_prev * q_prev[j]
            bj += w1[j] * w1[j]
        bj = math.sqrt(bj)
        diag[jj] = a
        if jj + 1 < steps:
            off[jj] = bj
        alive = bj > 1e-12 * max(1.0, abs(a))
        for j in range(k):
            q_prev[j] = q[j]
            q[j] = w1[j] / bj if alive else 0.0
        b_prev = bj if alive else 0.0
    ritz = ritz_max(diag, off, steps)
    return kc[K_GAMMA] / (max(ritz, 1.0) * (1.0 + kc[K_LANCZOS_MARGIN]))


# ----------------------------------------------------------------------------------------
# Phases of one solve (the same names and order as pdnn._run; see tuning.PHASES)
# ----------------------------------------------------------------------------------------
# The state of the one problem: scalars sc[S_*] and vectors vs[V_*] (length k); pdnn._State
# holds the same quantities, batched, as attributes of the same names (lower case).
(S_ITERATION, S_RESIDUAL, S_BEST_RESIDUAL, S_NETWORK_TIME, S_BETA, S_NEW_BETA, S_ALPHA_FIX,
 S_ADAPTIVE, S_PLAIN, S_SWITCH_CHECK, S_HISTORY_COUNT, S_HISTORY_POSITION, S_HAS_PREVIOUS,
 S_BEST_E_NORM, S_SINCE_BEST, S_NULL_DIMENSION, S_E_NORM_SQ, S_FINISH,
 S_FINISH_CHECK) = range(19)
NS = 19
(V_ZETA, V_U, V_BEST_ZETA, V_ZETA_AT_CHECK, V_E, V_V, V_D, V_F, V_G, V_CANDIDATE, V_U_CANDIDATE,
 V_PREVIOUS_ZETA, V_PREVIOUS_F, V_CERTIFICATE, V_LANCZOS_1, V_LANCZOS_2) = range(16)
NV = 16


@njit(**opts)
def symmetrise(h_in, n):
    """0.5 (H + H^T), as validate_qp / trusted_qp do (a no-op, bitwise, for a symmetric H).

    H is copied by rows first, then symmetrised in the copy: a new QP's H is not in the
    cache yet, and contiguous reads let the hardware prefetcher stream it, where reading
    its columns waits for each line (with the by-rows E of :func:`unscaled`, the warm
    polish's set-up on the robust mode's subsystem 2 went from 10.4 to 5.9 µs on data not
    in the cache).
    """
    h = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            h[i, j] = h_in[i, j]
    for i in range(n):
        for j in range(i + 1, n):
            v = 0.5 * (h[i, j] + h[j, i])
            h[i, j] = v
            h[j, i] = v
    return h


@njit(**opts)
def ruiz(h, e, n, m, kc):
    """Ruiz equilibration of [[H, E^T], [E, 0]] (pdnn._ruiz): d (n,), r (m,).

    Bitwise pdnn._ruiz, in one pass over [H; E] per iteration: the pass applies the
    previous iteration's factors (H_ij dz_i dz_j, E_ij dr_i dz_j, the same products) and
    takes the maxima the next factors come from; the last factors are applied to nothing.
    """
    d = np.ones(n)
    r = np.ones(m)
    hsc = h.copy()
    esc = e.copy()
    cn = np.empty(n)
    dr = np.ones(m)
    dz = np.ones(n)
    for it in range(int(kc[K_RUIZ_ITERATIONS])):
        first = it == 0
        for j in range(n):
            cn[j] = 0.0
        for i in range(n):
            for j in range(n):
                if not first:
                    hsc[i, j] *= dz[i] * dz[j]
                cn[j] = max(cn[j], abs(hsc[i, j]))
        for i in range(m):
            v = 0.0
            for j in range(n):
                if not first:
                    esc[i, j] *= dr[i] * dz[j]
                a = abs(esc[i, j])
                cn[j] = max(cn[j], a)
                v = max(v, a)
            dr[i] = 1.0 / math.sqrt(limit(v, kc))
            r[i] *= dr[i]
        for j in range(n):
            dz[j] = 1.0 / math.sqrt(limit(cn[j], kc))
            d[j] *= dz[j]
    return d, r


@njit(**opts)
def cost_scale(h, c, d, n, kc):
    """Cost scale 1 / max(mean column max of D H D, ||D c||_inf), limited (pdnn._scale)."""
    hn = 0.0
    for j in range(n):
        v = 0.0
        for i in range(n):
            v = max(v, abs(h[i, j] * d[i] * d[j]))
        hn += v
    hn /= n
    cmax = 0.0
    for j in range(n):
        cmax = max(cmax, abs(c[j] * d[j]))
    return 1.0 / limit(max(hn, cmax), kc)


@njit(**opts)
def scale(h, c, e, b, zmin, zmax, ko, kc):
    """Phase 'scale' (pdnn._scale): sp = (hs, gt, es, eta, lo, hi, lo_u, hi_u, xs, fs)."""
    n = c.shape[0]
    m = b.shape[0]
    k = n + m
    ruiz_on = ko[O_RUIZ] > 0.5
    if ruiz_on:
        d, r = ruiz(h, e, n, m, kc)
        cs = cost_scale(h, c, d, n, kc)
        for i in range(m):
            r[i] = r[i] * kc[K_DUAL_SCALE]
    else:
        d = np.ones(n)
        r = np.ones(m)
        cs = 1.0
    hs = np.empty((n, n))
    gt = np.empty((n, k))
    es = np.empty((m, n))
    for i in range(n):
        for j in range(n):
            hs[i, j] = cs * (h[i, j] * d[i] * d[j]) if ruiz_on else h[i, j]
            gt[i, j] = hs[i, j]
    for i in range(m):
        for j in range(n):
            es[i, j] = e[i, j] * r[i] * d[j]
            gt[j, n + i] = es[i, j]
    eta = np.empty(k)
    lo = np.empty(k)
    hi = np.empty(k)
    lo_u = np.empty(k)
    hi_u = np.empty(k)
    xs = np.empty(k)
    fs = np.empty(k)
    for j in range(n):
        eta[j] = cs * (c[j] * d[j]) if ruiz_on else c[j]
        lo[j] = zmin[j] / d[j]
        hi[j] = zmax[j] / d[j]
        lo_u[j] = zmin[j]
        hi_u[j] = zmax[j]
        xs[j] = d[j]
        fs[j] = cs * d[j]
    for i in range(m):
        eta[n + i] = -r[i] * b[i]
        lo[n + i] = -inf
        hi[n + i] = 0.0
        lo_u[n + i] = -inf
        hi_u[n + i] = 0.0
        xs[n + i] = r[i] / cs
        fs[n + i] = r[i]
    return hs, gt, es, eta, lo, hi, lo_u, hi_u, xs, fs


@njit(**opts)
def unscaled(h, c, e, b, zmin, zmax):
    """Make the problem tuple of :func:`scale` without scaling (d = r = cs = 1), h shared.

    E is made a C array (a copy only if it is not one): the tuple then has the types of the
    scaled one, so the polish chain is compiled once for both (E arrives as a read-only
    array of any layout).  This is the warm polish's set-up on every solve: E, not in the
    cache yet at a new QP, is read by rows, which the hardware prefetcher streams (reading
    it by columns, as the transposed copy's rows would, waits for each line: 1.7x the
    time there, though it is faster on data already in the cache); the vectors share one
    block.
    """
    e = np.ascontiguousarray(e)
    n = c.shape[0]
    m = b.shape[0]
    k = n + m
    gt = np.empty((n, k))
    for i in range(n):
        for j in range(n):
            gt[i, j] = h[i, j]
    for ll in range(m):
        for i in range(n):
            gt[i, n + ll] = e[ll, i]
    vec = np.empty((4, k))
    eta, lo, hi, one = vec[0], vec[1], vec[2], vec[3]
    for j in range(n):
        eta[j] = c[j]
        lo[j] = zmin[j]
        hi[j] = zmax[j]
    for i in range(m):
        eta[n + i] = -b[i]
        lo[n + i] = -inf
        hi[n + i] = 0.0
    for j in range(k):
        one[j] = 1.0
    return h, gt, e, eta, lo, hi, lo, hi, one, one


@njit(**opts)
def warm_polish(raw, warm, has_warm, ko, kc, ws, acts, z_out, y_out, info):
    """Phase 'warm polish' (pdnn._warm_polish): the warm start's active set, unscaled.

    With polishing and a warm start, before any scaling: the polish chain from the warm
    start projected onto Omega, on the unscaled QP.  Its point is taken if it meets the
    stopping test and is an exact KKT point of its active set (the test of
    :func:`refine`); otherwise the polish sets are reset and the solve goes on as if this
    phase had not run.  True when solved (0 iterations).
    """
    if not (has_warm and ko[O_POLISH] > 0.5):
        return False
    h, c, e, b, zmin, zmax = raw
    n = c.shape[0]
    k = n + b.shape[0]
    sp = unscaled(h, c, e, b, zmin, zmax)
    lo, hi = sp[4], sp[5]
    zeta, u = ws[4], ws[5]
    for j in range(k):
        zeta[j] = min(max(warm[j], lo[j]), hi[j])
    mz(sp[1], sp[2], n, k - n, zeta, sp[3], u)
    tol = ko[O_TOL]
    rp = polish_chain(sp, zeta, u, ws, acts, False, tol, kc)
    zp = ws[0]
    if rp <= tol and exact(zp, sp[8], rp, kc):
        finish(zp, sp[8], n, k - n, z_out, y_out, info, 1, 0.0, rp, 0.0)
        return True
    acts[:, :] = 0
    acts[2, :] = 2
    return False


@njit(**opts)
def initial_point(sp, warm, has_warm, ko, vs, sc):
    """Phase 'initial point': the warm start (or 0), scaled, projected onto Omega; state."""
    hs, gt, es, eta, lo, hi, lo_u, hi_u, xs, fs = sp
    n = hs.shape[0]
    k = eta.shape[0]
    zeta = vs[V_ZETA]
    for j in range(k):
        v = warm[j] / xs[j] if has_warm else 0.0
        zeta[j] = min(max(v, lo[j]), hi[j])
    mz(gt, es, n, k - n, zeta, eta, vs[V_U])
    for j in range(k):
        vs[V_BEST_ZETA, j] = zeta[j]
        vs[V_ZETA_AT_CHECK, j] = zeta[j]
    sc[:] = 0.0
    sc[S_BEST_RESIDUAL] = inf
    sc[S_BETA] = 1.0
    sc[S_ADAPTIVE] = 1.0 if int(ko[O_STEP]) == STEP_ADAPTIVE else 0.0
    sc[S_SWITCH_CHECK] = inf
    sc[S_FINISH_CHECK] = inf
    sc[S_BEST_E_NORM] = inf
    sc[S_NULL_DIMENSION] = -1.0                 # null space of H: computed at the first check


@njit(**opts)
def track_best(sp, vs, sc):
    """Phase 'track best': the residual of eq. (50) at the iterate, and the best iterate."""
    hs, gt, es, eta, lo, hi, lo_u, hi_u, xs, fs = sp
    k = eta.shape[0]
    res = residual(vs[V_ZETA], vs[V_U], xs, fs, lo_u, hi_u, k)
    if res != res:
        res = inf
    sc[S_RESIDUAL] = res
    if res < sc[S_BEST_RESIDUAL]:
        sc[S_BEST_RESIDUAL] = res
        for j in range(k):
            vs[V_BEST_ZETA, j] = vs[V_ZETA, j]


@njit(**opts)
def stopping_test(raw, sp, vs, sc, ko, kc, ws, acts, nbasis, z_out, y_out, info):
    """Phase 'stopping test': converged (polished first) or at the cap; True when done."""
    xs = sp[8]
    n = sp[0].shape[0]
    m = xs.shape[0] - n
    res, tol, it = sc[S_RESIDUAL], ko[O_TOL], sc[S_ITERATION]
    ntime = sc[S_NETWORK_TIME] / ko[O_THETA]
    if res <= tol and ko[O_POLISH] > 0.5:     # polish the network's solution (accuracy)
        rp = polish_chain(sp, vs[V_ZETA], vs[V_U], ws, acts, False, tol, kc)
        if rp <= res:
            rp = refine(raw, sp, vs, sc, ko, kc, ws, acts, nbasis, ws[0], rp)
            finish(ws[0], xs, n, m, z_out, y_out, info, 1, it, rp, ntime)
            return True
    if res <= tol:
        res = refine(raw, sp, vs, sc, ko, kc, ws, acts, nbasis, vs[V_ZETA], res)
        finish(vs[V_ZETA], xs, n, m, z_out, y_out, info, 1, it, res, ntime)
        return True
    if it >= ko[O_MAX_ITER]:
        finish(vs[V_BEST_ZETA], xs, n, m, z_out, y_out, info, 0, it, sc[S_BEST_RESIDUAL], ntime)
        return True
    return False


@njit(**opts)
def polish_phase(raw, sp, vs, sc, ko, kc, ws, acts, nbasis, z_out, y_out, info):
    """Phase 'polish': every POLISH_EVERY iterations the active-set chain; True if solved."""
    if not (ko[O_POLISH] > 0.5 and int(sc[S_ITERATION]) % int(kc[K_POLISH_EVERY]) == 0):
        return False
    rp = polish_chain(sp, vs[V_ZETA], vs[V_U], ws, acts, True, ko[O_TOL], kc)
    if rp <= ko[O_TOL]:
        rp = refine(raw, sp, vs, sc, ko, kc, ws, acts, nbasis, ws[0], rp)
        n = sp[0].shape[0]
        finish(ws[0], sp[8], n, sp[8].shape[0] - n, z_out, y_out, info, 1, sc[S_ITERATION], rp,
               sc[S_NETWORK_TIME] / ko[O_THETA])
        return True
    return False


@njit(**opts)
def null_space(h, n, sc, kc, nbasis):
    """Dimension of the null space of H (its basis in nbasis), computed once per solve."""
    if sc[S_NULL_DIMENSION] < 0:
        basis, npn = null_basis(h, n, kc[K_DETECT_TOL_H])
        nbasis[:, :] = basis
        sc[S_NULL_DIMENSION] = npn
    return int(sc[S_NULL_DIMENSION])


@njit(**opts)
def finish_phase(raw, sp, vs, sc, ko, kc, ws, acts, nbasis, z_out, y_out, info):
    """Phase 'finish': the dual active-set finisher once, at the first stall; True if done.

    The stall test (step='switch' with polishing): every FINISH_WINDOW iterations the best
    residual must have fallen below SWITCH_PROGRESS times its value at the previous such
    check.  The finisher's point counts if it (or its polish) meets the stopping test, its
    certificate if it passes the certificate test (:func:`finisher`).
    """
    it = int(sc[S_ITERATION])
    if (sc[S_FINISH] < 0.5 and ko[O_POLISH] > 0.5 and int(ko[O_STEP]) == STEP_SWITCH and it
            and it % int(kc[K_FINISH_WINDOW]) == 0):
        if sc[S_BEST_RESIDUAL] > kc[K_SWITCH_PROGRESS] * sc[S_FINISH_CHECK]:
            sc[S_FINISH] = 1.0
        sc[S_FINISH_CHECK] = sc[S_BEST_RESIDUAL]
    if not (sc[S_FINISH] > 0.5 and sc[S_FINISH] < 1.5):
        return False
    sc[S_FINISH] = 2.0
    if ko[O_POLISH] < 0.5:
        return False
    code, rp = finisher(raw, sp, vs, sc, ko, kc, ws, acts, nbasis)
    n = sp[0].shape[0]
    m = sp[8].shape[0] - n
    ntime = sc[S_NETWORK_TIME] / ko[O_THETA]
    if code == 1:
        finish(vs[V_CANDIDATE], sp[8], n, m, z_out, y_out, info, 1, sc[S_ITERATION], rp, ntime)
    elif code:
        finish(vs[V_BEST_ZETA], sp[8], n, m, z_out, y_out, info, code, sc[S_ITERATION],
               sc[S_BEST_RESIDUAL], ntime)
    return code > 0


@njit(**opts)
def exact(zp, xs, rp, kc):
    """Tell whether rp is the residual of an exact KKT point: <= FINISH_EXACT max(1, |xs zp|)."""
    zmax_ = 1.0
    for j in range(xs.shape[0]):
        zmax_ = max(zmax_, abs(zp[j] * xs[j]))
    return rp <= kc[K_FINISH_EXACT] * zmax_


@njit(**opts)
def refine(raw, sp, vs, sc, ko, kc, ws, acts, nbasis, zp, rp):
    """Residual of the solved point zp, refined in place by the finisher if zp is not exact.

    A residual above FINISH_EXACT max(1, |zeta|) means that zp is no exact KKT point of an
    active set; with an ill-conditioned H it may then lie far from the solution although
    its residual meets tol, so the finisher (once per solve) is tried, and its point taken
    when it meets the stopping test (pdnn._refine).
    """
    if ko[O_POLISH] < 0.5 or sc[S_FINISH] > 1.5:
        return rp
    xs = sp[8]
    if exact(zp, xs, rp, kc):
        return rp
    sc[S_FINISH] = 2.0
    keep = zp.copy()              # zp may be the polish's buffer, which the finisher uses
    code, rq = finisher(raw, sp, vs, sc, ko, kc, ws, acts, nbasis)
    better = code == 1
    for j in range(xs.shape[0]):
        zp[j] = vs[V_CANDIDATE, j] if better else keep[j]
    return rq if better else rp


@njit(**opts)
def finisher(raw, sp, vs, sc, ko, kc, ws, acts, nbasis):
    """Goldfarb-Idnani (:mod:`.dual_active_set`) on the problem: (code, residual).

    On the scaled QP, else on the unscaled one (:func:`finisher_das`), with H + reg I
    (reg = FINISH_REG max|H|) if H is only semidefinite.
    code 1: the point vs[V_CANDIDATE] meets the stopping test (polished if needed); 2 / 3: the
    Farkas multipliers / the minimum-norm direction of unbounded descent (``recession``) pass
    the infeasibility / unboundedness certificate test; 0: neither.
    """
    hs, gt, es, eta, lo, hi, lo_u, hi_u, xs, fs = sp
    h, c, e, b, zmin, zmax = raw
    n = hs.shape[0]
    k = eta.shape[0]
    m = k - n
    cand, rvec = vs[V_CANDIDATE], vs[V_CERTIFICATE]
    cert = np.zeros(m)
    status, used = finisher_das(raw, sp, kc, cand, cert)
    if status == DAS_FAILED:
        return 0, inf
    if status == DAS_SOLVED:
        rp = finisher_point(sp, vs, ws, acts, ko, kc)
        if rp <= ko[O_TOL]:
            return 1, rp
        if used == 0.0:
            return 0, inf
    # a certificate: the Farkas multipliers, or (H semidefinite, the regularised QP solved
    # but its point not the QP's solution) the minimum-norm direction of unbounded descent
    npn = null_space(h, n, sc, kc, nbasis)
    for j in range(k):
        rvec[j] = 0.0
        if j >= n and status == DAS_INFEASIBLE:
            rvec[j] = -cert[j - n]
    if status == DAS_SOLVED and not recession(
            c, e, zmin, zmax, n, m, nbasis, npn,
            int(kc[K_FINISH_STEPS]) * (2 * m + 4 * n + 1) + 100, rvec[:n]):
        return 0, inf
    code = 3 if status == DAS_SOLVED else 2
    if certificate(h, c, e, b, zmin, zmax, n, m, rvec, kc, nbasis, npn) == code:
        return code, inf
    return 0, inf


@njit(**opts)
def finisher_das(raw, sp, kc, cand, cert):
    """Goldfarb-Idnani on the scaled QP, else on the unscaled QP (pdnn._finisher_das).

    Each with H, then (if H is not positive definite) H + FINISH_REG max|H| I.  Writes the
    point into cand (scaled coordinates) and the rows' Farkas multipliers into cert
    (unscaled, up to a factor); returns (status, reg used).
    """
    hs, gt, es, eta, lo, hi, lo_u, hi_u, xs, fs = sp
    h, c, e, b, zmin, zmax = raw
    n = hs.shape[0]
    k = eta.shape[0]
    m = k - n
    bs = np.empty(m)
    for i in range(m):
        bs[i] = -eta[n + i]
    steps = int(kc[K_FINISH_STEPS]) * (m + 2 * n) + 100
    for attempt in range(2):
        hh = hs if attempt == 0 else h
        hmax = 0.0
        for i in range(n):
            for j in range(n):
                hmax = max(hmax, abs(hh[i, j]))
        for reg in (0.0, kc[K_FINISH_REG] * max(hmax, 1e-300)):
            if attempt == 0:
                status = dual_active_set((hs, eta[:n], es, bs, lo[:n], hi[:n]), n, m, reg,
                                         steps, cand[:n], cand[n:], cert)
            else:
                status = dual_active_set(raw, n, m, reg, steps, cand[:n], cand[n:], cert)
            if status == DAS_FAILED:
                continue
            for j in range(k):
                if attempt == 1:
                    cand[j] /= xs[j]
                elif j >= n:
                    cert[j - n] *= xs[j]
            return status, reg
    return DAS_FAILED, 0.0


@njit(**opts)
def finisher_point(sp, vs, ws, acts, ko, kc):
    """Residual of the finisher's point vs[V_CANDIDATE], replaced by its polish if better."""
    hs, gt, es, eta, lo, hi, lo_u, hi_u, xs, fs = sp
    n = hs.shape[0]
    k = eta.shape[0]
    cand, u_c = vs[V_CANDIDATE], vs[V_U_CANDIDATE]
    mz(gt, es, n, k - n, cand, eta, u_c)
    rp = residual(cand, u_c, xs, fs, lo_u, hi_u, k)
    if rp > ko[O_TOL]:
        keep = cand.copy()
        rq = polish_chain(sp, keep, u_c.copy(), ws, acts, False, ko[O_TOL], kc)
        if rq < rp:
            rp = rq
            for j in range(k):
                cand[j] = ws[0, j]
    return rp


@njit(**opts)
def detect_phase(raw, sp, vs, sc, ko, kc, nbasis, z_out, y_out, info):
    """Phase 'detect': infeasibility / unboundedness certificates; True if one is found."""
    it = int(sc[S_ITERATION])
    if not (it and it % int(kc[K_DETECT_EVERY]) == 0):
        return False
    h, c, e, b, zmin, zmax = raw
    hs, gt, es, eta, lo, hi, lo_u, hi_u, xs, fs = sp
    n = c.shape[0]
    m = b.shape[0]
    k = n + m
    npn = null_space(h, n, sc, kc, nbasis)
    zeta, rvec = vs[V_ZETA], vs[V_CERTIFICATE]
    residual_vector(zeta, vs[V_U], xs, fs, lo_u, hi_u, k, rvec)
    code = certificate(h, c, e, b, zmin, zmax, n, m, rvec, kc, nbasis, npn)
    if code == 0:
        for j in range(k):
            rvec[j] = (zeta[j] - vs[V_ZETA_AT_CHECK, j]) * xs[j]
        code = certificate(h, c, e, b, zmin, zmax, n, m, rvec, kc, nbasis, npn)
    for j in range(k):
        vs[V_ZETA_AT_CHECK, j] = zeta[j]
    if code:
        finish(vs[V_BEST_ZETA], xs, n, m, z_out, y_out, info, code, it, sc[S_BEST_RESIDUAL],
               sc[S_NETWORK_TIME] / ko[O_THETA])
        return True
    return False


@njit(**opts)
def reset_history(sc):
    """Clear the Anderson history (its columns are overwritten before they are read)."""
    sc[S_HISTORY_COUNT] = 0.0
    sc[S_HISTORY_POSITION] = 0.0
    sc[S_HAS_PREVIOUS] = 0.0


@njit(**opts)
def switch_phase(sp, vs, sc, ko, kc):
    """Phase 'switch' (step='switch'): fixed -> adaptive -> plain network at a stall."""
    it = int(sc[S_ITERATION])
    if not (int(ko[O_STEP]) == STEP_SWITCH and it and it % int(kc[K_SWITCH_WINDOW]) == 0):
        return
    stall = sc[S_BEST_RESIDUAL] > kc[K_SWITCH_PROGRESS] * sc[S_SWITCH_CHECK]
    if stall and sc[S_ADAPTIVE] > 0.5 and sc[S_PLAIN] < 0.5:
        sc[S_PLAIN] = 1.0              # third phase: restart at the best iterate
        k = sp[3].shape[0]
        n = sp[0].shape[0]
        for j in range(k):
            vs[V_ZETA, j] = vs[V_BEST_ZETA, j]
        mz(sp[1], sp[2], n, k - n, vs[V_ZETA], sp[3], vs[V_U])
    elif stall and sc[S_ADAPTIVE] < 0.5:
        sc[S_ADAPTIVE] = 1.0
        reset_history(sc)
        sc[S_BEST_E_NORM] = inf
        sc[S_SINCE_BEST] = 0.0
    sc[S_SWITCH_CHECK] = sc[S_BEST_RESIDUAL]


@njit(**opts)
def euler_step(sp, vs, sc, ko, kc):
    """Phase 'Euler step' of (51): e, d = (I + beta M^T) e, alpha, f = -alpha d, g = zeta + f."""
    hs, gt, es, eta, lo, hi, lo_u, hi_u, xs, fs = sp
    n = hs.shape[0]
    k = eta.shape[0]
    m = k - n
    if int(ko[O_STEP]) != STEP_ADAPTIVE and sc[S_ALPHA_FIX] == 0.0:
        sc[S_ALPHA_FIX] = lanczos_alpha(gt, es, n, m, vs[V_LANCZOS_1], vs[V_LANCZOS_2], kc)
    beta = sc[S_BETA]
    zeta, u, ev, v, dv, f, g = vs[V_ZETA], vs[V_U], vs[V_E], vs[V_V], vs[V_D], vs[V_F], vs[V_G]
    ee = 0.0
    for j in range(k):
        ev[j] = min(max(beta * u[j], zeta[j] - hi[j]), zeta[j] - lo[j])
        ee += ev[j] * ev[j]
    mtz(gt, es, n, m, ev, v)
    dd = 0.0
    for j in range(k):
        dv[j] = ev[j] + beta * v[j]
        dd += dv[j] * dv[j]
    pc = kc[K_GAMMA] * ee / dd if dd > 0.0 else 0.0
    alpha = pc if sc[S_ADAPTIVE] > 0.5 else min(sc[S_ALPHA_FIX], pc)
    sc[S_NETWORK_TIME] += alpha
    for j in range(k):
        f[j] = -alpha * dv[j]
        g[j] = zeta[j] + f[j]
    sc[S_E_NORM_SQ] = ee


@njit(**opts)
def beta_update(vs, sc, kc):
    """Phase 'beta update' (adaptive rule): the self-adaptive beta of He / Liao."""
    beta = sc[S_BETA]
    new_beta = beta
    if sc[S_ADAPTIVE] > 0.5 and sc[S_PLAIN] < 0.5:
        ee = sc[S_E_NORM_SQ]
        vv = 0.0
        for j in range(vs.shape[1]):
            vv += vs[V_V, j] * vs[V_V, j]
        rb = beta * math.sqrt(vv / (ee if ee > 0.0 else 1.0))
        if rb < kc[K_BETA_LOW]:
            new_beta = beta * kc[K_BETA_FACTOR]
        elif rb > kc[K_BETA_HIGH]:
            new_beta = beta / kc[K_BETA_FACTOR]
        new_beta = min(max(new_beta, kc[K_BETA_MIN]), kc[K_BETA_MAX])
    sc[S_NEW_BETA] = new_beta


@njit(**opts)
def plain_step(sp, vs, sc):
    """Phase 'plain step' (accel='none'): zeta = g, and the new beta."""
    k = vs.shape[1]
    n = sp[0].shape[0]
    for j in range(k):
        vs[V_ZETA, j] = vs[V_G, j]
    mz(sp[1], sp[2], n, k - n, vs[V_ZETA], sp[3], vs[V_U])
    if sc[S_ADAPTIVE] > 0.5:
        sc[S_BETA] = sc[S_NEW_BETA]


@njit(**opts)
def anderson_record(vs, sc, aa, window):
    """Phase 'Anderson record': stall test and the new difference columns of the history."""
    s_hist, f_hist, gram = aa[0], aa[1], aa[2]
    mem = s_hist.shape[0]
    k = vs.shape[1]
    ne = math.sqrt(sc[S_E_NORM_SQ])
    if ne < sc[S_BEST_E_NORM]:
        sc[S_BEST_E_NORM] = ne
        sc[S_SINCE_BEST] = 0.0
    else:
        sc[S_SINCE_BEST] += 1.0
    if sc[S_SINCE_BEST] >= window:
        sc[S_SINCE_BEST] = 0.0
        reset_history(sc)
    if sc[S_HAS_PREVIOUS] > 0.5:
        pos = int(sc[S_HISTORY_POSITION])
        for j in range(k):
            df = vs[V_F, j] - vs[V_PREVIOUS_F, j]
            s_hist[pos, j] = (vs[V_ZETA, j] - vs[V_PREVIOUS_ZETA, j]) + df
            f_hist[pos, j] = df
        for i in range(mem):
            s = 0.0
            for j in range(k):
                s += f_hist[i, j] * f_hist[pos, j]
            gram[pos, i] = s
            gram[i, pos] = s
        sc[S_HISTORY_COUNT] = min(sc[S_HISTORY_COUNT] + 1.0, mem)
        sc[S_HISTORY_POSITION] = (pos + 1) % mem
    for j in range(k):
        vs[V_PREVIOUS_ZETA, j] = vs[V_ZETA, j]
        vs[V_PREVIOUS_F, j] = vs[V_F, j]
    sc[S_HAS_PREVIOUS] = 1.0


@njit(**opts)
def anderson_candidate(sp, vs, sc, aa, kc):
    """Phase 'Anderson candidate': the type-II extrapolation of g, projected; attempt flag."""
    s_hist, f_hist, gram, gv, rhs_aa = aa
    lo, hi = sp[4], sp[5]
    k = vs.shape[1]
    cnt = int(sc[S_HISTORY_COUNT])
    attempt = cnt > 0 and sc[S_PLAIN] < 0.5
    if not attempt:
        for j in range(k):
            vs[V_CANDIDATE, j] = vs[V_G, j]
        return False
    tr = 0.0
    for i in range(cnt):
        tr += gram[i, i]
    lam = kc[K_AA_REGULARIZATION] * tr + 1e-300
    for i in range(cnt):
        for j in range(cnt):
            gv[i, j] = gram[i, j]
        gv[i, i] += lam
        s = 0.0
        for j in range(k):
            s += f_hist[i, j] * vs[V_F, j]
        rhs_aa[i] = s
    lu_solve(gv, rhs_aa, cnt, 0.0)
    for j in range(k):
        corr = 0.0
        for i in range(cnt):
            corr += rhs_aa[i] * s_hist[i, j]
        vs[V_CANDIDATE, j] = min(max(vs[V_G, j] - corr, lo[j]), hi[j])
    return True


@njit(**opts)
def anderson_accept(sp, vs, sc, kc, attempt):
    """Phase 'Anderson accept': the safeguard; zeta = the candidate or the Euler point g."""
    gt, es, eta, lo, hi = sp[1], sp[2], sp[3], sp[4], sp[5]
    k = vs.shape[1]
    n = sp[0].shape[0]
    cand, u_c, zeta = vs[V_CANDIDATE], vs[V_U_CANDIDATE], vs[V_ZETA]
    beta = sc[S_BETA]
    mz(gt, es, n, k - n, cand, eta, u_c)
    nc = 0.0
    for j in range(k):
        ec = min(max(beta * u_c[j], cand[j] - hi[j]), cand[j] - lo[j])
        nc += ec * ec
    nc = math.sqrt(nc)
    jump = 0.0
    zmax_ = 1.0
    for j in range(k):
        jump = max(jump, abs(cand[j] - zeta[j]))
        zmax_ = max(zmax_, abs(zeta[j]))
    accept = attempt and nc <= kc[K_AA_SAFEGUARD] * sc[S_BEST_E_NORM] and \
        jump <= kc[K_AA_STEP_LIMIT] * zmax_
    if attempt and not accept:
        for j in range(k):
            zeta[j] = vs[V_G, j]
        mz(gt, es, n, k - n, zeta, eta, vs[V_U])
        reset_history(sc)
    else:
        for j in range(k):
            zeta[j] = cand[j]
            vs[V_U, j] = u_c[j]


@njit(**opts)
def beta_commit(sc):
    """Phase 'beta commit': take the new beta; a changed beta clears the Anderson history."""
    if sc[S_ADAPTIVE] > 0.5:
        if sc[S_NEW_BETA] != sc[S_BETA]:
            reset_history(sc)
            sc[S_BEST_E_NORM] = inf
        sc[S_BETA] = sc[S_NEW_BETA]


@njit(**opts)
def polish_workspace(k, polish):
    """Return the polish's workspace ``ws`` and sets ``acts`` for a problem of k = n + m.

    ws (rows): the polished point, its M zp + eta, a copy, the polish's right-hand side,
    the warm polish's zeta and u (no columns without polishing); acts: the sets act, act_n
    and last_act (the first set tried at the previous attempt; 2: none yet).
    """
    ws = np.empty((6, k)) if polish else np.empty((6, 0))
    acts = np.zeros((3, k), np.int8)
    acts[2, :] = 2
    return ws, acts


@njit(**opts)
def solve_one(h_in, c, e, b, zmin, zmax, warm, params, z_out, y_out, info):
    """Solve one QP with the drivers' parameter vector ``params`` (:func:`parameters`).

    The phases of tuning.PHASES, in the order of pdnn._run; writes the unscaled z, y and
    info = (converged, iterations, residual, network time, status).
    """
    ko, has_warm, kc = _params(params)
    n = c.shape[0]
    m = b.shape[0]
    k = n + m
    h = symmetrise(h_in, n)
    raw = (h, c, e, b, zmin, zmax)
    ws, acts = polish_workspace(k, ko[O_POLISH] > 0.5)
    if warm_polish(raw, warm, has_warm, ko, kc, ws, acts, z_out, y_out, info):
        return
    sp = scale(h, c, e, b, zmin, zmax, ko, kc)
    vs = np.empty((NV, k))
    sc = np.zeros(NS)
    initial_point(sp, warm, has_warm, ko, vs, sc)
    accel = ko[O_ANDERSON] > 0.5
    memory = int(ko[O_MEMORY])
    mem = memory if accel else 1
    aa = (np.zeros((mem, k)), np.zeros((mem, k)), np.zeros((mem, mem)), np.zeros((mem, mem)),
          np.zeros(mem))
    nbasis = np.zeros((n, n))
    while True:
        track_best(sp, vs, sc)
        if stopping_test(raw, sp, vs, sc, ko, kc, ws, acts, nbasis, z_out, y_out, info):
            return
        if polish_phase(raw, sp, vs, sc, ko, kc, ws, acts, nbasis, z_out, y_out, info):
            return
        if detect_phase(raw, sp, vs, sc, ko, kc, nbasis, z_out, y_out, info):
            return
        switch_phase(sp, vs, sc, ko, kc)
        if finish_phase(raw, sp, vs, sc, ko, kc, ws, acts, nbasis, z_out, y_out, info):
            return
        sc[S_ITERATION] += 1.0
        euler_step(sp, vs, sc, ko, kc)
        beta_update(vs, sc, kc)
        if not accel:
            plain_step(sp, vs, sc)
            continue
        anderson_record(vs, sc, aa, 2 * memory)
        attempt = anderson_candidate(sp, vs, sc, aa, kc)
        anderson_accept(sp, vs, sc, kc, attempt)
        beta_commit(sc)


@njit(**opts)
def _solve_into(p, h, c, e, b, zmin, zmax, warm, params, buf, f, it):
    """Solve problem p of the batch into its entries of the output block (:func:`_outputs`).

    ``buf`` is the block, ``f`` and ``it`` its views.
    """
    nb, n = c.shape
    m = b.shape[1]
    info = np.empty(5)
    zy = nb * n
    solve_one(h[p], c[p], e[p], b[p], zmin[p], zmax[p], warm[p], params,
              f[p * n:(p + 1) * n], f[zy + p * m:zy + (p + 1) * m], info)
    r0 = zy + nb * m
    f[r0 + p] = info[2]
    f[r0 + nb + p] = info[3]
    it[p] = np.int64(info[1])
    flags = 8 * (r0 + 3 * nb)
    buf[flags + p] = 1 if info[0] > 0.5 else 0
    buf[flags + nb + p] = np.uint8(np.int64(info[4]) & 255)     # the int8 status


@njit(**opts)
def _outputs(buf, nb, n, m):
    """Return the float64 and int64 views of the output block (:func:`output_block`).

    Two views instead of one per output: each costs numba a new array structure per call.
    The flags (converged, status) are bytes of ``buf`` itself.
    """
    nf = nb * (n + m + 2)
    return buf[:8 * nf].view(np.float64), buf[8 * nf:8 * (nf + nb)].view(np.int64)


@njit(**opts)
def _params(params):
    """Split the drivers' parameter vector (:func:`parameters`): ko, has_warm, kc."""
    return params[:N_OPTIONS], params[N_OPTIONS] > 0.5, params[N_OPTIONS + 1:]


@njit(parallel=True, **opts)
def _drive_parallel(h, c, e, b, zmin, zmax, warm, params, buf):
    f, it = _outputs(buf, c.shape[0], c.shape[1], b.shape[1])
    for p in prange(c.shape[0]):
        # prange counts in uint64: int64 keeps the one _solve_into of the serial driver
        _solve_into(np.int64(p), h, c, e, b, zmin, zmax, warm, params, buf, f, it)


@njit(**opts)
def _drive_serial(h, c, e, b, zmin, zmax, warm, params, buf):
    f, it = _outputs(buf, c.shape[0], c.shape[1], b.shape[1])
    for p in range(c.shape[0]):
        _solve_into(p, h, c, e, b, zmin, zmax, warm, params, buf, f, it)


def parameters(options_vector, has_warm, constants_vector):
    """Return the drivers' one parameter vector: the options, the warm-start flag, constants.

    ``options_vector`` is ``PdnnOptions.vector()`` (N_OPTIONS entries, positions ``O_*``),
    ``constants_vector`` :data:`CONSTANTS` (positions ``K_*``).  One argument instead of
    three: numba's dispatch costs ~0.1 µs per argument.
    """
    return np.concatenate([np.asarray(options_vector, np.float64),
                           [1.0 if has_warm else 0.0],
                           np.asarray(constants_vector, np.float64)])


def output_block(nb, n, m):
    """Return one uint8 block for the outputs of a solve of B = nb problems, and its views.

    The views are ``(z (B, n), y (B, m), converged (B,) bool, iterations (B,) int64,
    residual (B,), network_time (B,), status (B,) int8)``.  In the block: z, y, residual
    and network_time (float64), iterations, then converged and status (a byte each), as
    :func:`_outputs` and :func:`_solve_into` write them: the drivers take one output
    argument instead of seven (numba's dispatch costs ~0.15 µs per argument, a tenth of a
    small QP's solve).
    """
    f8 = 8 * nb
    oz = f8 * n
    oy = oz + f8 * m
    ores, ont, oit = oy, oy + f8, oy + 2 * f8
    oconv = oit + f8
    buf = np.empty(oconv + 2 * nb, np.uint8)
    return buf, (buf[:oz].view(np.float64).reshape(nb, n),
                 buf[oz:oy].view(np.float64).reshape(nb, m),
                 buf[oconv:oconv + nb].view(np.bool_), buf[oit:oconv].view(np.int64),
                 buf[ores:ont].view(np.float64), buf[ont:oit].view(np.float64),
                 buf[oconv + nb:].view(np.int8))


def signature():
    """Return the one type signature the drivers are compiled for.

    The inputs are read-only arrays of any layout (``'A'``), so that C, Fortran, strided and
    broadcast arrays, writable or not, all run the same machine code: numba would otherwise
    compile the whole kernel again (minutes on a small machine) for each combination of
    layouts and write flags it meets.  The outputs are one block (:func:`output_block`)
    that :func:`trusted_runner` allocates.
    """
    t = numba.types

    def data(nd):
        return t.Array(t.float64, nd, 'A', readonly=True)

    def out(nd, dtype=t.float64):
        return t.Array(dtype, nd, 'C')

    return (data(3), data(2), data(3), data(2), data(2), data(2), data(2), data(1),
            out(1, t.uint8))


def _driver(parallel):
    """Return the serial or threaded driver, compiled for :func:`signature` on first use.

    Compiled or loaded from numba's cache; compiling for any other types is then disabled.
    """
    slot, drive = (_PARALLEL, _drive_parallel) if parallel else (_SERIAL, _drive_serial)
    if slot[0] is None:
        drive.compile(signature())
        drive.disable_compile()
        slot[0] = drive
    return slot[0]


#: The drivers once :func:`_driver` has compiled them (a list: set in place).
_SERIAL = [None]
_PARALLEL = [None]


def compile_drivers(parallel=True, eliminate=None):
    """Compile (or load from numba's cache) the serial and the threaded driver now.

    Returns ``{'serial': seconds, 'parallel': seconds, 'eliminate': seconds}``
    (``parallel`` left out with ``parallel=False``, ``eliminate``, the functions of
    :data:`ELIMINATE`, with ``eliminate=False``; None: as ``parallel``).  For an install step
    (``rmpc_compile``): the first solve then finds them ready.
    """
    if eliminate is None:
        eliminate = parallel
    parts = {'serial': lambda: _driver(False), 'parallel': lambda: _driver(True),
             'eliminate': lambda: ELIMINATE.separable_mask}
    out = {}
    for name in ['serial'] + ['parallel'] * bool(parallel) + ['eliminate'] * bool(eliminate):
        t0 = time.perf_counter()
        parts[name]()
        out[name] = time.perf_counter() - t0
    return out


def cache_dir():
    """Return the directory numba caches this module's machine code in (None: no cache)."""
    cache = getattr(_drive_serial, '_cache', None)
    return getattr(cache, '_cache_path', None)


def trusted_runner(options, finish=None, refused=None, refresh=None):
    """Return ``run(H, c, E, b, z_min, z_max, warm_start=None)`` with these options bound.

    ``options`` is a :class:`~rmpc_controller.core.solver.tuning.PdnnOptions` (validated
    at construction).  The function is :func:`run_trusted` without the per-call conversion
    of the options, for a caller that solves one QP after the other with the same options
    (the controller).

    ``run`` returns ``finish(z, y, converged, iterations, residual, network_time, status)``
    (default: that tuple).  Data the kernel does not take as they are, with nothing run,
    give ``refused(H, c, E, b, z_min, z_max, warm_start)`` (default: None): arrays that are
    not float64 of the ndims of :func:`signature` (numba's dispatch tells, before any code
    runs), or a warm start not of shape (B, n + m).  The callbacks save the caller a frame
    and a tuple per solve.

    With ``refresh``, the runner keeps its outputs: a solve of the sizes (B, n, m) of the
    one before writes into the same arrays and returns ``refresh(result, status)``,
    ``result`` being what ``finish`` made of them the first time.  A loop over QPs of one
    size then allocates nothing per solve; each result is valid until the next solve, and
    a warm start must not share memory with it.
    """
    ko = options.vector()
    # the drivers' parameter vector without and with a warm start (constants read now)
    pcold, pwarm = parameters(ko, False, CONSTANTS), parameters(ko, True, CONSTANTS)
    # the kept outputs: c.shape and m, the block, its views, the block as a memoryview (its
    # last byte is the status of a batch of one, read as a Python int), the result, the
    # status byte, and the driver that wrote them (closure cells: faster than a list's
    # items)
    k_shape, k_m, k_buf, k_out, k_bytes, k_result, k_code = None, -1, None, None, None, None, -1
    k_drive = None

    def run(H, c, E, b, z_min, z_max, warm_start=None):  # noqa: N803 (solve_qp's names)
        nonlocal k_shape, k_m, k_buf, k_out, k_bytes, k_result, k_code, k_drive
        try:
            shape = c.shape
            nb, n = shape
            m = b.shape[1]
            if warm_start is None:
                params = pcold
                start = np.zeros((nb, n + m))
            elif warm_start.shape == (nb, n + m):
                params = pwarm
                start = warm_start
            else:
                raise ValueError('warm start shape')
        except (AttributeError, IndexError, TypeError, ValueError):
            return None if refused is None else refused(H, c, E, b, z_min, z_max, warm_start)
        again = shape == k_shape and m == k_m
        if again:
            buf, drive = k_buf, k_drive
        else:
            buf, out = output_block(nb, n, m)
            drive = _SERIAL[0] if nb < PARALLEL_FROM else _PARALLEL[0]
            if drive is None:
                drive = _driver(nb >= PARALLEL_FROM)
        try:
            drive(H, c, E, b, z_min, z_max, start, params, buf)
        except (TypeError, ValueError, numba.core.errors.NumbaError):
            # numba's dispatch (before any code runs): not float64 arrays of the ndims of
            # signature() (a list, a 2-D H, float32, a non-native byte order, a masked
            # array, ...)
            return None if refused is None else refused(H, c, E, b, z_min, z_max, warm_start)
        if again:
            if nb == 1:          # the status names need writing only when the status changed
                code = k_bytes[-1]
                if code == k_code:
                    return k_result
                k_code = code
            return refresh(k_result, k_out[6])
        result = out if finish is None else finish(*out)
        if refresh is not None:
            k_shape, k_m, k_buf, k_out, k_result, k_drive = shape, m, buf, out, result, drive
            k_bytes = memoryview(buf)
            k_code = k_bytes[-1] if nb == 1 else -1
        return result
    return run


def run_trusted(h, c, e, b, zmin, zmax, warm, options):
    """``run`` for data valid by construction (see ``result.trusted_qp``), fewer copies.

    The arrays must be batched float64 of consistent shapes, ``warm`` None or (B, n + m).
    H is symmetrised and the warm start projected onto Omega inside the kernel, exactly as
    ``trusted_qp`` does, so the results are bitwise those of ``run(trusted_qp(...))``.
    Returns ``(z, y, converged, iterations, residual, network_time, status)``, as
    ``pdnn._run``, or None for data the kernel does not take as they are
    (:func:`trusted_runner`).  The outputs are allocated in Python and filled in place
    (returning arrays from compiled code costs ~0.4 µs each).
    """
    return trusted_runner(options)(h, c, e, b, zmin, zmax, warm)


def run(data, options):
    """Solve the validated (batched) QP data with ``options``; same outputs as ``pdnn._run``."""
    return _runner(options)(data.H, data.c, data.E, data.b, data.z_min, data.z_max,
                            data.warm_start)


def _runner(options):
    """Return the :func:`trusted_runner` of ``options`` (new outputs per solve), kept.

    Kept per options and per :data:`CONSTANTS` object (a runner reads the constants when it
    is made; tests replace them), at most 64.
    """
    key = (options, id(CONSTANTS))
    kept = _RUNNERS.get(key)
    if kept is not None and kept[0] is CONSTANTS:
        return kept[1]
    runner = trusted_runner(options)
    if len(_RUNNERS) >= 64:
        _RUNNERS.clear()
    _RUNNERS[key] = (CONSTANTS, runner)
    return runner


_RUNNERS: dict = {}   # (options, id(CONSTANTS)) -> (CONSTANTS, runner)
