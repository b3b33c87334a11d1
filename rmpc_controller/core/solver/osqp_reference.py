"""OSQP reference backend over the same QP data as the PDNN solver.

The QP ``min 1/2 z^T H z + c^T z  s.t.  E z <= b, z_min <= z <= z_max`` is passed to
OSQP as

    P = triu(H) (CSC),  q = c,  A = [E; I],  l = [-inf; z_min],  u = [b; z_max].

OSQP's multipliers satisfy ``P x + q + A^T y_osqp = 0`` with ``y_osqp >= 0`` on active
upper bounds, so the multipliers of ``E z <= b`` in the PDNN convention of
:mod:`rmpc_controller.core.solver.result` (``H z + c - E^T y = w``, ``y <= 0``) are
``y = -y_osqp[:m]``.

``osqp`` and ``scipy.sparse`` are imported lazily, inside the functions of this module,
so that importing :mod:`rmpc_controller.core` needs numpy only.
"""

import contextlib
import io

import numpy as np

from .result import QPError, QPResult, kkt_residual, validate_qp

__all__ = ['OsqpSolver', 'csc_pattern', 'csc_values', 'osqp_bounds', 'solve_qp_osqp']


def csc_pattern(n, m):
    """Dense CSC patterns of triu(H) (n x n) and [E; I] ((m + n) x n)."""
    p_indptr = np.concatenate([[0], np.cumsum(np.arange(1, n + 1))])
    p_rows = np.concatenate([np.arange(j + 1) for j in range(n)])
    p_cols = np.concatenate([np.full(j + 1, j) for j in range(n)])
    a_indptr = np.arange(n + 1) * (m + 1)
    a_rows = np.concatenate([np.concatenate([np.arange(m), [m + j]]) for j in range(n)])
    return p_indptr, p_rows, p_cols, a_indptr, a_rows


def csc_values(h, e, pattern):
    """Px and Ax (data arrays of the CSC patterns) for one problem."""
    _, p_rows, p_cols, _, _ = pattern
    n = h.shape[0]
    px = h[p_rows, p_cols]
    ax = np.concatenate([e, np.ones((1, n))], axis=0).T.ravel()
    return px, ax


def osqp_bounds(b, z_min, z_max):
    """OSQP's l and u of the rows [E; I]: (-inf, z_min) and (b, z_max)."""
    m = b.shape[0]
    lo = np.concatenate([np.full(m, -np.inf), z_min])
    hi = np.concatenate([b, z_max])
    return lo, hi


def _check_settings(eps_abs, eps_rel, max_iter):
    for name, val in (('eps_abs', eps_abs), ('eps_rel', eps_rel)):
        if not (isinstance(val, (int, float, np.floating, np.integer)) and np.isfinite(val)
                and val >= 0):
            raise QPError(f'{name} must be a finite number >= 0, got {val!r}')
    if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
        raise QPError(f'max_iter must be an integer >= 1, got {max_iter!r}')


def _any_active(e, z, y_osqp, lo, hi):
    """Tell whether OSQP's polishing would find an active row of A = [E; I]."""
    az = np.concatenate([e @ z, z])
    return bool(np.any(az - lo < -y_osqp) or np.any(hi - az < y_osqp))


