"""Shared result type, error type and input validation of the QP solvers.

Both solvers (:func:`rmpc_controller.core.solver.pdnn.solve_qp` and
:func:`rmpc_controller.core.solver.osqp_reference.solve_qp_osqp`) solve

    minimize    1/2 z^T H z + c^T z
    subject to  E z <= b,   z_min <= z <= z_max

with H (n, n) symmetric positive semidefinite, c (n,), E (m, n) (m may be 0),
b (m,), z_min / z_max (n,) that may contain -inf / +inf.

Sign convention of the multipliers (the paper's eq. 48 convention)
-------------------------------------------------------------------
``QPResult.y`` holds the multipliers y (m,) of the rows E z <= b with

    y <= 0,                                 (dual feasibility)
    H z + c - E^T y - w = 0,                (stationarity, w: multipliers of the box;
                                             w_i = 0 where z_min_i < z_i < z_max_i)
    y_i (E z - b)_i = 0,                    (complementarity: y_i < 0 => row i active)

i.e. -y is the usual non-negative Lagrange multiplier lambda of E z <= b.  In the
primal-dual vector zeta = [z; y] (``QPResult.zeta``) the solution is the solution of
the linear variational inequality LVI(M, eta, Omega) with

    M = [[H, -E^T], [E, 0]],   eta = [c; -b],   Omega = {z_min <= z <= z_max} x {y <= 0}.

Only numpy is imported here.
"""

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

__all__ = ['QPError', 'QPResult', 'ValidatedQP', 'validate_qp', 'trusted_qp', 'kkt_residual',
           'solver_result']

#: Relative tolerance of the symmetry test of H: max|H - H^T| <= tol * max(1, max|H|).
SYMMETRY_TOL = 1e-9


class QPError(ValueError):
    """Invalid QP data: the message names the argument and the expected shape or rule."""


@dataclass(frozen=True, eq=False)
class QPResult:
    """Solution of a (possibly batched) QP.

    Attributes
    ----------
    z : numpy.ndarray
        Primal solution, shape (n,) or (B, n) for a batch of B problems.
    y : numpy.ndarray
        Multipliers of the rows ``E z <= b``, shape (m,) or (B, m).  Convention:
        ``y <= 0`` and ``H z + c - E^T y`` is a normal-cone element of the box at z
        (see the module docstring); ``-y`` is the usual non-negative multiplier.
    converged : bool or numpy.ndarray
        Whether the stopping test was met (PDNN) or OSQP reported 'solved';
        a (B,) bool array when batched.
    iterations : int or numpy.ndarray
        Iterations used; (B,) int array when batched.
    residual : float or numpy.ndarray
        Final stopping residual ``||P_Omega(zeta - (M zeta + eta)) - zeta||_inf`` of the
        unscaled problem at the returned (z, y) (eq. 50); (B,) when batched.
    solver : str
        ``'pdnn'`` or ``'osqp'``.
    network_time : float or numpy.ndarray or None
        PDNN only: continuous network time covered by the forward-Euler steps,
        ``sum_k (theta * h_k) / theta`` (see :func:`rmpc_controller.core.solver.pdnn.solve_qp`);
        ``None`` for OSQP.
    status : str or numpy.ndarray
        ``'solved'`` (``converged``), ``'infeasible'`` (a Farkas certificate of the
        constraints was found), ``'unbounded'`` (a direction of unbounded descent was found)
        or ``'max_iter'`` (none of these within the iteration cap); a (B,) array of str when
        batched.  Left out (None), it is derived from ``converged`` ('solved' /
        'max_iter').
    """

    z: np.ndarray
    y: np.ndarray
    converged: 'bool | np.ndarray'
    iterations: 'int | np.ndarray'
    residual: 'float | np.ndarray'
    solver: str
    network_time: 'float | np.ndarray | None' = None
    status: 'str | np.ndarray | None' = None

    def __post_init__(self):
        if self.status is None:
            conv = self.converged
            st = (np.where(conv, 'solved', 'max_iter') if isinstance(conv, np.ndarray)
                  else ('solved' if conv else 'max_iter'))
            object.__setattr__(self, 'status', st)

    @property
    def zeta(self) -> np.ndarray:
        """Primal-dual vector ``[z, y]``, shape (n + m,) or (B, n + m); use it as a warm start."""
        return np.concatenate([self.z, self.y], axis=-1)

    @property
    def batched(self) -> bool:
        """True if the result holds a batch of problems (``z.ndim == 2``)."""
        return self.z.ndim == 2


_NEW = object.__new__


