"""Exact condensed prediction of the two chained subsystems (batched over robots).

Subsystem 1 (eq. 13):  x1(j+1) = x1(j) + T u1(j).
Subsystem 2 (eq. 3, Euler):  xi1(j+1) = xi1(j) + T u1(j) xi2(j),  xi2(j+1) = xi2(j) + T u2(j).
Given the u1 sequence, subsystem 2 is linear time-varying in (xi, u2), so the condensed
prediction ``x_bar = f + G @ du`` is exact (no linearisation, unlike eq. 26).

Inputs are written in increment form: u(j) = u_prev + S[j] @ du, with S the (N, Nu) matrix
of ones below the diagonal that holds u constant after the control horizon.
"""

from __future__ import annotations

from dataclasses import dataclass
import functools

import numpy as np

from .reeds_shepp import compiled


@functools.lru_cache(maxsize=64)
def hold_matrix(n: int, nu: int) -> np.ndarray:
    """Return S of shape (n, nu) with u(j) = u_prev + S[j] @ du (held after nu); read-only."""
    s = np.zeros((n, nu))
    for j in range(n):
        s[j, :min(j + 1, nu)] = 1.0
    s.setflags(write=False)
    return s


@functools.lru_cache(maxsize=64)
def _lower(n: int) -> np.ndarray:
    """Lower-triangular ones (n, n), [j, i] = 1 for i <= j; read-only."""
    t = np.tril(np.ones((n, n)))
    t.setflags(write=False)
    return t


@functools.lru_cache(maxsize=64)
def _subsystem1_constants(n: int, nu: int, period: float,
                          batch: int) -> tuple[np.ndarray, ...]:
    """G (B, n, nu), T (1..n) and w_bound (B, n) of subsystem 1; read-only (broadcast)."""
    g = (_lower(n) * period) @ hold_matrix(n, nu)
    steps = period * np.arange(1, n + 1)
    w = np.arange(1, n + 1, dtype=float)
    for a in (g, steps, w):
        a.setflags(write=False)
    return np.broadcast_to(g, (batch, n, nu)), steps, np.broadcast_to(w, (batch, n))


@dataclass(frozen=True)
class Prediction:
    """Condensed prediction ``x_bar = f + G @ du`` of states k+1..k+N.

    Attributes
    ----------
    f : ndarray, shape (B, m*N)
        Free response (du = 0), states stacked per step: [x(k+1), ..., x(k+N)].
    G : ndarray, shape (B, m*N, Nu)
        Sensitivity of the stacked states to the input increments (for subsystem 1 a
        read-only broadcast view of one cached matrix, as is its ``w_bound``).
    S : ndarray, shape (N, Nu)
        Input hold matrix.
    w_bound : ndarray, shape (B, m*N)
        Worst-case effect on each predicted state of disturbances with |d| <= 1 added to
        every state at every step (multiply by d_max); used for constraint tightening.
    """

    f: np.ndarray
    G: np.ndarray
    S: np.ndarray
    w_bound: np.ndarray


def predict_subsystem1(x0: np.ndarray, u_prev: np.ndarray, n: int, nu: int,
                       period: float) -> Prediction:
    """Predict x1 over n steps.

    Parameters
    ----------
    x0 : ndarray, shape (B,)
        Current state of subsystem 1 [rad].
    u_prev : ndarray, shape (B,)
        Input applied at the previous tick (the MPC part u1*) [rad/s].
    n, nu : int
        Prediction and control horizons.
    period : float
        Sampling period T [s].
    """
    x0 = np.asarray(x0, float)
    g, steps, w = _subsystem1_constants(n, nu, float(period), x0.shape[0])
    f = x0[:, None] + steps[None, :] * np.asarray(u_prev, float)[:, None]
    return Prediction(f=f, G=g, S=hold_matrix(n, nu), w_bound=w)


