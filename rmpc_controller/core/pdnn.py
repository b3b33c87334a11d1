"""LVI primal-dual neural network (LVI-PDNN) QP solver, numpy only.

The QP

    minimize    1/2 z^T H z + c^T z
    subject to  E z <= b,   z_min <= z <= z_max

is written as the linear variational inequality LVI(M, eta, Omega) of the paper
(eq. 48), with zeta = [z; y],

    M = [[H, -E^T], [E, 0]],   eta = [c; -b],   Omega = {z_min <= z <= z_max} x {y <= 0},

and solved with the digital form of the primal-dual neural network of Zhang & Wang,
eq. (51),

    d zeta / dt = theta (I + M^T) (P_Omega(zeta - (M zeta + eta)) - zeta).

The box bounds of z are part of Omega (they are never rows of E).  The multiplier
sign convention (y <= 0, H z + c - E^T y in the normal cone of the box) is described in
:mod:`rmpc_controller.core.qp_result`.

Discretisation (forward Euler)
------------------------------
With e(zeta) = zeta - P_Omega(zeta - beta (M zeta + eta)) and d = (I + beta M^T) e, one
forward-Euler step of (51) with time step h (applied to the equivalent LVI with
F = beta (M zeta + eta), beta > 0; the solution set does not depend on beta) is

    zeta+ = zeta - alpha d,     alpha = theta * h.

Only the product alpha = theta * h matters; ``theta`` (the paper's network gain) is kept
for faithfulness and ``QPResult.network_time`` reports sum_k h_k = sum_k alpha_k / theta.
As in the continuous network, an Euler iterate may lie slightly outside Omega; the
returned point violates the box and y <= 0 by at most its residual (<= ``tol`` when
converged), because the residual of a coordinate outside its interval is at least its
distance to the interval.  Two step rules are available:

``step='fixed'`` (default)
    Constant step alpha = gamma / L with gamma = 1.9 and
    L = ||I + beta M^T||_2^2 estimated per problem with 20 Lanczos steps (beta = 1 on
    the scaled problem).  Since ||d||^2 <= L ||e||^2, every alpha < 2 / L decreases
    ||zeta - zeta*|| for every solution zeta* (this is the stability limit of the
    Euler scheme); to stay safe if the Lanczos estimate of L is slightly low, the step
    is ``min(gamma / L, gamma ||e||^2 / ||d||^2)``.
``step='adaptive'``
    He's projection-contraction step alpha_k = gamma ||e||^2 / ||d||^2 (gamma = 1.9),
    the largest step for which the same contraction estimate holds, together with a
    self-adaptive beta (He / Liao): with r = beta ||M^T e|| / ||e||, beta is multiplied
    by 1.5 if r < 0.3 and divided by 1.5 if r > 0.7.

Both are provably convergent for a monotone LVI (M + M^T = diag(2 H, 0) is PSD).

Acceleration
------------
``accel='anderson'`` (default) adds safeguarded type-II Anderson extrapolation over the
last ``memory`` Euler steps: the candidate (projected onto Omega) is accepted only if
its residual ||e|| is at most twice the best one seen; otherwise, and whenever the
residual has not improved for 2 * memory iterations, the history is cleared and a plain
Euler step is taken.  The Euler iteration is affine on each active set, where
Anderson extrapolation behaves like GMRES; this cuts iteration counts by a factor of
3 to 10 on the controller-sized QPs.  ``accel='none'`` integrates (51) with the chosen
step rule only (the literal digital PDNN).

Scaling
-------
``scaling='ruiz'`` (default) equilibrates the KKT matrix [[H, E^T], [E, 0]] with 10
Ruiz iterations (variables z = D z~, rows E~ = R E D, as OSQP does), scales the cost by
cs = 1 / max(mean column norm of D H D, ||D c||_inf) (limited to [1e-4, 1e4]) and
multiplies the row scaling by 0.3 (a fixed primal-dual balance that was the best
value on the controller-sized test QPs).  Duals are unscaled as y = R y~ / cs.
``scaling='none'`` integrates the unscaled network.

Stopping test
-------------
The residual ||P_Omega(zeta - (M zeta + eta)) - zeta||_inf of the unscaled problem
(eq. 50) is evaluated at every iterate; a problem stops when it is <= ``tol``.  After
``max_iter`` steps the iterate with the smallest residual is returned with
``converged=False``.

Batches
-------
All inputs may carry a leading batch axis of length B (unbatched arguments are
broadcast).  The problems are iterated together with numpy matmul over the batch,
each with its own step, beta and Anderson history; a problem that meets the stopping
test is recorded and leaves the active batch (the arrays are compacted), so each result
is the one the problem would give alone.

Polishing
---------
``polish=True`` (off by default) adds an active-set finishing step: every
``POLISH_EVERY`` iterations, from iteration 0 (i.e. at the warm start), the active set
predicted by P_Omega(zeta - (M zeta + eta)) is taken (bounds of z, rows with y < 0), the
equality-constrained KKT system on it is solved exactly, and the point is returned if it
meets the stopping test.  If it does not, the active set predicted at the polished point
is taken in turn, up to ``POLISH_NEWTON`` times (a primal-dual active-set method, i.e.
semismooth Newton steps on the network's projection equation
P_Omega(zeta - (M zeta + eta)) = zeta); the chain stops early when the set repeats or its
KKT system is singular, and the network then goes on from its own state, unchanged.  A
first set already tried is not tried again.  With the controller's shifted warm starts the
chain usually ends at the solution at iteration 0, so most solves take no Euler step at
all; the network steps are the globalisation when it does not (the Newton chain alone
can cycle).

Backends
--------
``backend='numpy'`` is this module, the reference.  ``backend='numba'`` is the compiled
kernel :mod:`rmpc_controller.core.pdnn_kernel` (same algorithm and options, one loop per
problem, threads for batches of 64 or more; agreement: see that module).  The default
``'auto'`` (or ``$RMPC_PDNN_BACKEND``) takes the kernel when numba is importable.  The
kernel reads the constants of this module at import and passes them to the compiled code
as an argument (``pdnn_kernel.CONSTANTS``), so its on-disk cache, which numba keys on the
kernel file's content, never holds a stale value of one.

Everything is deterministic; nothing is printed.
"""

