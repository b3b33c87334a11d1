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
:mod:`rmpc_controller.core.solver.result`.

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
distance to the interval.  The step rules (``step='switch'``, the default, starts with the
fixed rule and switches, see below):

``step='fixed'``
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
``scaling='ruiz'`` (default) equilibrates the KKT matrix [[H, E^T], [E, 0]] with
``tuning.RUIZ_ITERATIONS`` (4) Ruiz iterations (variables z = D z~, rows E~ = R E D, as OSQP
does), scales the cost by cs = 1 / max(mean column norm of D H D, ||D c||_inf) (limited to
[1e-4, 1e4]) and multiplies the row scaling by 0.3 (a fixed primal-dual balance that was the
best value on the controller-sized test QPs). Duals are unscaled as y = R y~ / cs.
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

Elimination
-----------
``eliminate='auto'`` (the default; on when ``polish`` is off) runs the network on what is
left once the *separable* variables (in no row of E, H_jj > 0, coupled in H to no other
such variable: paper mode's disturbances) are minimised exactly, each a clip, and the rows
inactive at the start are left out: :mod:`~rmpc_controller.core.solver.elimination`.  The
network then solves one QP per saturation pattern of those variables (the Schur complement
of the free ones), and a solve ends on the full problem's stopping test.  Both backends run
it (the same loops, compiled by the kernel); QPs without such variables go to the network
as they are.  In a batch the problems share the rounds, so a batched solve agrees with
single ones to the tolerance rather than bitwise.

Polishing
---------
``polish=True`` (the default) adds an active-set finishing step: every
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
can cycle).  With a warm start the first chain runs on the unscaled QP, before the scaling
(phase ``warm_polish``): where the warm start's active set is right the scaling is never
computed.  Its point is taken only if it is an exact KKT point of its set (residual at most
``FINISH_EXACT`` max(1, |zeta|)) as well as meeting the stopping test; otherwise the solve
starts as it would without it (the residual of the stopping test is unscaled, so the test
means the same on both).