class OsqpSolver:
    """OSQP set up once for a fixed problem size, then updated and re-solved.

    The sparsity pattern is dense (all entries of triu(H) and E), so any new values of
    H and E can be loaded with :meth:`update`.  Successive :meth:`solve` calls are warm
    started from the previous solution (OSQP's default) or from ``warm_start``.

    Parameters
    ----------
    H, c, E, b, z_min, z_max : array_like
        One (unbatched) QP, shapes as in :func:`solve_qp_osqp`.
    eps_abs, eps_rel : float, default 1e-9
        OSQP tolerances.
    max_iter : int, default 200000
        OSQP iteration cap.
    polish : bool, default True
        Polish the solution (solution refinement on the detected active set).
    """

    def __init__(self, H, c, E, b, z_min, z_max, *, eps_abs=1e-9, eps_rel=1e-9,  # noqa: N803
                 max_iter=200000, polish=True):
        import osqp
        import scipy.sparse as sp

        _check_settings(eps_abs, eps_rel, max_iter)
        data = validate_qp(H, c, E, b, z_min, z_max)
        if data.batched:
            raise QPError('OsqpSolver takes one unbatched QP; use solve_qp_osqp for batches')
        self._data = data
        self._polish = bool(polish)
        n, m = data.n, data.m
        self._pattern = csc_pattern(n, m)
        p_indptr, p_rows, _, a_indptr, a_rows = self._pattern
        px, ax = csc_values(data.H[0], data.E[0], self._pattern)
        p_mat = sp.csc_matrix((px, p_rows, p_indptr), shape=(n, n))
        a_mat = sp.csc_matrix((ax, a_rows, a_indptr), shape=(m + n, n))
        lo, hi = osqp_bounds(data.b[0], data.z_min[0], data.z_max[0])
        self._solver = osqp.OSQP()
        # rho adapted every 25 iterations: OSQP's default (0) times the adaptation by the
        # set-up time, so the iterates depended on the machine's speed, and on some
        # ill-conditioned QPs of the hold rho was never adapted (max_iter at 2e6)
        self._solver.setup(p_mat, data.c[0].copy(), a_mat, lo, hi, eps_abs=float(eps_abs),
                           eps_rel=float(eps_rel), max_iter=int(max_iter), polishing=False,
                           adaptive_rho_interval=25, verbose=False)

    @property
    def n(self):
        """Number of variables."""
        return self._data.n

    @property
    def m(self):
        """Number of rows of E."""
        return self._data.m

    def update(self, *, H=None, c=None, E=None, b=None, z_min=None, z_max=None):  # noqa: N803
        """Load new problem data (same n and m); omitted arguments keep their values.

        Raises
        ------
        QPError
            If the new data is invalid (same rules as :func:`solve_qp_osqp`).
        """
        old = self._data
        n, m = old.n, old.m
        for name, val, shape in (('H', H, (n, n)), ('c', c, (n,)), ('E', E, (m, n)),
                                 ('b', b, (m,)), ('z_min', z_min, (n,)),
                                 ('z_max', z_max, (n,))):
            if val is not None and np.ndim(val) != 0 and np.shape(val) != shape:
                raise QPError(f'{name} must have shape {shape} (fixed at setup), got '
                              f'{np.shape(val)}')
        new = validate_qp(old.H[0] if H is None else H, old.c[0] if c is None else c,
                          old.E[0] if E is None else E, old.b[0] if b is None else b,
                          old.z_min[0] if z_min is None else z_min,
                          old.z_max[0] if z_max is None else z_max)
        if new.batched or new.n != old.n or new.m != old.m:
            raise QPError(f'update must keep one QP with n = {old.n} and m = {old.m}, got '
                          f'n = {new.n}, m = {new.m}' + (' (batched)' if new.batched else ''))
        self._data = new
        kwargs = {}
        if c is not None:
            kwargs['q'] = new.c[0].copy()
        if b is not None or z_min is not None or z_max is not None:
            kwargs['l'], kwargs['u'] = osqp_bounds(new.b[0], new.z_min[0], new.z_max[0])
        if H is not None or E is not None:
            kwargs['Px'], kwargs['Ax'] = csc_values(new.H[0], new.E[0], self._pattern)
        if kwargs:
            self._solver.update(**kwargs)

    def solve(self, warm_start=None):
        """Solve the current QP.

        Parameters
        ----------
        warm_start : array_like, shape (n,) or (n + m,), optional
            z or zeta = [z, y] (PDNN sign convention); the multipliers of the box rows
            start at 0.  Default: OSQP's previous iterate.

        Returns
        -------
        QPResult
            Unbatched result with ``solver='osqp'``.
        """
        data = self._data
        if warm_start is not None:
            wd = validate_qp(data.H[0], data.c[0], data.E[0], data.b[0], data.z_min[0],
                             data.z_max[0], warm_start)
            ws = wd.warm_start[0]
            y0 = np.concatenate([-ws[data.n:], np.zeros(data.n)])
            self._solver.warm_start(x=ws[:data.n].copy(), y=y0)
        return self._solve_current()

    def _solve_current(self):
        import osqp

        data = self._data
        m = data.m
        res = self._solver.solve(raise_error=False)
        iters = int(res.info.iter)
        solved = res.info.status_val == osqp.SolverStatus.OSQP_SOLVED
        if self._polish and solved:
            # OSQP prints a note when polishing finds no active constraint: only polish
            # when its active-set test would find one, and keep a note of the re-solve
            # (whose point can differ: its test runs on the scaled problem) off stdout,
            # where the tools print their JSON
            lo, hi = osqp_bounds(data.b[0], data.z_min[0], data.z_max[0])
            if _any_active(data.E[0], res.x, res.y, lo, hi):
                self._solver.update_settings(polishing=True)
                try:
                    with contextlib.redirect_stdout(io.StringIO()):
                        res = self._solver.solve(raise_error=False)
                finally:
                    self._solver.update_settings(polishing=False)
                iters += int(res.info.iter)
                solved = res.info.status_val == osqp.SolverStatus.OSQP_SOLVED
        z = np.array(res.x, dtype=np.float64)
        y = -np.array(res.y[:m], dtype=np.float64)
        if not (np.all(np.isfinite(z)) and np.all(np.isfinite(y))):
            z = np.nan_to_num(z, nan=0.0, posinf=0.0, neginf=0.0)
            y = np.nan_to_num(y, nan=0.0, posinf=0.0, neginf=0.0)
            solved = False
        r = float(kkt_residual(data, z[None], y[None])[0])
        return QPResult(z=z, y=y, converged=bool(solved), iterations=iters, residual=r,
                        solver='osqp')