import os

import numpy as np

from . import pdnn_constants as C  # noqa: N812
from .pdnn_constants import ACCELERATIONS, SCALINGS, STATUS_NAMES, STEP_RULES
from .qp_result import QPError, QPResult, trusted_qp, validate_qp

__all__ = ['solve_qp', 'trusted_solver', 'get_solver', 'backend_in_use', 'STEP_RULES',
           'ACCELERATIONS', 'SCALINGS', 'BACKENDS']

#: Backends of :func:`solve_qp` (``'auto'``: compiled when importable, else numpy).
BACKENDS = ('auto', 'numba', 'numpy')
#: Environment variable giving the default backend (``auto`` when unset).
BACKEND_ENV = 'RMPC_PDNN_BACKEND'


def get_solver(name):
    """Return the QP solve function called ``name``.

    Parameters
    ----------
    name : str
        ``'pdnn'`` (:func:`solve_qp`) or ``'osqp'``
        (:func:`rmpc_controller.core.osqp_backend.solve_qp_osqp`).

    Returns
    -------
    callable
        ``f(H, c, E, b, z_min, z_max, *, warm_start=None, ...) -> QPResult``.

    Raises
    ------
    ValueError
        For any other name.
    """
    if name == 'pdnn':
        return solve_qp
    if name == 'osqp':
        from .osqp_backend import solve_qp_osqp
        return solve_qp_osqp
    raise ValueError(f"unknown QP solver {name!r}: allowed values are 'pdnn', 'osqp'")


# ----------------------------------------------------------------------------------------
# Scaled problem data and structured products with M
# ----------------------------------------------------------------------------------------


class _Problem:
    """Scaled data of the active problems (leading axis = active batch)."""

    __slots__ = ('n', 'm', 'gt', 'es', 'eta', 'lo', 'hi', 'lo_u', 'hi_u', 'xs', 'fs', 'raw')

    def __init__(self, n, m, gt, es, eta, lo, hi, lo_u, hi_u, xs, fs, raw):
        self.n, self.m = n, m
        self.gt = gt     # (A, n, n + m) = [H~, E~^T]  (so z @ gt = [H~ z, E~ z])
        self.es = es     # (A, m, n) = E~
        self.eta = eta   # (A, k) = [c~; -b~]
        self.lo, self.hi = lo, hi          # scaled Omega bounds (A, k)
        self.lo_u, self.hi_u = lo_u, hi_u  # unscaled Omega bounds (A, k)
        self.xs = xs     # zeta_unscaled = xs * zeta_scaled
        self.fs = fs     # F_scaled = fs * F_unscaled
        self.raw = raw   # unscaled (H, c, E, b) for the certificates

    def take(self, idx):
        return _Problem(self.n, self.m, *(getattr(self, s)[idx] for s in self.__slots__[2:-1]),
                        tuple(a[idx] for a in self.raw))

    def mz(self, zeta):
        """M zeta (scaled), shape (A, k)."""
        n = self.n
        t = np.matmul(zeta[:, None, :n], self.gt)[:, 0, :]
        if self.m:
            t[:, :n] -= np.matmul(zeta[:, None, n:], self.es)[:, 0, :]
        return t

    def mtz(self, e):
        """M^T e (scaled), shape (A, k)."""
        n = self.n
        t = np.matmul(e[:, None, :n], self.gt)[:, 0, :]
        if self.m:
            t[:, :n] += np.matmul(e[:, None, n:], self.es)[:, 0, :]
            t[:, n:] *= -1.0
        return t

    def residual_vector(self, zeta, u):
        """Unscaled P_Omega(zeta - F) - zeta (eq. 50) from scaled zeta and u = M zeta + eta."""
        zu = self.xs * zeta
        return np.minimum(np.maximum(-u / self.fs, self.lo_u - zu), self.hi_u - zu)

    def residual(self, zeta, u):
        """Unscaled stopping residual (eq. 50) from scaled zeta and u = M zeta + eta."""
        # P(x - F) - x = clip(-F, lo - x, hi - x): no cancellation when |x| >> |F|.
        zu = self.xs * zeta
        fu = u / self.fs
        r = np.minimum(np.maximum(-fu, self.lo_u - zu), self.hi_u - zu)
        return np.max(np.abs(r), axis=1)


def _limit(x):
    return np.clip(np.where(x < C.SCALE_MIN, 1.0, x), C.SCALE_MIN, C.SCALE_MAX)


def _ruiz(h, e, iterations):
    """Ruiz equilibration of [[H, E^T], [E, 0]].

    Returns the variable scaling d (B, n) and the row scaling r (B, m).
    """
    nb, n, _ = h.shape
    m = e.shape[1]
    d = np.ones((nb, n))
    r = np.ones((nb, m))
    hs = h.copy()
    es = e.copy()
    for _ in range(iterations):
        cn = np.max(np.abs(hs), axis=1)
        if m:
            cn = np.maximum(cn, np.max(np.abs(es), axis=1))
            dr = 1.0 / np.sqrt(_limit(np.max(np.abs(es), axis=2)))
        dz = 1.0 / np.sqrt(_limit(cn))
        d *= dz
        hs *= dz[:, :, None] * dz[:, None, :]
        if m:
            r *= dr
            es *= dr[:, :, None] * dz[:, None, :]
    return d, r


