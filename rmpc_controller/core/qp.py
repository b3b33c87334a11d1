"""QP data of one subsystem's MPC problem, in the three robust modes (batched).

Every QP is written as  minimize 1/2 z'Hz + c'z  s.t.  E z <= b,  z_min <= z <= z_max
(paper-notes decision 3: H is the true Hessian, box bounds stay out of E).

Modes
-----
``none`` (eq. 28)
    z = du;  cost ||f + G du||_Q^2 + ||du||_R^2.
``paper`` (eqs. 43-46)
    z = [du, d];  the predicted states are f + G du + d (eq. 41) with d in [-d_max, d_max],
    the cost is ||f + G du + d||_Q^2 + ||du||_R^2 and the state rows do not contain d, as in
    (44).  Minimising over d is optimistic: the solver picks the disturbance that helps.
``tightened``
    z = du;  the nominal cost, and the state bounds shrunk by the worst-case accumulated
    effect of disturbances |d| <= d_max over the horizon, so that they hold for every such
    disturbance sequence.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .prediction import Prediction

MODES = ('none', 'paper', 'tightened')


@dataclass(frozen=True)
class QPData:
    """Batched QP arrays; z = [du (nu), d (n_dist)].

    Shapes: H (B, n, n), c (B, n), E (B, m, n), b (B, m), z_min / z_max (B, n).  The rows
    are [input rows (2 nu), state rows (n_state), extra rows (e.g. the velocity rows)].
    """

    H: np.ndarray
    c: np.ndarray
    E: np.ndarray
    b: np.ndarray
    z_min: np.ndarray
    z_max: np.ndarray
    nu: int
    n_state: int = 0

    @property
    def n_dist(self) -> int:
        """Number of disturbance variables (paper mode), else 0."""
        return self.H.shape[-1] - self.nu

    def take(self, i: int) -> 'QPData':
        """Problem ``i`` of the batch, keeping a batch dimension of one."""
        s = slice(i, i + 1)
        return QPData(self.H[s], self.c[s], self.E[s], self.b[s], self.z_min[s],
                      self.z_max[s], self.nu, self.n_state)

    def input_rows_only(self) -> 'QPData':
        """Return the same QP with only the input rows (state and extra rows dropped)."""
        keep = 2 * self.nu
        return QPData(self.H, self.c, self.E[:, :keep], self.b[:, :keep], self.z_min,
                      self.z_max, self.nu, 0)

    def without_state_rows(self) -> 'QPData':
        """Return the same QP with the state rows dropped (input and extra rows kept)."""
        keep = np.r_[0:2 * self.nu, 2 * self.nu + self.n_state:self.E.shape[1]]
        return QPData(self.H, self.c, self.E[:, keep], self.b[:, keep], self.z_min,
                      self.z_max, self.nu, 0)

    def violation(self, z: np.ndarray) -> np.ndarray:
        """Largest violation of the rows and the box by z (B, n); shape (B,)."""
        parts = [self.z_min - z, z - self.z_max]
        if self.E.shape[1]:
            parts.append(np.matmul(self.E, z[:, :, None])[:, :, 0] - self.b)
        worst = np.concatenate(parts, axis=1).max(axis=1)
        return np.maximum(worst, 0.0, out=worst)


def build_qp(pred: Prediction, weights: np.ndarray, r: float, u_prev: np.ndarray,
             u_offset: np.ndarray, u_max: float, du_max: float, x_lo: np.ndarray,
             x_hi: np.ndarray, mode: str = 'none', d_max: float = 0.0,
             extra_rows: np.ndarray | None = None,
             extra_rhs: np.ndarray | None = None,
             x_ref: np.ndarray | None = None) -> QPData:
    """Build the QP of one subsystem.

    Parameters
    ----------
    pred : Prediction
        Condensed prediction (f (B, mN), G (B, mN, Nu), S (N, Nu)).
    weights : ndarray, shape (B, mN)
        Diagonal of Q over the stacked predicted states.
    r : float
        Weight R of every input increment.
    u_prev : ndarray, shape (B,)
        Previous input (the decision's base value).
    u_offset : ndarray, shape (B, Nu)
        Known term added to the input before its bound is checked (the excitation when the
        bound is on u1 = u1* + lambda exp(-alpha t)); zeros otherwise.
    u_max, du_max : float
        Symmetric bounds of the input (over the control horizon) and of its increments.
    x_lo, x_hi : ndarray, shape (B, mN)
        Bounds of the predicted states.
    mode : {'none', 'paper', 'tightened'}
        Robust formulation (module docstring).
    d_max : float
        Disturbance bound per state and step.
    extra_rows, extra_rhs : ndarray, shape (B, k, Nu) and (B, k), optional
        Further rows ``extra_rows @ du <= extra_rhs`` (e.g. the velocity constraint).
    x_ref : ndarray, shape (B, mN), optional
        Reference of the predicted states in the cost, ||x - x_ref||_Q^2 (default 0); the
        state bounds stay on x.
    """
    if mode not in MODES:
        raise ValueError(f'mode (={mode!r}) must be one of {MODES}')
    f, g, s = pred.f, pred.G, pred.S
    bsz, mn, nu = g.shape
    paper = mode == 'paper'
    n = nu + mn if paper else nu                             # z = [du, d] or du
    q = np.asarray(weights, float)
    gq = g * q[:, :, None]                                   # Q G
    h = np.zeros((bsz, n, n)) if paper else np.empty((bsz, n, n))
    np.matmul(np.swapaxes(g, 1, 2), gq, out=h[:, :nu, :nu])
    _diagonal(h)[:, :nu] += r
    h[:, :nu, :nu] *= 2.0
    c = np.empty((bsz, n))
    fc = f if x_ref is None else f - x_ref                   # cost on x - x_ref
    np.multiply(2.0, np.matmul(fc[:, None, :], gq)[:, 0], out=c[:, :nu])
    base = np.asarray(u_prev, float)[:, None] + np.asarray(u_offset, float)
    lo, hi = np.asarray(x_lo, float), np.asarray(x_hi, float)
    if mode == 'tightened':
        shrink = d_max * pred.w_bound
        lo, hi = lo + shrink, hi - shrink
    # rows [S; -S; G; -G; extra] du <= [u_max - base; u_max + base; hi - f; f - lo; extra]
    # (in paper mode the d columns of E are zero: the state rows do not contain d, eq. 44)
    n_extra = 0 if extra_rows is None else extra_rows.shape[1]
    m = 2 * nu + 2 * mn + n_extra
    e = np.zeros((bsz, m, n)) if paper else np.empty((bsz, m, n))
    b = np.empty((bsz, m))
    su = s[:nu]
    e[:, :nu, :nu] = su
    np.negative(su, out=e[:, nu:2 * nu, :nu])
    e[:, 2 * nu:2 * nu + mn, :nu] = g
    np.negative(g, out=e[:, 2 * nu + mn:2 * nu + 2 * mn, :nu])
    np.subtract(u_max, base, out=b[:, :nu])
    np.add(u_max, base, out=b[:, nu:2 * nu])
    np.subtract(hi, f, out=b[:, 2 * nu:2 * nu + mn])
    np.subtract(f, lo, out=b[:, 2 * nu + mn:2 * nu + 2 * mn])
    if n_extra:
        e[:, 2 * nu + 2 * mn:, :nu] = extra_rows
        b[:, 2 * nu + 2 * mn:] = extra_rhs
    zmin = np.full((bsz, n), -du_max)
    zmax = np.full((bsz, n), du_max)
    if paper:   # x = f + G du + d:  cost ||f + G du + d||_Q^2 + ||du||_R^2
        np.multiply(2.0, gq, out=h[:, nu:, :nu])
        h[:, :nu, nu:] = np.swapaxes(h[:, nu:, :nu], 1, 2)
        _diagonal(h)[:, nu:] = 2.0 * q
        np.multiply(2.0 * q, fc, out=c[:, nu:])
        zmin[:, nu:] = -d_max
        zmax[:, nu:] = d_max
    return QPData(h, c, e, b, zmin, zmax, nu, 2 * mn)


def _diagonal(a: np.ndarray) -> np.ndarray:
    """Writable view (B, n) of the diagonals of a contiguous batch of n x n matrices."""
    n = a.shape[-1]
    return a.reshape(a.shape[0], n * n)[:, ::n + 1]