def predict_subsystem2(xi0: np.ndarray, u2_prev: np.ndarray, u1_seq: np.ndarray, nu: int,
                       period: float, midpoint: np.ndarray | None = None) -> Prediction:
    """Predict (xi1, xi2) over N = u1_seq.shape[1] steps, exactly, given the u1 sequence.

    Parameters
    ----------
    xi0 : ndarray, shape (B, 2)
        Current (xi1, xi2) [m].
    u2_prev : ndarray, shape (B,)
        u2 applied at the previous tick [m/s].
    u1_seq : ndarray, shape (B, N)
        u1(k), ..., u1(k+N-1) that subsystem 1 plans (excitation included) [rad/s].
    nu : int
        Control horizon.
    period : float
        Sampling period T [s].
    midpoint : ndarray of bool, shape (B,), optional
        Robots whose xi1 moves by the midpoint rule, xi1(j+1) = xi1(j) + T u1(j) (xi2(j) +
        T u2(j) / 2): closer to the unicycle (a turn by delta while moving by s moves xi1 by
        about delta (xi2 + s / 2)) when u1 and u2 are both large, as when a robot holds the
        goal; still linear in u2 given u1.  The others: the Euler rule above.
    """
    xi0 = np.asarray(xi0, float)
    u1_seq = np.asarray(u1_seq, float)
    b, n = u1_seq.shape
    s = hold_matrix(n, nu)
    # A_j = [[1, T u1_j], [0, 1]]: the product A_j ... A_{i+1} is [[1, cs_j - cs_i], [0, 1]]
    # with cs = cumsum(T u1), so everything is closed form (no loop over the horizon):
    #   xi(j+1) = [[1, cs_j], [0, 1]] xi0 + sum_{i<=j} [T (cs_j - cs_i), T] u2(i).
    cs = np.cumsum(period * u1_seq, axis=1)                          # (B, N)
    tri = _lower(n)                                                  # [j, i]: i <= j
    diff = cs[:, :, None] - cs[:, None, :]                           # cs_j - cs_i
    gam = np.empty((b, 2 * n, n))
    if midpoint is not None and np.any(midpoint):
        half = 0.5 * period * u1_seq * np.asarray(midpoint, float)[:, None]    # (B, N): [i]
        gam[:, 0::2] = period * tri[None] * (diff + half[:, None, :])
    else:
        gam[:, 0::2] = period * tri[None] * diff
    gam[:, 1::2] = period * tri[None]
    f = np.empty((b, 2 * n))
    f[:, 0::2] = xi0[:, 0:1] + cs * xi0[:, 1:2]
    f[:, 1::2] = xi0[:, 1:2]
    f += gam.sum(axis=2) * np.asarray(u2_prev, float)[:, None]
    # Worst case of the accumulated disturbance, d_i (|d_i| <= 1 per state) entering
    # xi(i+1): |xi1 deviation| <= sum_{i<=j} (1 + |cs_j - cs_i|); |xi2 deviation| <= j+1.
    wb = np.empty((b, 2 * n))
    wb[:, 0::2] = (tri[None] * (1.0 + np.abs(diff))).sum(axis=2)
    wb[:, 1::2] = np.arange(1, n + 1)[None, :]
    return Prediction(f=f, G=gam @ s, S=s, w_bound=wb)


def add_lateral_cost(h: np.ndarray, c: np.ndarray, xi0: np.ndarray, xi2_seq: np.ndarray,
                     u1_known: np.ndarray, weight: np.ndarray, nu: int, period: float) -> None:
    """Add ``weight`` ||xi1(k+1..k+N)||^2, as a function of QP 1's increments, to H and c.

    Given xi2 over the horizon, xi1 is linear in u1: xi1(j+1) = xi1(j) + T u1(j) (xi2(j) +
    xi2(j+1)) / 2, the midpoint of the step (a turn by delta while moving by s moves xi1 by
    about delta (xi2 + s / 2)), with u1(j) = u1_known(j) + S[j] @ du (increment form, held
    after ``nu``).  In place; robots of weight 0 are left as they are.

    Parameters
    ----------
    h, c : ndarray, shapes (B, n, n) and (B, n)
        QP 1's Hessian and linear term; du are the first ``nu`` variables.
    xi0 : ndarray, shape (B, 2)
        Current (xi1, xi2) [m].
    xi2_seq : ndarray, shape (B, N + 1)
        xi2 at steps 0..N [m] (step 0 the current one).
    u1_known : ndarray, shape (B, N)
        u1 with du = 0 (the previous u1* and the excitation) [rad/s].
    weight : ndarray, shape (B,)
        Weight of xi1 per robot.
    """
    _lateral_cost(h, c, np.ascontiguousarray(xi0, float), np.ascontiguousarray(xi2_seq, float),
                  np.ascontiguousarray(u1_known, float), np.ascontiguousarray(weight, float),
                  int(nu), float(period))


@compiled
def _lateral_cost(h, c, xi0, xi2_seq, u1_known, weight, nu, period):
    n = u1_known.shape[1]
    g = np.empty((n, nu))
    f = np.empty(n)
    for b in range(h.shape[0]):
        wb = weight[b]
        if wb <= 0.0:
            continue
        acc = xi0[b, 0]
        for j in range(n):
            lever = period * 0.5 * (xi2_seq[b, j] + xi2_seq[b, j + 1])
            acc += lever * u1_known[b, j]
            f[j] = acc
            for k in range(nu):     # u1(j) holds du_0..du_min(j, nu-1)
                prev = g[j - 1, k] if j > 0 else 0.0
                g[j, k] = prev + (lever if k <= j else 0.0)
        for k in range(nu):
            ck = 0.0
            for j in range(n):
                ck += f[j] * g[j, k]
            c[b, k] += 2.0 * wb * ck
            for m in range(nu):
                hk = 0.0
                for j in range(n):
                    hk += g[j, k] * g[j, m]
                h[b, k, m] += 2.0 * wb * hk


def compile_lateral() -> None:
    """Compile (or load from the cache) :func:`add_lateral_cost`'s kernel."""
    add_lateral_cost(np.zeros((1, 2, 2)), np.zeros((1, 2)), np.zeros((1, 2)), np.zeros((1, 3)),
                     np.zeros((1, 2)), np.ones(1), 2, 0.1)