def _scale(data, scaling):
    """Scaled problem: z = d z~, H~ = cs d H d, c~ = cs d c, E~ = r E d, b~ = r b."""
    h, c, e, b = data.H, data.c, data.E, data.b
    nb, n, m = data.batch_size, data.n, data.m
    if scaling == 'ruiz':
        d, r = _ruiz(h, e, C.RUIZ_ITERATIONS)
        hd = h * d[:, :, None] * d[:, None, :]
        cd = c * d
        hn = np.mean(np.max(np.abs(hd), axis=1), axis=1)
        cn = np.max(np.abs(cd), axis=1)
        cs = 1.0 / _limit(np.maximum(hn, cn))
        r = r * C.DUAL_SCALE
    else:
        d = np.ones((nb, n))
        r = np.ones((nb, m))
        cs = np.ones(nb)
        hd, cd = h, c
    hs = cs[:, None, None] * hd
    es = e * r[:, :, None] * d[:, None, :]
    gt = np.ascontiguousarray(np.concatenate([hs, np.swapaxes(es, 1, 2)], axis=2))
    eta = np.concatenate([cs[:, None] * cd, -r * b], axis=1)
    ninf = np.full((nb, m), -np.inf)
    zero = np.zeros((nb, m))
    lo = np.concatenate([data.z_min / d, ninf], axis=1)
    hi = np.concatenate([data.z_max / d, zero], axis=1)
    lo_u = np.concatenate([data.z_min, ninf], axis=1)
    hi_u = np.concatenate([data.z_max, zero], axis=1)
    xs = np.concatenate([d, r / cs[:, None]], axis=1)
    fs = np.concatenate([cs[:, None] * d, r], axis=1)
    return _Problem(n, m, gt, np.ascontiguousarray(es), eta, lo, hi, lo_u, hi_u, xs, fs,
                    (h, c, e, b))


def _certificates(prob, dzeta):
    """Infeasibility / unboundedness certificate in the change ``dzeta`` of the iterates.

    Returns (A,) int8: 0 none, 2 primal infeasible, 3 unbounded (dual infeasible).  With
    lam = max(-dy, 0) (dy: change of the multipliers, unscaled), the rows are infeasible on
    the box if min over the box of lam^T (E z - b) > 0 (Farkas), to the relative tolerance
    ``C.DETECT_TOL``; with dz the change of z, the QP is unbounded if H dz = 0,
    c^T dz < 0, E dz <= 0 and dz is a recession direction of the box (H to
    ``C.DETECT_TOL_H``).  Diverging iterates of the network point along such certificates
    (Pazy's theorem for nonexpansive maps; Banjac et al., "Infeasibility detection in the
    alternating direction method of multipliers for convex optimization", JOTA 2019).
    """
    n = prob.n
    h, c, e, b = prob.raw
    du = dzeta
    dz, dy = du[:, :n], du[:, n:]
    lo, hi = prob.lo_u[:, :n], prob.hi_u[:, :n]
    flo, fhi = np.isfinite(lo), np.isfinite(hi)
    code = np.zeros(du.shape[0], np.int8)
    if prob.m:
        lam = np.maximum(-dy, 0.0)
        nl = np.max(lam, axis=1)
        g = np.matmul(lam[:, None, :], e)[:, 0, :]
        tg = C.DETECT_TOL * nl * np.max(np.abs(e), axis=(1, 2))
        big = np.abs(g) > tg[:, None]
        needed = np.where(g > 0, flo, fhi)
        term = np.where(g > 0, g * np.where(flo, lo, 0.0), g * np.where(fhi, hi, 0.0))
        term = np.where(big | needed, term, 0.0)
        gap = term.sum(axis=1) - np.einsum('bi,bi->b', lam, b)
        scale = nl * np.maximum(1.0, np.max(np.abs(b), axis=1))
        infeas = (nl > 0) & np.all(~big | needed, axis=1) & (gap > C.DETECT_TOL * scale)
        code[infeas] = 2
    # the candidate direction, projected onto the null space of H (eigenvalues <=
    # C.DETECT_TOL_H * the largest): a strictly convex QP has none and is never unbounded
    lam_h, vec = np.linalg.eigh(h)
    null = lam_h <= C.DETECT_TOL_H * np.maximum(lam_h[:, -1:], 0.0)
    vn = vec * null[:, None, :]
    dz = np.matmul(vn, np.matmul(np.swapaxes(vn, 1, 2), dz[:, :, None]))[:, :, 0]
    nz = np.max(np.abs(dz), axis=1)
    tz = C.DETECT_TOL * nz
    ok = np.any(null, axis=1)
    ok &= np.einsum('bi,bi->b', c, dz) < -tz * np.max(np.abs(c), axis=1)
    if prob.m:
        ed = np.matmul(e, dz[:, :, None])[:, :, 0]
        ok &= np.all(ed <= (tz * np.max(np.abs(e), axis=(1, 2)))[:, None], axis=1)
    ok &= np.all(~flo | (dz >= -tz[:, None]), axis=1) & np.all(~fhi | (dz <= tz[:, None]),
                                                                axis=1)
    code[(code == 0) & (nz > 0) & ok] = 3
    return code


def _norm_sq(x):
    return np.einsum('bi,bi->b', x, x)