def solver_result(z, y, converged, iterations, residual, solver, network_time, status):
    """Make a :class:`QPResult` from fields already in their final form (``status`` given).

    For the solvers' hot path: the same object as ``QPResult(...)`` with these fields, made
    without the dataclass's ``__init__`` (which costs ~4 µs, about as much as a small polished
    PDNN solve; this costs ~0.4 µs).
    """
    out = _NEW(QPResult)
    out.__dict__.update(z=z, y=y, converged=converged, iterations=iterations,
                        residual=residual, solver=solver, network_time=network_time,
                        status=status)
    return out


class ValidatedQP(NamedTuple):
    """Validated QP data, always in batched form (leading batch axis of length B).

    H (B, n, n) symmetrised, c (B, n), E (B, m, n), b (B, m), z_min / z_max (B, n),
    warm_start (B, n + m) projected onto Omega or None, ``batched`` tells whether the
    caller passed a batch (results are then returned with the batch axis).
    """

    H: np.ndarray
    c: np.ndarray
    E: np.ndarray
    b: np.ndarray
    z_min: np.ndarray
    z_max: np.ndarray
    warm_start: 'np.ndarray | None'
    batched: bool

    @property
    def n(self) -> int:
        return self.c.shape[1]

    @property
    def m(self) -> int:
        return self.b.shape[1]

    @property
    def batch_size(self) -> int:
        return self.c.shape[0]


