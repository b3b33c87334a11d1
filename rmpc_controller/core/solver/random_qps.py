"""Random convex QPs with a known answer, for the solver tests and ``rmpc_bench --random-qps``.

Every generator returns a :class:`RandomQP`: the data of

    minimize    1/2 z^T H z + c^T z
    subject to  E z <= b,   z_min <= z <= z_max

(the convention of :mod:`rmpc_controller.core.solver.result`), the expected status
(``'solved'``, ``'infeasible'`` or ``'unbounded'``) and, for a solvable instance, a KKT point
``z_star`` built first: the solution is chosen, then an active set (rows of E and bounds,
some of them *weakly* active, i.e. active with a zero multiplier: degenerate, no strict
complementarity, and, for ``degenerate=True``, more active rows than free variables, so
that LICQ fails), then multipliers, and c is set so that the KKT conditions hold
(stationarity ``H z* + c + E^T lam + w = 0``).  H has the eigenvalues ``logspace(0,
-log10(cond), n)`` (times a random scale), in a random orthogonal basis; ``semidefinite``
sets some of them to zero (merely convex; z* is then one of the solutions).  Bounds are
partly infinite.

Infeasible instances add two contradictory rows (``a^T z <= t`` and ``-a^T z <= -t - 1``)
or a row that no point of the box meets; unbounded ones have an H with a null direction v
along which the cost decreases and no constraint binds (free bounds on the support of v,
``E v <= 0``).

This is the construction of Lenard & Minkoff, "Randomly generated test problems for
positive definite quadratic programming" (ACM TOMS 10, 1984) and of the random QPs of the
OSQP benchmarks (Stellato et al., Math. Prog. Comp. 12, 2020), with degenerate and
infinite-bound variants.  Only numpy is imported.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ['RandomQP', 'random_qp', 'random_suite', 'KINDS']

#: Kinds of :func:`random_qp`.
KINDS = ('solved', 'semidefinite', 'degenerate', 'infeasible', 'unbounded')


@dataclass(frozen=True)
class RandomQP:
    """One random QP: data, expected status, a solution (None unless solvable), label."""

    H: np.ndarray
    c: np.ndarray
    E: np.ndarray
    b: np.ndarray
    z_min: np.ndarray
    z_max: np.ndarray
    status: str
    z_star: np.ndarray | None
    cond: float
    kind: str

    @property
    def args(self):
        """(H, c, E, b, z_min, z_max), the positional arguments of the solvers."""
        return self.H, self.c, self.E, self.b, self.z_min, self.z_max

    @property
    def n(self) -> int:
        return int(self.c.shape[0])

    @property
    def m(self) -> int:
        return int(self.b.shape[0])


def _orthogonal(rng, n):
    q, r = np.linalg.qr(rng.standard_normal((n, n)))
    return q * np.sign(np.diag(r))


def _hessian(rng, n, cond, zeros=0):
    eig = np.logspace(0.0, -np.log10(cond), n) * 10.0 ** rng.uniform(-1.0, 1.0)
    if zeros:
        eig[rng.choice(n, zeros, replace=False)] = 0.0
    q = _orthogonal(rng, n)
    h = (q * eig) @ q.T
    return 0.5 * (h + h.T)


def _bounds(rng, n, z, free_fraction):
    """Box around z: each side finite (z active there or not) or infinite."""
    width = rng.uniform(0.1, 2.0, n)
    lo = z - width * rng.uniform(0.0, 1.0, n)
    hi = z + width * rng.uniform(0.0, 1.0, n)
    lo[rng.random(n) < free_fraction] = -np.inf
    hi[rng.random(n) < free_fraction] = np.inf
    return lo, hi


def random_qp(rng: np.random.Generator, n: int, m: int, cond: float = 10.0,
              kind: str = 'solved', inf_fraction: float = 0.3) -> RandomQP:
    """One random QP of ``kind`` (see :data:`KINDS` and the module docstring).

    Parameters
    ----------
    rng : numpy.random.Generator
    n, m : int
        Variables and rows of E (m >= 2 for 'infeasible').
    cond : float
        Condition number of H (of its nonzero part for 'semidefinite' / 'unbounded').
    kind : str
        One of :data:`KINDS`.
    inf_fraction : float
        Probability that a bound side is infinite.
    """
    if kind not in KINDS:
        raise ValueError(f'kind must be one of {KINDS}, got {kind!r}')
    zeros = 0
    if kind in ('semidefinite', 'unbounded'):
        zeros = max(1, n // 4)
    h = _hessian(rng, n, cond, zeros)
    e = rng.standard_normal((m, n)) * 10.0 ** rng.uniform(-0.5, 0.5, (m, 1))
    if m and rng.random() < 0.3:        # some sparse rows, as in MPC constraint matrices
        e *= rng.random((m, n)) < 0.4
    z = rng.standard_normal(n)
    lo, hi = _bounds(rng, n, z, inf_fraction)
    # active bounds: put z on some finite sides
    at_lo = np.isfinite(lo) & (rng.random(n) < 0.2)
    at_hi = np.isfinite(hi) & ~at_lo & (rng.random(n) < 0.2)
    z[at_lo] = lo[at_lo]
    z[at_hi] = hi[at_hi]
    free = ~(at_lo | at_hi)
    # active rows: at most the free variables, more (weakly active) when degenerate
    n_act = int(rng.integers(0, max(1, min(m, int(free.sum()))) + 1)) if m else 0
    if kind == 'degenerate' and m:
        n_act = min(m, int(free.sum()) + int(rng.integers(1, 4)))
    act = np.zeros(m, bool)
    act[rng.choice(m, n_act, replace=False)] = True
    slack = np.where(act, 0.0, rng.uniform(0.01, 1.0, m) * 10.0 ** rng.uniform(-2, 0, m))
    b = e @ z + slack
    lam = np.where(act, rng.uniform(0.0, 2.0, m), 0.0)
    weak = act & (rng.random(m) < (0.5 if kind == 'degenerate' else 0.15))
    if kind == 'degenerate':
        # rows beyond the free count are weakly active (zero multipliers)
        extra = np.flatnonzero(act)[int(free.sum()):]
        weak[extra] = True
    lam[weak] = 0.0
    w = np.zeros(n)                       # box multipliers: w <= 0 at lo, >= 0 at hi
    w[at_lo] = -rng.uniform(0.0, 2.0, int(at_lo.sum()))
    w[at_hi] = rng.uniform(0.0, 2.0, int(at_hi.sum()))
    w[(at_lo | at_hi) & (rng.random(n) < 0.15)] = 0.0
    c = -(h @ z) - e.T @ lam - w
    status, z_star = 'solved', z
    if kind == 'infeasible':
        e, b, lo, hi = _make_infeasible(rng, e, b, lo, hi, z)
        status, z_star = 'infeasible', None
    elif kind == 'unbounded':
        h, c, e, b, lo, hi = _make_unbounded(rng, h, c, e, b, lo, hi)
        status, z_star = 'unbounded', None
    return RandomQP(h, c, e, b, lo, hi, status, z_star, float(cond), kind)


def _make_infeasible(rng, e, b, lo, hi, z):
    m, n = e.shape
    a = rng.standard_normal(n)
    if rng.random() < 0.5 or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        # a^T z <= t and a^T z >= t + gap
        t = a @ z
        gap = 10.0 ** rng.uniform(-2, 0)
        e = np.vstack([e[:-2], a, -a]) if m >= 2 else np.vstack([a, -a])
        b = np.concatenate([b[:-2], [t, -t - gap]]) if m >= 2 else np.array([t, -t - gap])
    else:
        # a^T z <= min over the box of a^T z - gap
        low = np.sum(np.where(a > 0, a * lo, a * hi))
        e = e.copy()
        b = b.copy()
        e[-1] = a
        b[-1] = low - 10.0 ** rng.uniform(-2, 0)
    return e, b, lo, hi


def _make_unbounded(rng, h, c, e, b, lo, hi):
    n = h.shape[0]
    w, q = np.linalg.eigh(h)
    v = q[:, int(np.argmin(w))]                 # H v = 0 (to rounding)
    v[np.abs(v) < 1e-12] = 0.0
    hv = h - np.outer(h @ v, v) - np.outer(v, h @ v) + (v @ h @ v) * np.outer(v, v)
    h = 0.5 * (hv + hv.T)                       # null direction exact to rounding
    lo = np.where(v < 0, -np.inf, lo)
    hi = np.where(v > 0, np.inf, hi)
    # rows: make E v <= 0 by flipping the sign of rows with E v > 0 and shifting b
    ev = e @ v
    flip = ev > 0
    z0 = np.clip(np.zeros(n), lo, hi)
    e = np.where(flip[:, None], -e, e)
    b = np.maximum(np.where(flip, -b, b), e @ z0 + 0.1)
    c = c - (1.0 + abs(c @ v)) * v * 10.0 ** rng.uniform(-1, 1) - (c @ v) * v
    return h, c, e, b, lo, hi


def random_suite(count: int, seed: int = 0, *, n_max: int = 50, m_max: int = 200,
                 cond_max: float = 1e6, kinds=KINDS, weights=None) -> list[RandomQP]:
    """``count`` random QPs over the size, conditioning and kind ranges (reproducible).

    n is drawn log-uniformly in [1, n_max] (at least 2 for 'unbounded'), m log-uniformly in
    [0, m_max] (m = 0 in one case of ten; at least 2 for 'infeasible'), cond log-uniformly in
    [1, cond_max]; ``weights`` (default 0.55 solved, 0.15 semidefinite, 0.15 degenerate,
    0.075 infeasible, 0.075 unbounded) picks the kind.
    """
    rng = np.random.default_rng(seed)
    if weights is None:
        table = {'solved': 0.55, 'semidefinite': 0.15, 'degenerate': 0.15,
                 'infeasible': 0.075, 'unbounded': 0.075}
        weights = [table[k] for k in kinds]
    p = np.asarray(weights, float) / np.sum(weights)
    out = []
    for _ in range(count):
        kind = kinds[int(rng.choice(len(kinds), p=p))]
        n = int(np.clip(np.round(np.exp(rng.uniform(0.0, np.log(n_max)))), 1, n_max))
        if kind in ('unbounded', 'semidefinite'):
            n = max(n, 2)
        m = 0 if rng.random() < 0.1 else int(np.clip(
            np.round(np.exp(rng.uniform(0.0, np.log(m_max)))), 1, m_max))
        if kind == 'infeasible':
            m = max(m, 2)
        if kind == 'degenerate':
            m = max(m, 1)
        cond = float(np.exp(rng.uniform(0.0, np.log(cond_max))))
        out.append(random_qp(rng, n, m, cond, kind))
    return out