def _lanczos_norm_sq(prob, beta):
    """Estimate of L = ||I + beta M^T||_2^2 per problem, shape (A,).

    ``C.LANCZOS_STEPS`` Lanczos steps on the symmetric matrix (I + beta M^T)(I + beta M)
    from a fixed start vector; the largest Ritz value (a lower bound of L, accurate to
    ~1e-6 relative on the test QPs) is multiplied by ``1 + C.LANCZOS_MARGIN``.
    """
    na, k = prob.eta.shape
    steps = min(C.LANCZOS_STEPS, k)
    q = np.broadcast_to(1.0 + 0.5 * np.sin(1.0 + 7.0 * np.arange(k)), (na, k)).copy()
    q /= np.sqrt(_norm_sq(q))[:, None]
    q_prev = np.zeros((na, k))
    b_prev = np.zeros(na)
    tri = np.zeros((na, steps, steps))
    bcol = beta[:, None]
    for j in range(steps):
        w = q + bcol * prob.mz(q)
        w = w + bcol * prob.mtz(w)
        a = np.einsum('bi,bi->b', q, w)
        w = w - a[:, None] * q - b_prev[:, None] * q_prev
        bj = np.sqrt(_norm_sq(w))
        tri[:, j, j] = a
        if j + 1 < steps:
            tri[:, j, j + 1] = bj
            tri[:, j + 1, j] = bj
        alive = bj > 1e-12 * np.maximum(1.0, np.abs(a))
        q_prev = q
        b_prev = np.where(alive, bj, 0.0)
        q = np.where(alive[:, None], w / np.where(alive, bj, 1.0)[:, None], 0.0)
    ritz = np.linalg.eigvalsh(tri)[:, -1]
    return np.maximum(ritz, 1.0) * (1.0 + C.LANCZOS_MARGIN)


# ----------------------------------------------------------------------------------------
# Public solver
# ----------------------------------------------------------------------------------------


def _check_options(theta, step, tol, max_iter, scaling, accel, memory):
    if not (isinstance(theta, (int, float, np.floating, np.integer)) and np.isfinite(theta)
            and theta > 0):
        raise QPError(f'theta must be a positive finite number, got {theta!r}')
    if step not in STEP_RULES:
        raise QPError(f'step must be one of {STEP_RULES}, got {step!r}')
    if not (isinstance(tol, (int, float, np.floating, np.integer)) and np.isfinite(tol)
            and tol > 0):
        raise QPError(f'tol must be a positive finite number, got {tol!r}')
    if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 0:
        raise QPError(f'max_iter must be an integer >= 0, got {max_iter!r}')
    if scaling not in SCALINGS:
        raise QPError(f'scaling must be one of {SCALINGS}, got {scaling!r}')
    if accel not in ACCELERATIONS:
        raise QPError(f'accel must be one of {ACCELERATIONS}, got {accel!r}')
    if isinstance(memory, bool) or not isinstance(memory, (int, np.integer)) or memory < 1:
        raise QPError(f'memory must be an integer >= 1, got {memory!r}')


def solve_qp(H, c, E, b, z_min, z_max, *, warm_start=None, theta=0.1, step='switch',  # noqa: N803
             tol=1e-9, max_iter=20000, scaling='ruiz', accel='anderson', memory=10,
             polish=True, backend=None, check=True):
    """Solve a convex QP (or a batch of them) with the LVI primal-dual neural network.

    Minimises ``1/2 z^T H z + c^T z`` subject to ``E z <= b`` and ``z_min <= z <= z_max``
    by integrating the PDNN of eq. (51) with forward Euler (see the module docstring for
    the step rules, the scaling and the acceleration).

    Parameters
    ----------
    H : array_like, shape (n, n) or (B, n, n)
        Symmetric positive semidefinite Hessian.
    c : array_like, shape (n,) or (B, n)
        Linear cost.
    E : array_like, shape (m, n) or (B, m, n), or None
        Inequality rows (m may be 0; None means m = 0).
    b : array_like, shape (m,) or (B, m), or None
        Right-hand side of ``E z <= b``.
    z_min, z_max : array_like, shape (n,) or (B, n), scalar, or None
        Box bounds, may contain -inf / +inf.
    warm_start : array_like, shape (n,), (n + m,), (B, n) or (B, n + m), optional
        Initial z (duals start at 0) or initial zeta = [z, y] (e.g. a previous
        ``QPResult.zeta``, shifted by the caller); it is projected onto Omega.  Default:
        zeta = 0 projected onto Omega.
    theta : float, default 0.1
        Network gain of eq. (51).  Only ``theta * h`` enters the iteration (h: Euler
        time step), so theta only changes ``QPResult.network_time``.
    step : {'fixed', 'adaptive'}, default 'fixed'
        Euler step rule: constant step below the stability limit, or He's adaptive
        projection-contraction step with self-adaptive beta.
    tol : float, default 1e-9
        Stopping tolerance on the unscaled residual of eq. (50) (infinity norm).
    max_iter : int, default 20000
        Iteration cap; problems that hit it return their best iterate with
        ``converged=False``.
    scaling : {'ruiz', 'none'}, default 'ruiz'
        Diagonal equilibration of the QP (Ruiz on the KKT matrix, cost scaling).
    accel : {'anderson', 'none'}, default 'anderson'
        Safeguarded Anderson extrapolation of the Euler iterates, or none.
    memory : int, default 10
        Anderson memory (number of stored differences).
    polish : bool, default True
        Active-set polishing: every ``C.POLISH_EVERY`` iterations (from iteration 0, i.e.
        at the warm start) the active set predicted by P_Omega(zeta - (M zeta + eta)) is
        taken, the equality-constrained KKT system on it is solved exactly and the point
        is returned if it meets the stopping test; else up to ``C.POLISH_NEWTON`` further
        sets, each predicted at the previous polished point, are tried (see "Polishing"
        above), and then the iteration goes on from the network state, unchanged.  On by
        default (the network alone, ``polish=False``, converges too but needs far more
        steps on ill-conditioned or many-row QPs, and its tolerance-limited answer is
        only cond(H) * tol accurate).
    backend : {'auto', 'numba', 'numpy'} or None, default None
        ``'numpy'``: this module (the reference); ``'numba'``: the compiled kernel of
        :mod:`rmpc_controller.core.pdnn_kernel` (same algorithm, results equal to
        rounding; a ``QPError`` if numba is not importable); ``'auto'``: the kernel when
        numba is importable, else numpy.  None: ``$RMPC_PDNN_BACKEND`` or ``'auto'``.
    check : bool, default True
        Validate the data (:func:`~rmpc_controller.core.qp_result.validate_qp`).  False
        is for callers whose QPs are valid by construction and already batched float64
        (the controller): the checks are skipped, the results are the same
        (:func:`~rmpc_controller.core.qp_result.trusted_qp`); unbatched data (``c`` not 2-D)
        is checked all the same.

    Returns
    -------
    QPResult
        ``z`` (n,) / (B, n), ``y`` (m,) / (B, m) with y <= 0 (``H z + c - E^T y`` in the
        normal cone of the box), ``converged``, ``iterations``, ``residual``,
        ``network_time``, ``solver='pdnn'``.  Batched inputs give (B,) arrays for the
        per-problem fields.

    Raises
    ------
    QPError
        Invalid data or option values (a ``ValueError``).
    TypeError
        Unknown keyword arguments.
    """
    key = (type(theta), theta, type(step), step, type(tol), tol, type(max_iter), max_iter,
           type(scaling), scaling, type(accel), accel, type(memory), memory)
    try:
        known = key in _CHECKED_OPTIONS
    except TypeError:   # an unhashable option value: _check_options rejects it
        known = False
    if not known:
        _check_options(theta, step, tol, max_iter, scaling, accel, memory)
        if len(_CHECKED_OPTIONS) < 64:
            _CHECKED_OPTIONS.add(key)
    kernel = _backend(backend)
    if not check and kernel is not None and _kernel_ready(H, c, E, b, z_min, z_max,
                                                          warm_start):
        # the controller's path: data valid by construction, straight into the kernel
        return _batched_result(*kernel.run_trusted(
            H, c, E, b, z_min, z_max, warm_start, theta=theta, step=step, tol=tol,
            max_iter=max_iter, scaling=scaling, accel=accel == 'anderson', memory=memory,
            polish=polish))
    if check or np.ndim(c) != 2:     # unbatched data is outside trusted_qp's contract
        data = validate_qp(H, c, E, b, z_min, z_max, warm_start)
    else:
        data = trusted_qp(H, c, E, b, z_min, z_max, warm_start)
    opts = dict(theta=float(theta), step=step, tol=float(tol), max_iter=int(max_iter),
                scaling=scaling, accel=accel == 'anderson', memory=int(memory),
                polish=bool(polish))
    if kernel is not None:
        out = kernel.run(data, **opts)
    else:
        with np.errstate(all='ignore'):
            out = _run(data, **opts)
    return _make_result(data, *out)