def _as_real_array(x, name):
    if x is None:
        raise QPError(f'{name} must be an array, got None')
    if np.iscomplexobj(x):
        raise QPError(f'{name} must be real, got complex values')
    try:
        arr = np.array(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise QPError(f'{name} must be a real numeric array ({exc})') from None
    return arr


def _shape_str(shape):
    return '(' + ', '.join(str(s) for s in shape) + (',)' if len(shape) == 1 else ')')


def _batch_dim(arr, name, base_shape, label):
    """Return the batch size of ``arr`` (None if unbatched) after checking its shape."""
    nb = len(base_shape)
    if arr.ndim == nb and arr.shape == base_shape:
        return None
    if arr.ndim == nb + 1 and arr.shape[1:] == base_shape:
        return arr.shape[0]
    expected = _shape_str(base_shape)
    batched = _shape_str(('B',) + base_shape)
    raise QPError(f'{name} must have shape {expected} or {batched} ({label}), '
                  f'got {_shape_str(arr.shape)}')


def _where(batched, p, i):
    return f'problem {p}, index {i}' if batched else f'index {i}'


def validate_qp(H, c, E, b, z_min, z_max, warm_start=None):  # noqa: N803
    """Check the QP data and bring it to batched float64 form.

    Parameters
    ----------
    H : array_like, shape (n, n) or (B, n, n)
        Symmetric positive semidefinite Hessian (symmetric up to
        ``SYMMETRY_TOL * max(1, max|H|)``; it is symmetrised).
    c : array_like, shape (n,) or (B, n)
        Linear cost.  ``n`` is taken from the last axis of ``c``.
    E : array_like, shape (m, n) or (B, m, n), or None
        Inequality rows ``E z <= b``; None (or an empty array) when m = 0.
    b : array_like, shape (m,) or (B, m), or None
        Right-hand side; ``m`` is taken from the last axis of ``b``.
    z_min, z_max : array_like, shape (n,) or (B, n), scalar, or None
        Box bounds; entries may be -inf / +inf (None means unbounded), not NaN;
        ``z_min <= z_max``, ``z_min < +inf``, ``z_max > -inf``.
    warm_start : array_like, shape (n,), (n + m,), (B, n) or (B, n + m), optional
        Initial z, or initial zeta = [z, y]; missing duals start at 0.  It is
        projected onto Omega (the box and y <= 0).

    Returns
    -------
    ValidatedQP
        The validated data; unbatched inputs are broadcast to the batch size B
        (B = 1 when nothing is batched).

    Raises
    ------
    QPError
        If a shape, finiteness, symmetry or bound rule is violated.
    """
    h, c, e, b, z_min, z_max = _real_arrays(H, c, E, b, z_min, z_max)
    n, m = c.shape[-1], b.shape[-1]
    nb, batched = _batch_size(((h, 'H'), (c, 'c'), (e, 'E'), (b, 'b'), (z_min, 'z_min'),
                               (z_max, 'z_max')), n, m)

    def full(arr, base):
        arr = arr if arr.ndim == len(base) + 1 else arr[None]
        return np.ascontiguousarray(np.broadcast_to(arr, (nb,) + base), dtype=np.float64)

    h = full(h, (n, n))
    c = full(c, (n,))
    e = full(e, (m, n))
    b = full(b, (m,))
    z_min = full(z_min, (n,))
    z_max = full(z_max, (n,))
    _check_values(((h, 'H'), (c, 'c'), (e, 'E'), (b, 'b')), z_min, z_max, batched)
    h = _symmetrised(h, batched)
    if warm_start is not None:
        warm_start = _projected_warm_start(warm_start, nb, z_min, z_max, m)
    return ValidatedQP(h, c, e, b, z_min, z_max, warm_start, batched)


def _real_arrays(H, c, E, b, z_min, z_max):  # noqa: N803
    """Return the arguments of :func:`validate_qp` as float64 arrays, their shapes checked.

    c 1-D or 2-D with n >= 1, b 1-D or 2-D (None: m = 0), E None only when m = 0, scalar or
    None bounds filled in (None: unbounded).
    """
    c = _as_real_array(c, 'c')
    if c.ndim not in (1, 2):
        raise QPError(f'c must have shape (n,) or (B, n), got {_shape_str(c.shape)}')
    n = c.shape[-1]
    if n == 0:
        raise QPError('c must have at least one entry (n >= 1)')
    if b is None:
        b = np.zeros(0)
    b = _as_real_array(b, 'b')
    if b.ndim not in (1, 2):
        raise QPError(f'b must have shape (m,) or (B, m), got {_shape_str(b.shape)}')
    m = b.shape[-1]
    h = _as_real_array(H, 'H')
    if E is None and m:
        raise QPError(f'E must have shape ({m}, {n}) because b has {m} entries, got None')
    e = np.zeros((0, n)) if E is None else _as_real_array(E, 'E')
    if m == 0 and e.size == 0:
        e = np.zeros((0, n))
    bounds = []
    for name, val, fill in (('z_min', z_min, -np.inf), ('z_max', z_max, np.inf)):
        if val is None:
            val = fill
        arr = _as_real_array(val, name)
        if arr.ndim == 0:
            arr = np.full(n, float(arr))
        bounds.append(arr)
    return h, c, e, b, bounds[0], bounds[1]


def _batch_size(named, n, m):
    """Return (B, batched) of the (array, name) pairs H, c, E, b, z_min, z_max (shapes checked)."""
    sizes = {}
    for (arr, name), (base, label) in zip(named, (
            ((n, n), 'n = len(c)'), ((n,), 'n = len(c)'), ((m, n), 'm = len(b), n = len(c)'),
            ((m,), 'm = len(b)'), ((n,), 'n = len(c)'), ((n,), 'n = len(c)'))):
        bd = _batch_dim(arr, name, base, label)
        if bd is not None:
            sizes[name] = bd
    if len(set(sizes.values())) > 1:
        detail = ', '.join(f'{k}: {v}' for k, v in sizes.items())
        raise QPError(f'batched arguments must share the batch size B, got {detail}')
    batched = bool(sizes)
    nb = next(iter(sizes.values())) if batched else 1
    if nb == 0:
        raise QPError('the batch size B must be >= 1, got 0')
    return nb, batched


def _check_values(named, z_min, z_max, batched):
    """Check that the (array, name) pairs are finite and the bounds are ordered, not NaN."""
    for arr, name in named:
        if not np.all(np.isfinite(arr)):
            raise QPError(f'{name} contains non-finite values (NaN or inf)')
    for name, arr in (('z_min', z_min), ('z_max', z_max)):
        if np.any(np.isnan(arr)):
            raise QPError(f'{name} contains NaN (use -inf / +inf for missing bounds)')
    bad = np.argwhere(z_min == np.inf)
    if bad.size:
        p, i = bad[0]
        raise QPError(f'z_min ({_where(batched, p, i)}) must be < +inf')
    bad = np.argwhere(z_max == -np.inf)
    if bad.size:
        p, i = bad[0]
        raise QPError(f'z_max ({_where(batched, p, i)}) must be > -inf')
    bad = np.argwhere(z_min > z_max)
    if bad.size:
        p, i = bad[0]
        raise QPError(f'z_min ({_where(batched, p, i)} = {float(z_min[p, i])!r}) must be <= '
                      f'z_max (= {float(z_max[p, i])!r})')


def _symmetrised(h, batched):
    """Return 0.5 (H + H^T) after checking that H is symmetric with a diagonal >= 0."""
    asym = np.max(np.abs(h - np.swapaxes(h, 1, 2)), axis=(1, 2))
    scale = np.maximum(1.0, np.max(np.abs(h), axis=(1, 2)))
    bad = np.flatnonzero(asym > SYMMETRY_TOL * scale)
    if bad.size:
        p = bad[0]
        where = f' (problem {p})' if batched else ''
        raise QPError(f'H must be symmetric{where}: max |H - H^T| = {asym[p]:.3e} > '
                      f'{SYMMETRY_TOL:.0e} * max(1, max |H|)')
    h = 0.5 * (h + np.swapaxes(h, 1, 2))
    diag = np.diagonal(h, axis1=1, axis2=2)
    bad = np.argwhere(diag < -SYMMETRY_TOL * scale[:, None])
    if bad.size:
        p, i = bad[0]
        raise QPError(f'H must be positive semidefinite, but its diagonal entry '
                      f'({_where(batched, p, i)}) is {float(diag[p, i])!r} < 0')
    return h


def _projected_warm_start(warm_start, nb, z_min, z_max, m):
    """Return the warm start as (B, n + m) zeta, checked, projected onto Omega."""
    n = z_min.shape[1]
    ws = _as_real_array(warm_start, 'warm_start')
    if ws.ndim not in (1, 2) or ws.shape[-1] not in (n, n + m) or (
            ws.ndim == 2 and ws.shape[0] != nb):
        raise QPError(f'warm_start must have shape ({n},) or ({n + m},) '
                      f'(z or zeta = [z, y], n = {n}, m = {m}), or ({nb}, {n}) / '
                      f'({nb}, {n + m}) for the batch, got {_shape_str(ws.shape)}')
    if not np.all(np.isfinite(ws)):
        raise QPError('warm_start contains non-finite values (NaN or inf)')
    ws = ws if ws.ndim == 2 else ws[None]
    zeta0 = np.zeros((nb, n + m))
    zeta0[:, :ws.shape[-1]] = ws
    zeta0[:, :n] = np.clip(zeta0[:, :n], z_min, z_max)
    zeta0[:, n:] = np.minimum(zeta0[:, n:], 0.0)
    return zeta0


def trusted_qp(H, c, E, b, z_min, z_max, warm_start=None):  # noqa: N803
    """Wrap QP data that is valid by construction, without the checks of :func:`validate_qp`.

    For callers that build their QPs themselves (the controller): the arrays must already be
    batched float64 of consistent shapes, finite (bounds may be infinite), with
    ``z_min <= z_max`` and a symmetric PSD ``H``; ``warm_start`` is None, (B, n) or
    (B, n + m).
    The conversions are those of :func:`validate_qp` (H symmetrised, warm start projected
    onto Omega), so the solvers return the same results; only the checks are skipped
    (about 0.1 ms per call).
    """
    h = np.asarray(H, np.float64)
    h = 0.5 * (h + np.swapaxes(h, 1, 2))
    z_min = np.asarray(z_min, np.float64)
    z_max = np.asarray(z_max, np.float64)
    if warm_start is not None:
        n, m = h.shape[1], np.shape(b)[1]
        ws = np.asarray(warm_start, np.float64)
        zeta0 = np.zeros((ws.shape[0], n + m))
        zeta0[:, :ws.shape[1]] = ws          # a z-only warm start: duals from 0
        zeta0[:, :n] = np.clip(zeta0[:, :n], z_min, z_max)
        zeta0[:, n:] = np.minimum(zeta0[:, n:], 0.0)
        warm_start = zeta0
    return ValidatedQP(h, np.asarray(c, np.float64), np.asarray(E, np.float64),
                       np.asarray(b, np.float64), z_min, z_max, warm_start, True)


def kkt_residual(data, z, y):
    """Compute the stopping residual of eq. (50) for (z, y) of the unscaled problem.

    Parameters
    ----------
    data : ValidatedQP
        Validated data (batched form).
    z : numpy.ndarray, shape (B, n)
    y : numpy.ndarray, shape (B, m)

    Returns
    -------
    numpy.ndarray, shape (B,)
        ``||P_Omega(zeta - (M zeta + eta)) - zeta||_inf`` with zeta = [z; y].
    """
    fz = (np.einsum('bij,bj->bi', data.H, z) + data.c
          - np.einsum('bji,bj->bi', data.E, y))
    fy = np.einsum('bij,bj->bi', data.E, z) - data.b
    # P(x - F) - x written as clip(-F, lo - x, hi - x) (no cancellation for large |x|).
    rz = np.minimum(np.maximum(-fz, data.z_min - z), data.z_max - z)
    ry = np.minimum(-fy, -y)
    r = np.concatenate([rz, ry], axis=1)
    return np.max(np.abs(r), axis=1)