def solve_qp_osqp(H, c, E, b, z_min, z_max, *, warm_start=None, eps_abs=1e-9, eps_rel=1e-9,  # noqa: N803
                  max_iter=200000, polish=True):
    """Solve the QP (or a batch of QPs, one after the other) with OSQP.

    Parameters
    ----------
    H : array_like, shape (n, n) or (B, n, n)
        Symmetric positive semidefinite Hessian.
    c : array_like, shape (n,) or (B, n)
        Linear cost.
    E : array_like, shape (m, n) or (B, m, n), or None
        Rows of ``E z <= b`` (m may be 0).
    b : array_like, shape (m,) or (B, m), or None
        Right-hand side.
    z_min, z_max : array_like, shape (n,) or (B, n), scalar, or None
        Box bounds, may contain -inf / +inf.
    warm_start : array_like, shape (n,), (n + m,), (B, n) or (B, n + m), optional
        z or zeta = [z, y] in the PDNN sign convention.
    eps_abs, eps_rel : float, default 1e-9
        OSQP tolerances.
    max_iter : int, default 200000
        OSQP iteration cap.
    polish : bool, default True
        Polish the solution.

    Returns
    -------
    QPResult
        ``solver='osqp'``; ``y`` in the PDNN convention (``y = -y_osqp[:m]``, y <= 0),
        ``converged`` is True iff OSQP's status is 'solved', ``residual`` is the
        eq. (50) residual of the returned (z, y); ``network_time`` is None.

    Raises
    ------
    QPError
        Invalid data or settings.
    """
    _check_settings(eps_abs, eps_rel, max_iter)
    data = validate_qp(H, c, E, b, z_min, z_max, warm_start)
    results = []
    for i in range(data.batch_size):
        solver = OsqpSolver(data.H[i], data.c[i], data.E[i], data.b[i], data.z_min[i],
                            data.z_max[i], eps_abs=eps_abs, eps_rel=eps_rel,
                            max_iter=max_iter, polish=polish)
        ws = None if data.warm_start is None else data.warm_start[i]
        results.append(solver.solve(warm_start=ws))
    if not data.batched:
        return results[0]
    return QPResult(z=np.stack([r.z for r in results]), y=np.stack([r.y for r in results]),
                    converged=np.array([r.converged for r in results]),
                    iterations=np.array([r.iterations for r in results], dtype=np.int64),
                    residual=np.array([r.residual for r in results]), solver='osqp')