def trusted_solver(*, theta=0.1, step='switch', tol=1e-9, max_iter=20000, scaling='ruiz',
                   accel='anderson', memory=10, polish=True, backend=None):
    """Return ``solve(H, c, E, b, z_min, z_max, warm_start=None) -> QPResult`` (options bound).

    The same as ``solve_qp(..., check=False)`` with these options, which are checked once,
    here (the error is a :class:`QPError`), and the backend chosen once: for a caller that
    solves QPs valid by construction one after the other (the controller).  Batched float64
    arrays with a warm start None or (B, n + m) go straight into the compiled kernel; any
    other data take ``solve_qp(..., check=False)``.  Results are bitwise those of
    ``solve_qp``.
    """
    _check_options(theta, step, tol, max_iter, scaling, accel, memory)
    options = dict(theta=theta, step=step, tol=tol, max_iter=max_iter, scaling=scaling,
                   accel=accel, memory=memory, polish=polish,
                   backend=backend_in_use(backend))
    kernel = _backend(options['backend'])
    run = None if kernel is None else kernel.trusted_runner(
        theta=theta, step=step, tol=tol, max_iter=max_iter, scaling=scaling,
        accel=accel == 'anderson', memory=memory, polish=polish)

    def solve(H, c, E, b, z_min, z_max, warm_start=None):  # noqa: N803
        if run is None or not _kernel_ready(H, c, E, b, z_min, z_max, warm_start):
            return solve_qp(H, c, E, b, z_min, z_max, warm_start=warm_start, check=False,
                            **options)
        return _batched_result(*run(H, c, E, b, z_min, z_max, warm_start))
    return solve


def _kernel_ready(*arrays):
    """Tell whether trusted data can go to the kernel as they are.

    True for batched float64 arrays with a warm start of shape (B, n + m) or None; otherwise
    ``trusted_qp`` converts them first.
    """
    *data, warm = arrays
    for a, ndim in zip(data, _BATCHED_NDIM):    # batched float64 ndarrays
        if type(a) is not np.ndarray or a.ndim != ndim or \
                (a.dtype is not _F64 and a.dtype != _F64):   # (an unpickled dtype: equal)
            return False
    if warm is None:
        return True
    c, b = data[1], data[3]
    return (type(warm) is np.ndarray and (warm.dtype is _F64 or warm.dtype == _F64) and
            warm.shape == (c.shape[0], c.shape[1] + b.shape[1]))


_BATCHED_NDIM = (3, 2, 3, 2, 2, 2)   # H, c, E, b, z_min, z_max


_F64 = np.dtype(np.float64)


def _backend(name):
    """Compiled kernel for ``name`` (None: use the numpy reference)."""
    if name is None:
        name = os.environ.get(BACKEND_ENV) or 'auto'
    if name not in BACKENDS:
        raise QPError(f'backend must be one of {BACKENDS}, got {name!r}')
    if name == 'numpy':
        return None
    global _KERNEL, _KERNEL_ERROR
    if _KERNEL is None and _KERNEL_ERROR is None:
        try:
            from . import pdnn_kernel
            _KERNEL = pdnn_kernel
        except ImportError as exc:    # numba is optional
            _KERNEL_ERROR = exc
    if _KERNEL is None and name == 'numba':
        raise QPError(f'backend numba is not available ({_KERNEL_ERROR})')
    return _KERNEL


_KERNEL = None
_KERNEL_ERROR = None
_CHECKED_OPTIONS: set = set()   # option tuples that passed _check_options