Finisher (with ``polish=True``)
-------------------------------
The dual active-set method of Goldfarb & Idnani (Math. Programming 27, 1983;
:mod:`rmpc_controller.core.solver.dual_active_set`, one implementation that the kernel compiles)
is the safeguard of the network where its own safeguards are slow: (i) at the first stall
with ``step='switch'`` (the best residual has not halved in ``FINISH_WINDOW`` = 200 steps; the
step-rule switch has its own, longer window) and (ii) when
an answer meets ``tol`` but is no exact KKT point of an active set (residual above
``FINISH_EXACT`` max(1, |zeta|): with an ill-conditioned H such a point can lie 1e-4 from
the solution).  It runs once per solve on the scaled QP (the box bounds as rows), with
H + ``FINISH_REG`` max|H| I if H is only semidefinite.  Its point is taken only if it (or
its polish) meets the stopping test and, in case (ii), has a smaller residual; if the
constraints are infeasible its Farkas multipliers, and if H is semidefinite and the
regularised QP's minimiser is not the QP's solution the minimum-norm direction of unbounded
descent (d = N w in the null space N of H, with c^T d <= -1, E d <= 0 and d in the recession
cone of the box: a strictly convex QP in w, solved by the same routine;
``dual_active_set.recession``), must pass the certificate test of ``detect_phase`` before
``QPResult.status`` says 'infeasible' / 'unbounded'.  Otherwise the network goes on.
``polish=False`` (the paper's network alone) never runs it.

Phases and backends
-------------------
One solve is the same sequence of named phases in both backends
(:data:`~rmpc_controller.core.solver.tuning.PHASES`): ``warm_polish`` (with polishing and a warm
start, the warm start's active set polished on the unscaled QP: a problem it solves ends there),
``scale``, ``initial_point``, then per iteration ``track_best`` (residual, best iterate),
``stopping_test`` (with the final polish), ``polish_phase``, ``detect_phase`` (certificates),
``switch_phase`` (the step-rule switch), ``finish_phase`` (the finisher at the first stall),
``euler_step``, ``beta_update``, and either ``plain_step`` (``accel='none'``) or
``anderson_record``, ``anderson_candidate``, ``anderson_accept`` and ``beta_commit``. The options
of a solve are one frozen :class:`~rmpc_controller.core.solver.tuning.PdnnOptions` passed down to
both (:func:`solve_qp` and :func:`trusted_solver` take it as ``options``; None: its defaults).
``backend='numpy'`` is this module, the reference: the phases run on the whole active batch
(``_State``; finished problems are compacted away).
``backend='numba'`` is the compiled kernel :mod:`~.numba_kernel`: the same
phases (same names, without the leading underscore) on one problem at a time, its state in
vectors whose positions have the same names (``_State.best_residual`` is
``sc[S_BEST_RESIDUAL]``, ``_State.zeta`` is ``vs[V_ZETA]``, ...), threads for batches of 64
or more.  test_pdnn feeds both the same state phase by phase.  The default ``'auto'`` (or
``$RMPC_PDNN_BACKEND``) takes the kernel when numba is importable.  The constants live in
:mod:`~rmpc_controller.core.solver.tuning`; the kernel gets them as an argument
(``numba_kernel.CONSTANTS``), so its on-disk cache, which numba keys on the kernel file's
content, never holds a stale value of one.  This module imports the kernel only lazily, by
name, and the kernel never imports this module.

Everything is deterministic; nothing is printed.
"""

import os

import numpy as np

from . import dual_active_set as finisher
from . import elimination, tuning
from .dual_active_set import DAS_FAILED, DAS_SOLVED
from .result import QPError, ValidatedQP, solver_result, trusted_qp, validate_qp
from .tuning import ACCELERATIONS, SCALINGS, STATUS_NAMES, STEP_RULES, PdnnOptions

__all__ = ['solve_qp', 'trusted_solver', 'get_solver', 'backend_in_use', 'PdnnOptions',
           'DEFAULT_OPTIONS', 'STEP_RULES', 'ACCELERATIONS', 'SCALINGS', 'BACKENDS']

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
        (:func:`rmpc_controller.core.solver.osqp_reference.solve_qp_osqp`).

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
        from .osqp_reference import solve_qp_osqp
        return solve_qp_osqp
    raise ValueError(f"unknown QP solver {name!r}: allowed values are 'pdnn', 'osqp'")


# ----------------------------------------------------------------------------------------
# Scaled problem data and structured products with M
# ----------------------------------------------------------------------------------------


class _Problem:
    """Scaled data of the active problems (leading axis = active batch)."""

    __slots__ = ('n', 'm', 'gt', 'es', 'eta', 'lo', 'hi', 'lo_u', 'hi_u', 'xs', 'fs', 'raw')
    #: The batched arrays, in the order :meth:`__init__` takes them.
    ARRAYS = __slots__[2:-1]

    def __init__(self, n, m, arrays, raw):
        """Take the arrays of :data:`ARRAYS` (in that order) and the unscaled (H, c, E, b).

        gt (A, n, n + m) = [H~, E~^T] (so z @ gt = [H~ z, E~ z]), es (A, m, n) = E~,
        eta (A, k) = [c~; -b~], lo / hi the scaled and lo_u / hi_u the unscaled bounds of
        Omega (A, k), xs (zeta_unscaled = xs * zeta_scaled) and fs (F_scaled =
        fs * F_unscaled); raw is for the certificates.
        """
        self.n, self.m = n, m
        for name, value in zip(self.ARRAYS, arrays, strict=True):
            setattr(self, name, value)
        self.raw = raw

    def take(self, idx):
        return _Problem(self.n, self.m, tuple(getattr(self, s)[idx] for s in self.ARRAYS),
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
    return np.clip(np.where(x < tuning.SCALE_MIN, 1.0, x), tuning.SCALE_MIN, tuning.SCALE_MAX)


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
        d, r = _ruiz(h, e, tuning.RUIZ_ITERATIONS)
        hd = h * d[:, :, None] * d[:, None, :]
        cd = c * d
        hn = np.mean(np.max(np.abs(hd), axis=1), axis=1)
        cn = np.max(np.abs(cd), axis=1)
        cs = 1.0 / _limit(np.maximum(hn, cn))
        r = r * tuning.DUAL_SCALE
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
    return _Problem(n, m, (gt, np.ascontiguousarray(es), eta, lo, hi, lo_u, hi_u, xs, fs),
                    (h, c, e, b))


def _certificates(prob, dzeta):
    """Infeasibility / unboundedness certificate in the change ``dzeta`` of the iterates.

    Returns (A,) int8: 0 none, 2 primal infeasible, 3 unbounded (dual infeasible).  With
    lam = max(-dy, 0) (dy: change of the multipliers, unscaled), the rows are infeasible on
    the box if min over the box of lam^T (E z - b) > 0 (Farkas), to the relative tolerance
    ``tuning.DETECT_TOL``; with dz the change of z, the QP is unbounded if H dz = 0,
    c^T dz < 0, E dz <= 0 and dz is a recession direction of the box (H to
    ``tuning.DETECT_TOL_H``).  Diverging iterates of the network point along such certificates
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
        tg = tuning.DETECT_TOL * nl * np.max(np.abs(e), axis=(1, 2))
        big = np.abs(g) > tg[:, None]
        needed = np.where(g > 0, flo, fhi)
        term = np.where(g > 0, g * np.where(flo, lo, 0.0), g * np.where(fhi, hi, 0.0))
        term = np.where(big | needed, term, 0.0)
        gap = term.sum(axis=1) - np.einsum('bi,bi->b', lam, b)
        scale = nl * np.maximum(1.0, np.max(np.abs(b), axis=1))
        infeas = (nl > 0) & np.all(~big | needed, axis=1) & (gap > tuning.DETECT_TOL * scale)
        code[infeas] = 2
    # the candidate direction, projected onto the null space of H (eigenvalues <=
    # tuning.DETECT_TOL_H * the largest): a strictly convex QP has none and is never unbounded
    null, vec = _null_space(h)
    vn = vec * null[:, None, :]
    dz = np.matmul(vn, np.matmul(np.swapaxes(vn, 1, 2), dz[:, :, None]))[:, :, 0]
    nz = np.max(np.abs(dz), axis=1)
    tz = tuning.DETECT_TOL * nz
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

    ``tuning.LANCZOS_STEPS`` Lanczos steps on the symmetric matrix (I + beta M^T)(I + beta M)
    from a fixed start vector; the largest Ritz value (a lower bound of L, accurate to
    ~1e-6 relative on the test QPs) is multiplied by ``1 + tuning.LANCZOS_MARGIN``.
    """
    na, k = prob.eta.shape
    steps = min(tuning.LANCZOS_STEPS, k)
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
    return np.maximum(ritz, 1.0) * (1.0 + tuning.LANCZOS_MARGIN)


# ----------------------------------------------------------------------------------------
# Public solver
# ----------------------------------------------------------------------------------------


#: The options of a solve given none.
DEFAULT_OPTIONS = PdnnOptions()


def _checked_options(options):
    """Return ``options`` (None: :data:`DEFAULT_OPTIONS`); a QPError if not a PdnnOptions."""
    if options is None:
        return DEFAULT_OPTIONS
    if not isinstance(options, PdnnOptions):
        raise QPError(f'options must be a PdnnOptions or None, got {options!r}')
    return options


def solve_qp(H, c, E, b, z_min, z_max, *, warm_start=None, options=None,  # noqa: N803
             backend=None, check=True):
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
    options : PdnnOptions, optional
        The solver options (:class:`~rmpc_controller.core.solver.tuning.PdnnOptions`,
        validated when made; None: its defaults): network gain (only
        ``QPResult.network_time`` depends on it), step rule ('switch': the fixed step, then
        the adaptive rule, then the plain network at a stall), stopping tolerance on the
        unscaled residual of eq. (50), iteration cap (problems that hit it return their
        best iterate with ``converged=False``, status 'max_iter'), scaling, Anderson
        acceleration and its memory, active-set polishing (every ``tuning.POLISH_EVERY``
        iterations from iteration 0, i.e. at the warm start, the active set predicted by
        P_Omega(zeta - (M zeta + eta)) is taken, the equality-constrained KKT system on it
        is solved exactly and the point is returned if it meets the stopping test; else up
        to ``tuning.POLISH_NEWTON`` further sets are tried: see "Polishing" above) and the
        elimination of separable variables (in no row of E, H coupling them to none of the
        others of their kind), minimised exactly around the network, which then runs on
        the rest (:mod:`~rmpc_controller.core.solver.elimination`; 'auto': without
        ``polish``).
    backend : {'auto', 'numba', 'numpy'} or None, default None
        ``'numpy'``: this module (the reference); ``'numba'``: the compiled kernel of
        :mod:`rmpc_controller.core.solver.numba_kernel` (same algorithm, results equal to
        rounding; a ``QPError`` if numba is not importable); ``'auto'``: the kernel when
        numba is importable, else numpy.  None: ``$RMPC_PDNN_BACKEND`` or ``'auto'``.
    check : bool, default True
        Validate the data (:func:`~rmpc_controller.core.solver.result.validate_qp`).  False
        is for callers whose QPs are valid by construction and already batched float64
        (the controller): the checks are skipped, the results are the same
        (:func:`~rmpc_controller.core.solver.result.trusted_qp`); unbatched data (``c`` not 2-D)
        is checked all the same.

    Returns
    -------
    QPResult
        ``z`` (n,) / (B, n), ``y`` (m,) / (B, m) with y <= 0 (``H z + c - E^T y`` in the
        normal cone of the box), ``converged``, ``iterations``, ``residual``,
        ``network_time``, ``status`` ('solved', 'max_iter', 'infeasible', 'unbounded'),
        ``solver='pdnn'``.  Batched inputs give (B,) arrays for the per-problem fields.

    Raises
    ------
    QPError
        Invalid data, or ``options`` not a PdnnOptions (a ``ValueError``).
    TypeError
        Unknown keyword arguments.
    """
    options = _checked_options(options)
    return _solve((H, c, E, b, z_min, z_max), warm_start, options, _backend(backend), check)


def _solve(qp, warm_start, options, kernel, check):
    """Solve ``qp`` = (H, c, E, b, z_min, z_max) with ``options`` on ``kernel`` (None: numpy)."""
    if not check and kernel is not None:
        keep = _separable(kernel, options, qp[0], qp[2])
        if keep is None:
            # the controller's path: data valid by construction, straight into the kernel
            # (None: not batched float64 arrays as the kernel takes them)
            out = kernel.run_trusted(*qp, warm_start, options)
        else:
            out = _eliminate_trusted(qp, warm_start, options, kernel, keep)
        if out is not None:
            return _batched_result(*out)
    return _convert_and_solve(qp, warm_start, options, kernel, check)


def _separable(kernel, options, h, e):
    """Return the mask of separable variables to eliminate in (H, E) as given, or None.

    None without ``options.eliminates``, without any such variable, when all are (the
    network then solves the whole QP) and for data the compiled test does not take as they
    are (they go the checked way, which finds them again).
    """
    if not options.eliminates:
        return None
    try:
        keep = np.zeros(h.shape[-1], bool)
        count = kernel.ELIMINATE.separable_mask(h, e, keep)
    except (AttributeError, IndexError, TypeError, ValueError):
        return None
    return keep if 0 < count < keep.size else None


def _eliminate_trusted(qp, warm_start, options, kernel, keep):
    """Run the elimination on data valid by construction, as passed (no copy of H).

    None for arrays other than float64 ndarrays and for a warm start of another shape than
    None, (B, n) or (B, n + m): the caller converts them.
    """
    h, c, e, b, z_min, z_max = qp
    for a in (*qp, np.empty(0) if warm_start is None else warm_start):
        if not isinstance(a, np.ndarray) or a.dtype != np.float64:
            return None
    if warm_start is not None and warm_start.shape != (c.shape[0], c.shape[1] + b.shape[1]):
        if warm_start.shape != c.shape:
            return None
        warm_start = np.concatenate([warm_start, np.zeros(b.shape)], axis=1)
    data = ValidatedQP(h, c, e, b, z_min, z_max, warm_start, True)
    return elimination.solve(data, options, kernel.run, kernel.ELIMINATE, keep)


def _convert_and_solve(qp, warm_start, options, kernel, check):
    """:func:`_solve` after the data are checked (``check``) or converted (``trusted_qp``)."""
    if check or np.ndim(qp[1]) != 2:     # unbatched data is outside trusted_qp's contract
        data = validate_qp(*qp, warm_start)
    else:
        data = trusted_qp(*qp, warm_start)
    network = _run_numpy if kernel is None else kernel.run
    if options.eliminates:
        ops = elimination if kernel is None else kernel.ELIMINATE
        out = elimination.solve(data, options, network, ops)
    else:
        out = network(data, options)
    return _make_result(data, *out)


def _run_numpy(data, options):
    """Run the numpy backend's network (:func:`_run`) with floating-point warnings off."""
    with np.errstate(all='ignore'):
        return _run(data, options)


def trusted_solver(options=None, *, backend=None, reuse=False):
    """Return ``solve(H, c, E, b, z_min, z_max, warm_start=None) -> QPResult`` (options bound).

    The same as ``solve_qp(..., options=options, check=False)``, with ``options`` (a
    :class:`~rmpc_controller.core.solver.tuning.PdnnOptions`, None: its defaults; anything
    else is a :class:`QPError`) bound and the backend chosen once: for a caller that solves
    QPs valid by construction one after the other (the controller).  Batched float64 arrays
    with a warm start None or (B, n + m) go straight into the compiled kernel; any other data
    take ``solve_qp(..., check=False)``.  Results are bitwise those of ``solve_qp``.

    With ``reuse=True`` the solver keeps its result and overwrites it at each solve of the
    sizes (B, n, m) of the one before: the same :class:`QPResult` and arrays come back, and
    nothing is allocated per solve but the warm start's zeros when there is none (like a
    solver's workspace in C).  A result is then valid until the next solve: copy what you
    keep (the controller copies everything it keeps), and do not pass the result's own
    arrays as the warm start.  Data the kernel refuses, the numpy backend and QPs whose
    separable variables are eliminated (``eliminate``; the others go straight into the
    kernel as without it) give new results as without ``reuse``.
    """
    options = _checked_options(options)
    if not isinstance(reuse, bool):
        raise QPError(f'reuse must be True or False, got {reuse!r}')
    kernel = _backend(backend_in_use(backend))

    def convert_and_solve(H, c, E, b, z_min, z_max, warm_start=None):  # noqa: N803
        # the numpy backend, or data the kernel refused as they are: converted first
        return _convert_and_solve((H, c, E, b, z_min, z_max), warm_start, options, kernel,
                                  False)
    if kernel is None:
        return convert_and_solve
    runner = kernel.trusted_runner(options, finish=_batched_result, refused=convert_and_solve,
                                   refresh=_refresh_result if reuse else None)
    if not options.eliminates:
        return runner

    def solve(H, c, E, b, z_min, z_max, warm_start=None):  # noqa: N803
        # the kernel's runner unless there are separable variables to eliminate
        keep = _separable(kernel, options, H, E)
        if keep is not None:
            out = _eliminate_trusted((H, c, E, b, z_min, z_max), warm_start, options, kernel,
                                     keep)
            if out is not None:
                return _batched_result(*out)
            return convert_and_solve(H, c, E, b, z_min, z_max, warm_start)
        return runner(H, c, E, b, z_min, z_max, warm_start)
    return solve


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
            from . import numba_kernel
            _KERNEL = numba_kernel
        except ImportError as exc:    # numba is optional
            _KERNEL_ERROR = exc
    if _KERNEL is None and name == 'numba':
        raise QPError(f'backend numba is not available ({_KERNEL_ERROR})')
    return _KERNEL


_KERNEL = None
_KERNEL_ERROR = None


def backend_in_use(backend=None):
    """Name of the backend ``solve_qp(..., backend=backend)`` runs: 'numba' or 'numpy'."""
    return 'numpy' if _backend(backend) is None else 'numba'


def _make_result(data, z, y, converged, iterations, residual, network_time, status):
    if not data.batched:
        return solver_result(z[0], y[0], bool(converged[0]), int(iterations[0]),
                             float(residual[0]), 'pdnn', float(network_time[0]),
                             STATUS_NAMES[int(status[0])])
    return _batched_result(z, y, converged, iterations, residual, network_time, status)


_STATUS_ARRAY = np.array(STATUS_NAMES)
#: the status array of a batch of one, per status code (copied for each result: 2x faster
#: than ``take``)
_STATUS_ONE = tuple(np.array([name], _STATUS_ARRAY.dtype) for name in STATUS_NAMES)


def _batched_result(z, y, converged, iterations, residual, network_time, status):
    names = _STATUS_ONE[status[0]].copy() if status.shape[0] == 1 else \
        _STATUS_ARRAY.take(status)
    return solver_result(z, y, converged, iterations, residual, 'pdnn', network_time, names)


def _refresh_result(result, status):
    """Write the names of ``status`` into the kept ``result`` (trusted_solver, reuse=True).

    Called only when the status may have changed (the runner skips a batch of one whose
    status code is the last one's), so one ``take`` serves every batch size.
    """
    _STATUS_ARRAY.take(status, out=result.status)
    return result


# ----------------------------------------------------------------------------------------
# Phases of one solve (the same names and order as numba_kernel.solve_one; see
# tuning.PHASES).  The numpy backend runs the phases on the whole active batch.
# ----------------------------------------------------------------------------------------


class _State:
    """Iteration state of the active problems (leading axis: the active batch).

    The kernel keeps the same quantities for its one problem (``numba_kernel``: scalars
    ``S_*``, vectors ``V_*``, the same names in upper case).  ``BATCHED`` are compacted with
    the problems; the per-step values (``res``, ``ee``, ``v``, ``f``, ``g``, ``cand``,
    ``new_beta``) are recomputed before they are read.
    """

    BATCHED = ('ids', 'zeta', 'u', 'best_zeta', 'best_residual', 'network_time', 'done', 'beta',
               'adaptive', 'plain', 'finish', 'switch_check', 'finish_check', 'zeta_at_check',
               'alpha_fix', 'last_act', 's_hist', 'f_hist', 'gram', 'history_count',
               'history_position', 'has_previous', 'previous_zeta', 'previous_f', 'best_e_norm',
               'since_best')

    def take(self, keep):
        for name in self.BATCHED:
            value = getattr(self, name)
            if value is not None:
                setattr(self, name, value[keep])


class _Outputs:
    """Unscaled results, indexed by the original problem number."""

    def __init__(self, nb, n, m):
        self.n = n
        self.z, self.y = np.zeros((nb, n)), np.zeros((nb, m))
        self.conv = np.zeros(nb, dtype=bool)
        self.it = np.zeros(nb, dtype=np.int64)
        self.res = np.full(nb, np.inf)
        self.time = np.zeros(nb)
        self.status = np.zeros(nb, dtype=np.int8)

    def write(self, oid, zu, conv, res, it, time, status):
        n = self.n
        self.z[oid], self.y[oid] = zu[..., :n], zu[..., n:]
        self.conv[oid], self.res[oid], self.it[oid] = conv, res, it
        self.time[oid], self.status[oid] = time, status

    def arrays(self):
        return self.z, self.y, self.conv, self.it, self.res, self.time, self.status


def _run(data, opts):
    """Solve the validated batch ``data`` with options ``opts`` (a PdnnOptions).

    The phases of :data:`~rmpc_controller.core.solver.tuning.PHASES` in the order of
    ``numba_kernel.solve_one``, plus the compaction of the batch (numpy only).  Returns
    ``(z, y, converged, iterations, residual, network_time, status)``.
    """
    out = _Outputs(data.batch_size, data.n, data.m)
    solved = _warm_polish(data, opts, out)
    prob = _scale(data, opts.scaling)
    st = _initial_point(data, prob, opts)
    st.done |= solved
    while True:
        _track_best(prob, st)
        last = _stopping_test(prob, st, opts, out)
        if not last:
            _polish_phase(prob, st, opts, out)
            _detect_phase(prob, st, opts, out)
        if last or st.done.all():
            break
        prob = _compact(prob, st)
        _switch_phase(prob, st, opts)
        _finish_phase(prob, st, opts, out)
        st.iteration += 1
        _euler_step(prob, st, opts)
        _beta_update(st)
        if not opts.anderson:
            _plain_step(prob, st)
            continue
        _anderson_record(st, 2 * opts.memory)
        attempt = _anderson_candidate(prob, st)
        _anderson_accept(prob, st, attempt)
        _beta_commit(st)
    return out.arrays()


def _warm_polish(data, opts, out):
    """Phase 'warm polish': the warm start's active set, polished on the unscaled QP.

    With polishing and a warm start, before any scaling: the polish chain from the warm
    start projected onto Omega, on the unscaled problem (``_scale(data, 'none')``).  Its
    point is taken if it meets the stopping test and is an exact KKT point of its active
    set (the test of :func:`_refine`); the other problems go on as if this phase had not
    run.  Returns the mask of the problems solved (0 iterations).
    """
    solved = np.zeros(data.batch_size, dtype=bool)
    if not (opts.polish and data.warm_start is not None):
        return solved
    prob = _scale(data, 'none')
    zeta = np.minimum(np.maximum(data.warm_start, prob.lo), prob.hi)
    u = prob.mz(zeta) + prob.eta
    for a in range(data.batch_size):
        zp, rp = _polish_chain(prob, a, zeta[a], u[a], opts.tol, None)
        if rp <= opts.tol and _exact(zp, rp):
            out.write(a, zp, True, rp, 0, 0.0, 1)
            solved[a] = True
    return solved


def _initial_point(data, prob, opts):
    """Phase 'initial point': the warm start (or 0), scaled, projected onto Omega; state."""
    nb, k = data.batch_size, data.n + data.m
    zeta = np.zeros((nb, k)) if data.warm_start is None else data.warm_start / prob.xs
    st = _State()
    st.iteration = 0
    st.ids = np.arange(nb)
    st.zeta = np.minimum(np.maximum(zeta, prob.lo), prob.hi)
    st.u = prob.mz(st.zeta) + prob.eta
    st.best_zeta, st.zeta_at_check = st.zeta.copy(), st.zeta.copy()
    st.best_residual, st.switch_check = np.full(nb, np.inf), np.full(nb, np.inf)
    st.finish_check = np.full(nb, np.inf)                 # the finisher's stall test
    st.network_time = np.zeros(nb)
    st.done = np.zeros(nb, dtype=bool)
    st.beta = np.ones(nb)
    st.adaptive = np.full(nb, opts.step == 'adaptive')    # problems on the adaptive rule
    st.plain = np.zeros(nb, dtype=bool)              # problems that left Anderson
    st.finish = np.zeros(nb, dtype=np.int8)          # finisher: 0 not yet, 1 next, 2 run
    st.alpha_fix = None                              # fixed step: at the first Euler step
    st.last_act = np.full((nb, k), 2, dtype=np.int8) if opts.polish else None
    mem = opts.memory
    aa = opts.anderson
    st.s_hist = np.zeros((nb, mem, k)) if aa else None   # columns dzeta_j + df_j
    st.f_hist = np.zeros((nb, mem, k)) if aa else None   # columns df_j
    st.gram = np.zeros((nb, mem, mem)) if aa else None
    st.history_count = np.zeros(nb, dtype=np.int64) if aa else None
    st.history_position = np.zeros(nb, dtype=np.int64) if aa else None
    st.has_previous = np.zeros(nb, dtype=bool) if aa else None
    st.previous_zeta = np.zeros((nb, k)) if aa else None
    st.previous_f = np.zeros((nb, k)) if aa else None
    st.best_e_norm = np.full(nb, np.inf) if aa else None
    st.since_best = np.zeros(nb, dtype=np.int64) if aa else None
    return st


def _track_best(prob, st):
    """Phase 'track best': the residual of eq. (50) at the iterate, and the best iterate."""
    res = prob.residual(st.zeta, st.u)
    st.residual = np.where(res == res, res, np.inf)          # NaN -> inf (never the best)
    better = st.residual < st.best_residual
    st.best_residual = np.where(better, st.residual, st.best_residual)
    st.best_zeta = np.where(better[:, None], st.zeta, st.best_zeta)


def _stopping_test(prob, st, opts, out):
    """Phase 'stopping test': record the converged problems (polished first); all at the cap.

    Returns True at the iteration cap.
    """
    fin = (st.residual <= opts.tol) & ~st.done
    last = st.iteration >= opts.max_iter
    if last:
        fin = ~st.done
    if fin.any():
        idx = np.flatnonzero(fin)
        ok = st.residual[idx] <= opts.tol
        src = np.where(ok[:, None], st.zeta[idx], st.best_zeta[idx])
        res_f = np.where(ok, st.residual[idx], st.best_residual[idx])
        for j in np.flatnonzero(ok) if opts.polish else ():   # polish the network's solution
            zp, rp = _polish_chain(prob, idx[j], st.zeta[idx[j]], st.u[idx[j]], opts.tol, None)
            if rp <= res_f[j]:
                src[j], res_f[j] = zp, rp
            src[j], res_f[j] = _refine(prob, st, idx[j], opts, src[j], res_f[j])
        out.write(st.ids[idx], src * prob.xs[idx], ok, res_f, st.iteration,
                  st.network_time[idx] / opts.theta, ok)
        st.done |= fin
    return last


def _polish_phase(prob, st, opts, out):
    """Phase 'polish': every POLISH_EVERY iterations the active-set chain of each problem."""
    if not (opts.polish and st.iteration % tuning.POLISH_EVERY == 0):
        return
    for a in np.flatnonzero(~st.done):
        zp, rp = _polish_chain(prob, a, st.zeta[a], st.u[a], opts.tol, st.last_act)
        if rp <= opts.tol:
            zp, rp = _refine(prob, st, a, opts, zp, rp)
            out.write(st.ids[a], zp * prob.xs[a], True, rp, st.iteration,
                      st.network_time[a] / opts.theta, 1)
            st.done[a] = True


def _detect_phase(prob, st, opts, out):
    """Phase 'detect': infeasibility / unboundedness certificates every DETECT_EVERY."""
    if not (st.iteration and st.iteration % tuning.DETECT_EVERY == 0):
        return
    live = np.flatnonzero(~st.done)
    one = prob.take(live)
    code = _certificates(one, one.residual_vector(st.zeta[live], st.u[live]))
    code = np.where(code > 0, code,
                    _certificates(one, (st.zeta[live] - st.zeta_at_check[live]) * one.xs))
    st.zeta_at_check = st.zeta.copy()
    for a, cd in zip(live[code > 0], code[code > 0]):
        out.write(st.ids[a], st.best_zeta[a] * prob.xs[a], False, st.best_residual[a],
                  st.iteration, st.network_time[a] / opts.theta, cd)
        st.done[a] = True


def _compact(prob, st):
    """Drop the finished problems from the batch once COMPACT_FRACTION of it has finished."""
    ndone = int(np.count_nonzero(st.done))
    if ndone and ndone >= max(1, tuning.COMPACT_FRACTION * st.done.size):
        keep = np.flatnonzero(~st.done)
        st.take(keep)
        return prob.take(keep)
    return prob


def _reset_history(st, mask):
    st.history_count = np.where(mask, 0, st.history_count)
    st.history_position = np.where(mask, 0, st.history_position)
    st.has_previous = st.has_previous & ~mask


def _switch_phase(prob, st, opts):
    """Phase 'switch' (step='switch'): fixed -> adaptive -> plain network at a stall."""
    if not (opts.step == 'switch' and st.iteration and st.iteration % tuning.SWITCH_WINDOW == 0):
        return
    stall = st.best_residual > tuning.SWITCH_PROGRESS * st.switch_check
    st.switch_check = st.best_residual.copy()
    restart = stall & st.adaptive & ~st.plain      # third phase: restart at the best iterate
    if restart.any():
        st.plain = st.plain | restart
        st.zeta[restart] = st.best_zeta[restart]
        rr = np.flatnonzero(restart)
        st.u[rr] = prob.take(rr).mz(st.zeta[rr]) + prob.eta[rr]
    stall = stall & ~st.adaptive
    if stall.any():
        st.adaptive = st.adaptive | stall
        if opts.anderson:
            _reset_history(st, stall)
            st.best_e_norm = np.where(stall, np.inf, st.best_e_norm)
            st.since_best = np.where(stall, 0, st.since_best)


def _finish_phase(prob, st, opts, out):
    """Phase 'finish': the dual active-set finisher once, at the first stall (with polish).

    The stall test (step='switch' with polishing): every FINISH_WINDOW iterations the best
    residual must have fallen below SWITCH_PROGRESS times its value at the previous such
    check.  The finisher's point counts if it (or its polish) meets the stopping test, its
    certificate if it passes the certificate test (:func:`_finisher`).
    """
    if (opts.polish and opts.step == 'switch' and st.iteration
            and st.iteration % tuning.FINISH_WINDOW == 0):
        fresh = st.finish == 0
        stall = fresh & (st.best_residual > tuning.SWITCH_PROGRESS * st.finish_check)
        st.finish_check = np.where(fresh, st.best_residual, st.finish_check)
        st.finish = np.where(stall, 1, st.finish)
    run = np.flatnonzero((st.finish == 1) & ~st.done) if opts.polish else ()
    for a in run:
        code, zp, rp = _finisher(prob, st, a, opts)
        if code == 1:
            out.write(st.ids[a], zp * prob.xs[a], True, rp, st.iteration,
                      st.network_time[a] / opts.theta, 1)
        elif code:
            out.write(st.ids[a], st.best_zeta[a] * prob.xs[a], False, st.best_residual[a],
                      st.iteration, st.network_time[a] / opts.theta, code)
        st.done[a] = code > 0
    st.finish[st.finish == 1] = 2


def _exact(zu, rp):
    """Tell whether rp is the residual of an exact KKT point: <= FINISH_EXACT max(1, |zu|)."""
    return rp <= tuning.FINISH_EXACT * max(1.0, np.max(np.abs(zu)))


def _refine(prob, st, a, opts, zp, rp):
    """(zeta, residual) of a solved problem, refined by the finisher if zp is not exact.

    A residual above FINISH_EXACT max(1, |zeta|) means that zp is no exact KKT point of an
    active set; with an ill-conditioned H it may then lie far from the solution although
    its residual meets tol, so the finisher (once per solve) is tried.  Its point (the dual
    active-set solution, an exact method) is taken whenever it meets the stopping test, not
    only when its residual is smaller: at such a point both residuals can sit at the floor
    that rounding sets.  QP 2222 of ``random_suite(10000, 1)`` (n = 6, eigenvalues of H
    1e-7 to 0.1): zp 1.0e-4 from z* at residual 1.14e-11, the finisher's point 4.9e-10 from
    z* at 1.15e-11.
    """
    if not (opts.polish and st.finish[a] < 2 and not _exact(zp * prob.xs[a], rp)):
        return zp, rp
    code, zq, rq = _finisher(prob, st, a, opts)
    return (zq, rq) if code == 1 else (zp, rp)


def _finisher(prob, st, a, opts):
    """Goldfarb-Idnani (:mod:`.dual_active_set`) on problem a: (code, scaled zeta, residual).

    On the scaled QP, else on the unscaled one (:func:`_finisher_das`), with H + reg I
    (reg = FINISH_REG max|H|) if H is only semidefinite.  code 1: a point that meets the
    stopping test (polished if needed); 2 / 3: the Farkas multipliers / the minimum-norm
    direction of unbounded descent (``dual_active_set.recession``) pass the infeasibility /
    unboundedness certificate test; 0: neither.
    """
    st.finish[a] = 2
    n, m = prob.n, prob.m
    status, used, cand, cert = _finisher_das(prob, a)
    if status == DAS_FAILED:
        return 0, None, np.inf
    if status == DAS_SOLVED:
        zp, rp = _finisher_point(prob, a, cand, opts)
        if rp <= opts.tol:
            return 1, zp, rp
        if used == 0.0:
            return 0, None, np.inf
    # a certificate: the Farkas multipliers, or (H semidefinite, the regularised QP solved
    # but its point not the QP's solution) the minimum-norm direction of unbounded descent
    if status == DAS_SOLVED:
        h, c, e, _ = (x[a] for x in prob.raw)
        basis, p = _null_basis(h)
        dz = np.zeros(n + m)
        if not finisher.recession(c, e, prob.lo_u[a][:n], prob.hi_u[a][:n], n, m, basis, p,
                           tuning.FINISH_STEPS * (2 * m + 4 * n + 1) + 100, dz[:n]):
            return 0, None, np.inf
    else:
        dz = np.concatenate([np.zeros(n), -cert])
    code = 3 if status == DAS_SOLVED else 2
    if _certificates(prob.take([a]), dz[None])[0] == code:
        return code, None, np.inf
    return 0, None, np.inf


def _finisher_das(prob, a):
    """Goldfarb-Idnani on the scaled QP of problem a, or on the unscaled QP where it fails.

    Each with H, then (if H is not positive definite) H + FINISH_REG max|H| I.  The unscaled
    QP is the second try because rounding can make the scaled active set look singular where
    the unscaled is not (an infeasible QP at cond(H) 6e5).  Returns (status, reg used, the
    point in scaled coordinates, the rows' Farkas multipliers unscaled (up to a factor)).
    """
    n, m = prob.n, prob.m
    eta = prob.eta[a]
    h, c, e, b = (x[a] for x in prob.raw)
    steps = tuning.FINISH_STEPS * (m + 2 * n) + 100
    cand, cert = np.zeros(n + m), np.zeros(m)
    for raw, data in ((False, (prob.gt[a][:, :n], eta[:n], prob.es[a], -eta[n:],
                               prob.lo[a][:n], prob.hi[a][:n])),
                      (True, (h, c, e, b, prob.lo_u[a][:n], prob.hi_u[a][:n]))):
        for reg in (0.0, tuning.FINISH_REG * max(np.max(np.abs(data[0])), 1e-300)):
            status = finisher.dual_active_set(data, n, m, reg, steps, cand[:n], cand[n:], cert)
            if status != DAS_FAILED:
                if raw:
                    return status, reg, cand / prob.xs[a], cert
                return status, reg, cand, cert * prob.xs[a][n:]
    return DAS_FAILED, 0.0, cand, cert


def _null_space(h):
    """(mask, eigenvectors) of the null space of H (batched or not; ``numba_kernel.null_basis``).

    The eigenvectors with eigenvalue <= DETECT_TOL_H times the largest; the certificate
    test and the finisher's recession direction use the same ones.
    """
    lam, vec = np.linalg.eigh(h)
    return lam <= tuning.DETECT_TOL_H * np.maximum(lam[..., -1:], 0.0), vec


def _null_basis(h):
    """Orthonormal basis of the null space of H (n, n; the first p columns) and p."""
    null, vec = _null_space(h)
    basis = np.zeros(h.shape)
    p = int(null.sum())
    basis[:, :p] = vec[:, null]
    return basis, p


def _finisher_point(prob, a, cand, opts):
    """(point, residual) of the finisher's point cand, or its polish if that is better."""
    one = prob.take([a])
    u_c = one.mz(cand[None])[0] + one.eta[0]
    rp = one.residual(cand[None], u_c[None])[0]
    if rp > opts.tol:
        zq, rq = _polish_chain(prob, a, cand, u_c, opts.tol, None)
        if rq < rp:
            return zq, rq
    return cand.copy(), rp


def _euler_step(prob, st, opts):
    """Phase 'Euler step' of (51): e, d = (I + beta M^T) e, alpha, f = -alpha d, g = zeta + f."""
    if st.alpha_fix is None and opts.step != 'adaptive':
        st.alpha_fix = tuning.GAMMA / _lanczos_norm_sq(prob, np.ones(st.zeta.shape[0]))
    minimum, maximum, where = np.minimum, np.maximum, np.where
    bcol = st.beta[:, None]
    e = minimum(maximum(bcol * st.u, st.zeta - prob.hi), st.zeta - prob.lo)
    st.e_norm_sq = _norm_sq(e)
    st.v = prob.mtz(e)
    d = e + bcol * st.v
    dd = _norm_sq(d)
    pos_d = dd > 0.0
    pc = where(pos_d, tuning.GAMMA * st.e_norm_sq / where(pos_d, dd, 1.0), 0.0)
    alpha = pc if st.alpha_fix is None else where(st.adaptive, pc, minimum(st.alpha_fix, pc))
    st.network_time += alpha
    st.f = -alpha[:, None] * d
    st.g = st.zeta + st.f


def _beta_update(st):
    """Phase 'beta update' (adaptive rule): the self-adaptive beta of He / Liao."""
    if not st.adaptive.any():
        st.new_beta = None
        return
    beta, where = st.beta, np.where
    r = beta * np.sqrt(_norm_sq(st.v) / where(st.e_norm_sq > 0.0, st.e_norm_sq, 1.0))
    new_beta = where(r < tuning.BETA_LOW, beta * tuning.BETA_FACTOR,
                     where(r > tuning.BETA_HIGH, beta / tuning.BETA_FACTOR, beta))
    st.new_beta = where(st.adaptive & ~st.plain,
                        np.minimum(np.maximum(new_beta, tuning.BETA_MIN), tuning.BETA_MAX), beta)


def _plain_step(prob, st):
    """Phase 'plain step' (accel='none'): zeta = g, and the new beta."""
    st.zeta = st.g
    st.u = prob.mz(st.zeta) + prob.eta
    if st.new_beta is not None:
        st.beta = st.new_beta


def _anderson_record(st, window):
    """Phase 'Anderson record': stall test and the new difference columns of the history."""
    where = np.where
    ne = np.sqrt(st.e_norm_sq)
    improved = ne < st.best_e_norm
    st.best_e_norm = where(improved, ne, st.best_e_norm)
    st.since_best = where(improved, 0, st.since_best + 1)
    stall = st.since_best >= window
    if stall.any():
        st.since_best = where(stall, 0, st.since_best)
        _reset_history(st, stall)
    memory = st.s_hist.shape[1]
    if st.has_previous.any():
        ii = np.flatnonzero(st.has_previous)
        p = st.history_position[ii]
        df = st.f[ii] - st.previous_f[ii]
        st.s_hist[ii, p] = (st.zeta[ii] - st.previous_zeta[ii]) + df
        st.f_hist[ii, p] = df
        gnew = np.matmul(st.f_hist[ii], df[:, :, None])[:, :, 0]
        st.gram[ii, p, :] = gnew
        st.gram[ii, :, p] = gnew
        st.history_count[ii] = np.minimum(st.history_count[ii] + 1, memory)
        st.history_position[ii] = (p + 1) % memory
    st.previous_zeta = st.zeta
    st.previous_f = st.f
    st.has_previous = np.ones(st.zeta.shape[0], dtype=bool)


def _anderson_candidate(prob, st):
    """Phase 'Anderson candidate': the type-II extrapolation of g, projected; attempt mask."""
    attempt = (st.history_count > 0) & ~st.plain
    if not attempt.any():
        st.candidate = st.g
        return attempt
    where = np.where
    memory = st.s_hist.shape[1]
    valid = np.arange(memory)[None, :] < st.history_count[:, None]
    gv = where(valid[:, :, None] & valid[:, None, :], st.gram, 0.0)
    lam = tuning.AA_REGULARIZATION * np.trace(gv, axis1=1, axis2=2) + 1e-300
    gv += where(valid, lam[:, None], 1.0)[:, :, None] * np.eye(memory)
    rhs = where(valid, np.matmul(st.f_hist, st.f[:, :, None])[:, :, 0], 0.0)
    gam = np.linalg.solve(gv, rhs[:, :, None])
    corr = np.matmul(np.swapaxes(gam, 1, 2), st.s_hist)[:, 0, :]
    cand = np.minimum(np.maximum(st.g - corr, prob.lo), prob.hi)
    st.candidate = where(attempt[:, None], cand, st.g)
    return attempt


def _anderson_accept(prob, st, attempt):
    """Phase 'Anderson accept': the safeguard; zeta = the candidate or the Euler point g."""
    cand, zeta = st.candidate, st.zeta
    bcol = st.beta[:, None]
    u_c = prob.mz(cand) + prob.eta
    e_c = np.minimum(np.maximum(bcol * u_c, cand - prob.hi), cand - prob.lo)
    nc = np.sqrt(_norm_sq(e_c))                   # NaN if cand is not finite
    jump = np.max(np.abs(cand - zeta), axis=1)
    accept = attempt & (nc <= tuning.AA_SAFEGUARD * st.best_e_norm) & \
        (jump <= tuning.AA_STEP_LIMIT * np.maximum(1.0, np.max(np.abs(zeta), axis=1)))
    reject = attempt & ~accept
    st.zeta = cand
    st.u = u_c
    if reject.any():
        rr = np.flatnonzero(reject)
        st.zeta[rr] = st.g[rr]
        st.u[rr] = prob.take(rr).mz(st.g[rr]) + prob.eta[rr]
        _reset_history(st, reject)


def _beta_commit(st):
    """Phase 'beta commit': take the new beta; a changed beta clears the Anderson history."""
    if st.new_beta is None:
        return
    changed = st.new_beta != st.beta
    st.beta = st.new_beta
    if changed.any():
        _reset_history(st, changed)
        st.best_e_norm = np.where(changed, np.inf, st.best_e_norm)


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
    for _ in range(tuning.POLISH_NEWTON):   # active-set updates from the polished point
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
    ``tuning.POLISH_INDEPENDENT``) cannot be made active by the free variables; if the bound
    values of its fixed variables violate it (E_i z > b_i), the predicted bounds contradict
    the predicted row, so the row is kept and its fixed variables are released.  This is
    the case of a box bound just beyond a row that ends at almost the same value: the
    network's iterate sits on the box while the solution lies on the row (rows are taken
    in index order; the sets are the same in both backends).
    """
    tol = tuning.POLISH_INDEPENDENT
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
    (modified Gram-Schmidt, relative threshold ``tuning.POLISH_INDEPENDENT``): with more predicted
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
        if nr > tuning.POLISH_INDEPENDENT * nv and nr > 0.0:
            basis.append(v / nr)
        else:
            act[n + i] = 0


def _kkt_solve(kkt, rhs, nf, na, regularised):
    """Solve the reduced KKT system [[H_ff, -B^T], [B, 0]] (B: the active rows on z_f).

    As the kernel's ``polish``: without active rows a positive definite H_ff takes the
    Cholesky factor, half the LU's flops (the kernel orders the variables by degree so
    that a sparse H_ff keeps its zeros; LAPACK's dense factor has no use for the order); at
    a vertex (as many active rows as free variables) B z_f = rhs_y fixes z_f and
    B^T y = H_ff z_f - rhs_z gives y, two solves with B instead of one with the whole
    system.  Otherwise (and when the Cholesky factor or B fails, or the system was
    regularised) the LU of the whole system.
    """
    if not regularised and na == 0:
        try:
            low = np.linalg.cholesky(kkt)
        except np.linalg.LinAlgError:
            pass
        else:
            return np.linalg.solve(low.T, np.linalg.solve(low, rhs))
    if not regularised and na == nf:
        bm = kkt[nf:, :nf]
        try:
            zf = np.linalg.solve(bm, rhs[nf:])
            return np.concatenate([zf, np.linalg.solve(bm.T, kkt[:nf, :nf] @ zf - rhs[:nf])])
        except np.linalg.LinAlgError:
            pass
    return np.linalg.solve(kkt, rhs)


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
    regularised = False
    if not np.all(piv > tuning.POLISH_PIVOT * np.max(np.abs(kkt))):
        regularised = True
        # singular: with H semidefinite on the free variables, the minimiser of
        # 1/2 z^T (H + reg I) z + c^T z on the set (its point is taken only if it passes)
        kkt[:nf, :nf] += tuning.POLISH_REG * np.max(np.abs(kkt)) * np.eye(nf)
        piv = np.abs(np.linalg.qr(kkt, mode='r').diagonal())
        if not np.all(piv > tuning.POLISH_PIVOT * np.max(np.abs(kkt))):
            return None, act
    sol = _kkt_solve(kkt, rhs, nf, na, regularised)
    if not np.all(np.isfinite(sol)):
        return None, act
    out[:n][free] = sol[:nf]
    out[n:][rows] = sol[nf:]
    return out, act