def backend_in_use(backend=None):
    """Name of the backend ``solve_qp(..., backend=backend)`` runs: 'numba' or 'numpy'."""
    return 'numpy' if _backend(backend) is None else 'numba'


def _make_result(data, z, y, converged, iterations, residual, network_time, status):
    if not data.batched:
        return QPResult(z=z[0], y=y[0], converged=bool(converged[0]),
                        iterations=int(iterations[0]), residual=float(residual[0]),
                        solver='pdnn', network_time=float(network_time[0]),
                        status=STATUS_NAMES[int(status[0])])
    return _batched_result(z, y, converged, iterations, residual, network_time, status)


_STATUS_ARRAY = np.array(STATUS_NAMES)


def _batched_result(z, y, converged, iterations, residual, network_time, status):
    return QPResult(z=z, y=y, converged=converged, iterations=iterations,
                    residual=residual, solver='pdnn', network_time=network_time,
                    status=_STATUS_ARRAY[status])


def _run(data, *, theta, step, tol, max_iter, scaling, accel, memory, polish=False):
    nb, n, m = data.batch_size, data.n, data.m
    k = n + m
    prob = _scale(data, scaling)
    maximum, minimum, where = np.maximum, np.minimum, np.where

    # Initial point, projected onto Omega (in scaled coordinates).
    if data.warm_start is None:
        zeta = np.zeros((nb, k))
    else:
        zeta = data.warm_start / prob.xs
    zeta = minimum(maximum(zeta, prob.lo), prob.hi)

    beta = np.ones(nb)
    adp = np.full(nb, step == 'adaptive')        # problems on the adaptive rule
    switch = step == 'switch'
    alpha_fix = None if step == 'adaptive' else C.GAMMA / _lanczos_norm_sq(prob, beta)
    chk_res = np.full(nb, np.inf)                 # best residual at the last switch check
    plain = np.zeros(nb, dtype=bool)              # problems that left Anderson acceleration
    z_ref = zeta.copy()                           # iterate at the last certificate check

    # Outputs (unscaled), indexed by the original problem number.
    z_out = np.zeros((nb, n))
    y_out = np.zeros((nb, m))
    conv_out = np.zeros(nb, dtype=bool)
    it_out = np.zeros(nb, dtype=np.int64)
    res_out = np.full(nb, np.inf)
    time_out = np.zeros(nb)
    status_out = np.zeros(nb, dtype=np.int8)

    # State of the active problems.
    ids = np.arange(nb)
    u = prob.mz(zeta) + prob.eta
    best_zeta = zeta.copy()
    best_res = np.full(nb, np.inf)
    ntime = np.zeros(nb)
    done = np.zeros(nb, dtype=bool)
    if accel:
        s_hist = np.zeros((nb, memory, k))   # columns dzeta_j + df_j
        f_hist = np.zeros((nb, memory, k))   # columns df_j
        gram = np.zeros((nb, memory, memory))
        cnt = np.zeros(nb, dtype=np.int64)
        pos = np.zeros(nb, dtype=np.int64)
        has_prev = np.zeros(nb, dtype=bool)
        z_prev = np.zeros((nb, k))
        f_prev = np.zeros((nb, k))
        e_best = np.full(nb, np.inf)
        since = np.zeros(nb, dtype=np.int64)
        window = 2 * memory
        cols = np.arange(memory)
        eye = np.eye(memory)

    if polish:
        last_act = np.full((nb, k), 2, dtype=np.int8)

    it = 0
    while True:
        lo, hi = prob.lo, prob.hi
        # ---- stopping test at the current iterate -------------------------------------
        res = prob.residual(zeta, u)
        res = where(res == res, res, np.inf)          # NaN -> inf (never the best)
        better = res < best_res
        best_res = where(better, res, best_res)
        best_zeta = where(better[:, None], zeta, best_zeta)
        fin = (res <= tol) & ~done
        last = it >= max_iter
        if last:
            fin = ~done
        if fin.any():
            idx = np.flatnonzero(fin)
            ok = res[idx] <= tol
            src = where(ok[:, None], zeta[idx], best_zeta[idx])
            res_f = where(ok, res[idx], best_res[idx])
            for j in np.flatnonzero(ok) if polish else ():   # polish the network's solution
                zp, rp = _polish_chain(prob, idx[j], zeta[idx[j]], u[idx[j]], tol, None)
                if rp <= res_f[j]:
                    src[j], res_f[j] = zp, rp
            zu = src * prob.xs[idx]
            oid = ids[idx]
            z_out[oid] = zu[:, :n]
            y_out[oid] = zu[:, n:]
            conv_out[oid] = ok
            status_out[oid] = ok
            res_out[oid] = res_f
            it_out[oid] = it
            time_out[oid] = ntime[idx] / theta
            done |= fin
        if polish and not last and it % C.POLISH_EVERY == 0:
            for a in np.flatnonzero(~done):
                zp, rp = _polish_chain(prob, a, zeta[a], u[a], tol, last_act)
                if rp <= tol:
                    zu = zp * prob.xs[a]
                    oid = ids[a]
                    z_out[oid], y_out[oid] = zu[:n], zu[n:]
                    conv_out[oid], res_out[oid], it_out[oid] = True, rp, it
                    status_out[oid] = 1
                    time_out[oid] = ntime[a] / theta
                    done[a] = True
        if not last and it and it % C.DETECT_EVERY == 0:
            live = np.flatnonzero(~done)
            one = prob.take(live)
            code = _certificates(one, one.residual_vector(zeta[live], u[live]))
            code = where(code > 0, code, _certificates(one, (zeta[live] - z_ref[live]) * one.xs))
            z_ref = zeta.copy()
            for a, cd in zip(live[code > 0], code[code > 0]):
                zu = best_zeta[a] * prob.xs[a]
                oid = ids[a]
                z_out[oid], y_out[oid] = zu[:n], zu[n:]
                res_out[oid], it_out[oid], status_out[oid] = best_res[a], it, cd
                time_out[oid] = ntime[a] / theta
                done[a] = True
        if last or done.all():
            break
        ndone = int(np.count_nonzero(done))
        if ndone and ndone >= max(1, C.COMPACT_FRACTION * done.size):
            keep = np.flatnonzero(~done)
            ids, prob, zeta, u, beta = ids[keep], prob.take(keep), zeta[keep], u[keep], beta[keep]
            adp, chk_res, z_ref, plain = adp[keep], chk_res[keep], z_ref[keep], plain[keep]
            best_zeta, best_res, ntime = best_zeta[keep], best_res[keep], ntime[keep]
            done = done[keep]
            lo, hi = prob.lo, prob.hi
            if alpha_fix is not None:
                alpha_fix = alpha_fix[keep]
            if polish:
                last_act = last_act[keep]
            if accel:
                s_hist, f_hist, gram = s_hist[keep], f_hist[keep], gram[keep]
                cnt, pos = cnt[keep], pos[keep]
                has_prev, z_prev, f_prev = has_prev[keep], z_prev[keep], f_prev[keep]
                e_best, since = e_best[keep], since[keep]
        if switch and it and it % C.SWITCH_WINDOW == 0:
            stall = best_res > C.SWITCH_PROGRESS * chk_res
            chk_res = best_res.copy()
            restart = stall & adp & ~plain      # third phase: restart at the best iterate
            if restart.any():
                plain = plain | restart
                zeta[restart] = best_zeta[restart]
                rr = np.flatnonzero(restart)
                u[rr] = prob.take(rr).mz(zeta[rr]) + prob.eta[rr]
            stall = stall & ~adp
            if stall.any():
                adp = adp | stall
                if accel:
                    cnt, pos = where(stall, 0, cnt), where(stall, 0, pos)
                    has_prev = has_prev & ~stall
                    e_best, since = where(stall, np.inf, e_best), where(stall, 0, since)
        it += 1

        # ---- one Euler step of (51): zeta+ = zeta - alpha (I + beta M^T) e ----------------
        bcol = beta[:, None]
        e = minimum(maximum(bcol * u, zeta - hi), zeta - lo)   # zeta - P(zeta - beta u)
        ee = _norm_sq(e)
        v = prob.mtz(e)
        d = e + bcol * v
        dd = _norm_sq(d)
        pos_d = dd > 0.0
        pc = where(pos_d, C.GAMMA * ee / where(pos_d, dd, 1.0), 0.0)
        alpha = pc if alpha_fix is None else where(adp, pc, minimum(alpha_fix, pc))
        ntime += alpha
        f = -alpha[:, None] * d
        g = zeta + f

        adaptive = adp.any()
        if adaptive:
            r = beta * np.sqrt(_norm_sq(v) / where(ee > 0.0, ee, 1.0))
            new_beta = where(r < C.BETA_LOW, beta * C.BETA_FACTOR,
                             where(r > C.BETA_HIGH, beta / C.BETA_FACTOR, beta))
            new_beta = where(adp & ~plain,
                             minimum(maximum(new_beta, C.BETA_MIN), C.BETA_MAX), beta)
        if not accel:
            zeta = g
            u = prob.mz(zeta) + prob.eta
            if adaptive:
                beta = new_beta
            continue

        # ---- Anderson extrapolation (type II, safeguarded) ---------------------------------
        ne = np.sqrt(ee)
        improved = ne < e_best
        e_best = where(improved, ne, e_best)
        since = where(improved, 0, since + 1)
        stall = since >= window
        if stall.any():
            since = where(stall, 0, since)
            cnt = where(stall, 0, cnt)
            pos = where(stall, 0, pos)
            has_prev = has_prev & ~stall
        if has_prev.any():
            ii = np.flatnonzero(has_prev)
            p = pos[ii]
            df = f[ii] - f_prev[ii]
            s_hist[ii, p] = (zeta[ii] - z_prev[ii]) + df
            f_hist[ii, p] = df
            gnew = np.matmul(f_hist[ii], df[:, :, None])[:, :, 0]
            gram[ii, p, :] = gnew
            gram[ii, :, p] = gnew
            cnt[ii] = minimum(cnt[ii] + 1, memory)
            pos[ii] = (p + 1) % memory
        z_prev = zeta
        f_prev = f
        has_prev = np.ones(zeta.shape[0], dtype=bool)
        attempt = (cnt > 0) & ~plain
        if attempt.any():
            valid = cols[None, :] < cnt[:, None]
            gv = where(valid[:, :, None] & valid[:, None, :], gram, 0.0)
            lam = C.AA_REGULARIZATION * np.trace(gv, axis1=1, axis2=2) + 1e-300
            gv += where(valid, lam[:, None], 1.0)[:, :, None] * eye
            rhs = where(valid, np.matmul(f_hist, f[:, :, None])[:, :, 0], 0.0)
            gam = np.linalg.solve(gv, rhs[:, :, None])
            corr = np.matmul(np.swapaxes(gam, 1, 2), s_hist)[:, 0, :]
            cand = minimum(maximum(g - corr, lo), hi)
            cand = where(attempt[:, None], cand, g)
        else:
            cand = g
        u_c = prob.mz(cand) + prob.eta
        e_c = minimum(maximum(bcol * u_c, cand - hi), cand - lo)
        nc = np.sqrt(_norm_sq(e_c))                   # NaN if cand is not finite
        jump = np.max(np.abs(cand - zeta), axis=1)
        accept = attempt & (nc <= C.AA_SAFEGUARD * e_best) & \
            (jump <= C.AA_STEP_LIMIT * maximum(1.0, np.max(np.abs(zeta), axis=1)))
        reject = attempt & ~accept
        zeta = cand
        u = u_c
        if reject.any():
            rr = np.flatnonzero(reject)
            zeta[rr] = g[rr]
            u[rr] = prob.take(rr).mz(g[rr]) + prob.eta[rr]
            cnt[rr] = 0
            pos[rr] = 0
            has_prev[rr] = False
        if adaptive:
            changed = new_beta != beta
            beta = new_beta
            if changed.any():
                cnt = where(changed, 0, cnt)
                pos = where(changed, 0, pos)
                has_prev = has_prev & ~changed
                e_best = where(changed, np.inf, e_best)

    return z_out, y_out, conv_out, it_out, res_out, time_out, status_out


def _polish_chain(prob, a, zeta, u, tol, last_act):
    """Polish problem ``a`` from (zeta, u) and follow the chain of active-set updates.

    Returns (scaled polished zeta, its residual), (None, inf) if there is none.  With
    ``last_act`` (the sets tried first, per problem) a first set tried before is skipped.
    """
    zp, act = _polish_one(prob, a, zeta, u)
    if zp is None:
        return None, np.inf
    if last_act is not None:
        if np.array_equal(act, last_act[a]):
            return None, np.inf
        last_act[a] = act
    one = prob.take([a])
    up = one.mz(zp[None])[0] + one.eta[0]
    rp = one.residual(zp[None], up[None])[0]
    for _ in range(C.POLISH_NEWTON):   # active-set updates from the polished point
        if rp <= tol:
            break
        zn, act_n = _polish_one(prob, a, zp, up)
        if zn is None or np.array_equal(act_n, act):
            break
        zp, act = zn, act_n
        up = one.mz(zp[None])[0] + one.eta[0]
        rp = one.residual(zp[None], up[None])[0]
    return zp, rp


def _release_bounds(es, eta, lo, hi, act, n):
    """Free the bound-fixed variables of a predicted active row that they violate (in place).

    A row whose part on the free variables is zero (relative threshold
    ``C.POLISH_INDEPENDENT``) cannot be made active by the free variables; if the bound
    values of its fixed variables violate it (E_i z > b_i), the predicted bounds contradict
    the predicted row, so the row is kept and its fixed variables are released.  This is
    the case of a box bound just beyond a row that ends at almost the same value: the
    network's iterate sits on the box while the solution lies on the row (rows are taken
    in index order; the sets are the same in both backends).
    """
    tol = C.POLISH_INDEPENDENT
    for i in np.flatnonzero(act[n:]):
        row = es[i]
        fixed = act[:n] != 0
        free_part = row * ~fixed
        if np.sqrt(free_part @ free_part) > tol * np.sqrt(row @ row):
            continue
        zf = np.where(act[:n] < 0, lo[:n], np.where(act[:n] > 0, hi[:n], 0.0))
        if row @ zf + eta[n + i] > tol * max(1.0, abs(eta[n + i])):
            act[:n][fixed & (row != 0.0)] = 0


def _independent_rows(es, act, w, n):
    """Keep a linearly independent subset of the predicted active rows (in place).

    The rows are taken in the order of w = y - (E z - b) (most strongly active first) and
    kept when their part on the free variables is independent of the rows kept before
    (modified Gram-Schmidt, relative threshold ``C.POLISH_INDEPENDENT``): with more predicted
    rows than free variables, or dependent ones (a degenerate vertex, LICQ fails), the
    reduced KKT system would be singular.
    """
    free = act[:n] == 0
    basis = []
    for i in np.argsort(w[n:], kind='stable'):
        if not act[n + i]:
            continue
        v = es[i] * free
        nv = np.sqrt(v @ v)
        for q in basis:
            v = v - (q @ v) * q
        nr = np.sqrt(v @ v)
        if nr > C.POLISH_INDEPENDENT * nv and nr > 0.0:
            basis.append(v / nr)
        else:
            act[n + i] = 0


def _polish_one(prob, a, zeta, u):
    """Exact KKT point of problem ``a`` on the active set predicted by P(zeta - u).

    Returns (scaled zeta or None if the reduced system is singular, act) with act (k,)
    int8: -1 / +1 z at its lower / upper bound, 0 free z or inactive row, 1 active row.
    """
    n, m = prob.n, prob.m
    lo, hi = prob.lo[a], prob.hi[a]
    w = zeta - u
    act = np.zeros(n + m, dtype=np.int8)
    act[:n] = np.where(w[:n] < lo[:n], -1, np.where(w[:n] > hi[:n], 1, 0))
    act[n:] = w[n:] < 0.0
    hs = prob.gt[a][:, :n]
    es = prob.es[a]
    eta = prob.eta[a]
    _release_bounds(es, eta, lo, hi, act, n)
    _independent_rows(es, act, w, n)
    out = np.zeros(n + m)
    out[:n] = np.where(act[:n] < 0, lo[:n], np.where(act[:n] > 0, hi[:n], 0.0))
    free = act[:n] == 0
    rows = act[n:] != 0
    nf, na = int(free.sum()), int(rows.sum())
    if nf + na == 0:
        return out, act
    if na > nf:     # more active rows than free variables: the KKT matrix is singular
        return None, act
    zfix = np.where(free, 0.0, out[:n])
    kkt = np.zeros((nf + na, nf + na))
    kkt[:nf, :nf] = hs[np.ix_(free, free)]
    kkt[:nf, nf:] = -es[np.ix_(rows, free)].T
    kkt[nf:, :nf] = es[np.ix_(rows, free)]
    rhs = np.concatenate([-eta[:n][free] - hs[free] @ zfix, -eta[n:][rows] - es[rows] @ zfix])
    piv = np.abs(np.linalg.qr(kkt, mode='r').diagonal()) if nf + na else np.ones(0)
    if not np.all(piv > C.POLISH_PIVOT * np.max(np.abs(kkt))):
        return None, act
    sol = np.linalg.solve(kkt, rhs)
    if not np.all(np.isfinite(sol)):
        return None, act
    out[:n][free] = sol[:nf]
    out[n:][rows] = sol[nf:]
    return out, act
