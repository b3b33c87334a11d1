"""Elimination of separable variables around the PDNN (rmpc_controller.core.solver.elimination)."""

import importlib.util

import numpy as np
import pytest

from rmpc_controller.core.solver import elimination
from rmpc_controller.core.solver.osqp_reference import solve_qp_osqp
from rmpc_controller.core.solver.pdnn import solve_qp, trusted_solver
from rmpc_controller.core.solver.result import QPError, kkt_residual, validate_qp
from rmpc_controller.core.solver.tuning import PdnnOptions

HAS_NUMBA = importlib.util.find_spec('numba') is not None
BACKENDS = ['numpy', 'numba'] if HAS_NUMBA else ['numpy']
Z_TOL = 1e-6


def separable_qp(seed, nx=6, k=12, m=16, q_over_r=1e3, infinite=0.2):
    """Return a QP of the paper mode's form: ||f + G x + d||_Q^2 + ||x||_R^2, d boxed.

    z = [x, d] with the d's in no row and H_dd = 2Q diagonal; the x block has cond ~ Q/R.
    Some d bounds are infinite; the d box is sized so that about half the d's saturate.
    The rows are feasible at x = 0 and about a quarter of them are active at the solution.
    """
    rng = np.random.default_rng(seed)
    g = rng.standard_normal((k, nx))
    q = rng.uniform(0.5, 2.0, k) * q_over_r
    r = rng.uniform(0.5, 2.0, nx)
    f = 3.0 * rng.standard_normal(k)
    h = np.zeros((nx + k, nx + k))
    h[:nx, :nx] = 2 * (g.T @ (q[:, None] * g) + np.diag(r))
    h[nx:, :nx] = 2 * q[:, None] * g
    h[:nx, nx:] = h[nx:, :nx].T
    h[nx:, nx:] = np.diag(2 * q)
    c = np.concatenate([2 * g.T @ (q * f), 2 * q * f])
    d_max = np.abs(f) * rng.uniform(0.3, 1.7, k)
    lo = np.concatenate([np.full(nx, -2.0), -d_max])
    hi = np.concatenate([np.full(nx, 2.0), d_max])
    lo[nx:][rng.random(k) < infinite] = -np.inf
    hi[nx:][rng.random(k) < infinite] = np.inf
    ex = rng.standard_normal((m, nx))
    e = np.concatenate([ex, np.zeros((m, k))], axis=1)
    b = rng.uniform(0.05, 1.0, m)
    return h, c, e, b, lo, hi


def osqp_ref(qp):
    ref = solve_qp_osqp(*qp, eps_abs=1e-10, eps_rel=1e-10)
    assert ref.converged
    return ref


def _dist(z, ref):
    return np.linalg.norm(z - ref) / max(1.0, np.linalg.norm(ref))


# ------------------------------------------------------------------ which variables
def _mask(ops, h, e):
    keep = np.zeros(h.shape[-1], bool)
    count = ops.separable_mask(h, e, keep)
    assert count == keep.sum()
    return keep


def _ops():
    out = [elimination]
    if HAS_NUMBA:
        from rmpc_controller.core.solver import numba_kernel
        out.append(numba_kernel.ELIMINATE)
    return out


@pytest.mark.parametrize('ops', _ops(),
                         ids=lambda o: 'compiled' if o is not elimination else 'numpy')
def test_separable_variables_are_those_in_no_row_with_an_uncoupled_diagonal(ops):
    h = np.diag([1.0, 2.0, 3.0, 0.0, 5.0, 6.0])
    h[0, 1] = h[1, 0] = 0.5        # 0 and 1 coupled: only the first kept
    h[4, 2] = h[2, 4] = 0.5        # 2 in a row anyway, so 4 stays separable
    e = np.zeros((2, 6))
    e[0, 2] = 1.0                   # 2 in a row
    e[1, 5] = -1.0                  # 5 in a row; 3 has H_33 = 0
    keep = _mask(ops, h[None], e[None])
    assert keep.tolist() == [True, False, False, False, True, False]
    # batch-wide: a column that is zero in one problem only is no separable variable
    e2 = e.copy()
    e2[1, 4] = 2.0
    keep = _mask(ops, np.stack([h, h]), np.stack([e, e2]))
    assert keep.tolist() == [True, False, False, False, False, False]
    # without rows every variable with H_jj > 0 is a candidate (m = 0)
    keep = _mask(ops, h[None], np.zeros((1, 0, 6)))
    assert keep.tolist() == [True, False, True, False, False, True]


def test_no_separable_variable_or_only_such_leave_the_network_on_the_whole_problem():
    calls = []

    def network(data, options):
        calls.append(data.n)
        return 'network'
    qp = separable_qp(1)
    dense = validate_qp(qp[0], qp[1], np.ones_like(qp[2]), *qp[3:])
    assert elimination.solve(dense, None, network, elimination) == 'network' and calls == [18]
    box_only = validate_qp(np.eye(3), np.ones(3), None, None, -1.0, 1.0)
    assert elimination.solve(box_only, None, network, elimination) == 'network'
    assert calls == [18, 3]


# ------------------------------------------------------------------ the pattern QP
def test_pattern_qp_is_the_schur_complement_of_the_free_ds_with_the_fixed_ones_moved_to_c():
    h, c, e, b, lo, hi = separable_qp(2, infinite=0.0)
    data = validate_qp(h, c, e, b, lo, hi)
    nx, k = 6, 12
    keep = _mask(elimination, data.H, data.E)
    assert keep.tolist() == [False] * nx + [True] * k
    st = elimination._Rounds(data, keep, elimination, 1e-9)
    st.w[0] = True
    p = np.array([0, 1, -1] * 4, np.int8)
    st.p[0] = p
    st.x[0] = np.linspace(-1, 1, nx)
    st.y[0] = -np.arange(e.shape[0], dtype=float)
    qp = st.pattern_qp(np.arange(1))
    free, fixed = nx + np.flatnonzero(p == 0), nx + np.flatnonzero(p != 0)
    d_fixed = np.where(p > 0, hi[nx:], lo[nx:])[p != 0]
    xs = np.arange(nx)
    schur = h[np.ix_(xs, xs)] - h[np.ix_(xs, free)] @ np.linalg.solve(
        h[np.ix_(free, free)], h[np.ix_(free, xs)])
    cr = (c[xs] + h[np.ix_(xs, fixed)] @ d_fixed
          - h[np.ix_(xs, free)] @ np.linalg.solve(h[np.ix_(free, free)], c[free]))
    np.testing.assert_allclose(qp.H[0], schur, rtol=1e-12, atol=1e-9 * np.abs(schur).max())
    np.testing.assert_array_equal(qp.H[0], qp.H[0].T)
    np.testing.assert_allclose(qp.c[0], cr, rtol=1e-12, atol=1e-9 * np.abs(cr).max())
    np.testing.assert_array_equal(qp.E[0], e[:, :nx])
    np.testing.assert_array_equal(qp.b[0], b)
    np.testing.assert_array_equal(qp.warm_start[0], np.concatenate([st.x[0], st.y[0]]))
    # the pattern QP's cost is the full cost minimised over the free d's
    x = np.random.default_rng(0).standard_normal(nx)
    z = np.zeros(nx + k)
    z[:nx], z[fixed] = x, d_fixed
    z[free] = -np.linalg.solve(h[np.ix_(free, free)], c[free] + h[np.ix_(free, xs)] @ x)
    full = 0.5 * z @ h @ z + c @ z
    reduced = 0.5 * x @ qp.H[0] @ x + qp.c[0] @ x
    const = full - reduced                        # does not depend on x
    x2 = 2 * x
    z[:nx] = x2
    z[free] = -np.linalg.solve(h[np.ix_(free, free)], c[free] + h[np.ix_(free, xs)] @ x2)
    assert 0.5 * z @ h @ z + c @ z - (0.5 * x2 @ qp.H[0] @ x2 + qp.c[0] @ x2) == \
        pytest.approx(const, rel=1e-9, abs=1e-6 * abs(full))


class _Options:
    tol, max_iter = 1e-9, 100


def _network_result(xa, ya, status, its):
    na = xa.shape[0]
    return (xa, ya, None, np.full(na, its, np.int64), None, np.full(na, 0.5),
            np.full(na, status, np.int8))


def test_settle_writes_the_clipped_minimisers_the_full_residual_and_what_next():
    qp = separable_qp(3)
    data = validate_qp(*qp)
    keep = _mask(elimination, data.H, data.E)
    st = elimination._Rounds(data, keep, elimination, 1e-9)
    st.w[0] = True
    rng = np.random.default_rng(1)
    xa, ya = rng.uniform(-1, 1, (1, 6)), -rng.uniform(0, 1, (1, 16))
    st.pattern_qp(np.arange(1))            # every row worked on: slot s is row s
    p_before = st.p.copy()
    budget = st.settle(np.arange(1), _network_result(xa, ya, elimination.SOLVED, 7), _Options)
    h, c, e, b, lo, hi = qp
    d_free = -(c[6:] + h[6:, :6] @ xa[0]) / np.diag(h)[6:]
    d = np.clip(d_free, lo[6:], hi[6:])
    z, _, conv, its, res, ntime, status = st.out
    np.testing.assert_allclose(z[0], np.concatenate([xa[0], d]), rtol=1e-13, atol=1e-13)
    assert res[0] == pytest.approx(kkt_residual(data, z[:1], ya)[0], rel=1e-12)
    assert its[0] == 7 and ntime[0] == 0.5
    assert st.p[0].tolist() == np.where(d_free > hi[6:], 1, np.where(d_free < lo[6:], -1, 0)
                                        ).tolist()
    moved = (st.p != p_before).any()
    # a random point is no solution: another round if the pattern moved, else the full QP
    assert res[0] > 1e-9 and not conv[0]
    assert st.code[0] == (1 if moved else 2)
    assert budget == (_Options.max_iter - 7 if moved else -1)
    # at the solution it is done
    ref = osqp_ref(qp)
    st2 = elimination._Rounds(data, keep, elimination, 1e-9)
    st2.w[0] = True
    st2.pattern_qp(np.arange(1))
    st2.settle(np.arange(1), _network_result(ref.z[None, :6], ref.y[None], elimination.SOLVED, 3),
               _Options)
    assert st2.code[0] == 0 and st2.out[2][0] and st2.out[6][0] == elimination.SOLVED
    assert st2.out[4][0] <= 1e-7


@pytest.mark.kernel
@pytest.mark.skipif(not HAS_NUMBA, reason='numba missing')
def test_compiled_and_numpy_elimination_functions_agree():
    from rmpc_controller.core.solver import numba_kernel
    qps = [separable_qp(10 + s) for s in range(3)]
    data = validate_qp(*(np.stack(a) for a in zip(*qps)),
                       warm_start=np.random.default_rng(2).uniform(-1, 1, (3, 18 + 16)))
    out = []
    for ops in (elimination, numba_kernel.ELIMINATE):
        keep = _mask(ops, data.H, data.E)
        st = elimination._Rounds(data, keep, ops, 1e-9)
        start = (st.x.copy(), st.y.copy(), st.p.copy(), st.w.copy())
        active = np.array([0, 2])
        qp = st.pattern_qp(active)
        xa = qp.warm_start[:, :6] * 0.5
        ya = np.minimum(qp.warm_start[:, 6:], 0.0)
        budget = st.settle(active, _network_result(xa, ya, elimination.MAX_ITER, 4), _Options)
        out.append((keep, *start, *(a[:2].copy() for a in qp[:7]), budget, st.code[:2].copy(),
                    *(a.copy() for a in st.out), st.p.copy(), st.w.copy(), st.changes.copy(),
                    st.kept.copy()))
    for a, b in zip(*out):
        np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-12)


# ------------------------------------------------------------------ solves
@pytest.mark.slow
@pytest.mark.parametrize('backend', BACKENDS)
def test_elimination_matches_osqp_on_paper_like_qps(backend):
    worst = 0.0
    for seed in range(12):
        qp = separable_qp(100 + seed, q_over_r=10.0 ** (1 + seed % 4))
        ref = osqp_ref(qp)
        res = solve_qp(*qp, backend=backend, options=PdnnOptions(polish=False))
        assert res.converged and res.status == 'solved', seed
        data = validate_qp(*qp)
        assert res.residual <= 1e-9
        # recomputed in numpy's summation order (the fallback's network evaluates its own)
        assert kkt_residual(data, res.z[None], res.y[None])[0] <= 2e-9
        worst = max(worst, _dist(res.z, ref.z))
    assert worst <= Z_TOL


@pytest.mark.parametrize('backend', BACKENDS)
def test_rows_are_worked_on_only_when_needed(backend, monkeypatch):
    h, c, e, b, lo, hi = separable_qp(11)
    rows = []
    real = elimination._Rounds.pattern_qp

    def counted(self, active):
        qp = real(self, active)
        rows.append(qp.E.shape[1])
        return qp
    monkeypatch.setattr(elimination._Rounds, 'pattern_qp', counted)
    loose = solve_qp(h, c, e, b + 100.0, lo, hi, backend=backend,
                     options=PdnnOptions(polish=False))
    assert loose.converged and set(rows) == {0}   # no row active: the network without rows
    assert np.all(loose.y == 0.0)
    assert _dist(loose.z, osqp_ref((h, c, e, b + 100.0, lo, hi)).z) <= Z_TOL
    rows.clear()
    tight = solve_qp(h, c, e, b, lo, hi, backend=backend, options=PdnnOptions(polish=False))
    ref = osqp_ref((h, c, e, b, lo, hi))
    active = int(np.sum(ref.y < -1e-8))
    assert tight.converged and active > 0
    assert rows[0] < e.shape[0] and active <= rows[-1] < e.shape[0]   # added when violated
    assert _dist(tight.z, ref.z) <= Z_TOL


@pytest.mark.slow
@pytest.mark.parametrize('backend', BACKENDS)
def test_elimination_on_and_off_and_polished_agree(backend):
    for seed in range(4):
        qp = separable_qp(200 + seed, q_over_r=30.0)
        on = solve_qp(*qp, backend=backend, options=PdnnOptions(polish=False, eliminate='on'))
        off = solve_qp(*qp, backend=backend, options=PdnnOptions(polish=False, eliminate='off'))
        polished = solve_qp(*qp, backend=backend, options=PdnnOptions(eliminate='on'))
        for res in (on, off, polished):
            assert res.converged
        assert _dist(on.z, off.z) <= Z_TOL and _dist(polished.z, off.z) <= Z_TOL
        np.testing.assert_allclose(on.y, off.y, atol=1e-5 * max(1, np.abs(off.y).max()))


@pytest.mark.parametrize('backend', BACKENDS)
def test_elimination_warm_started_from_the_solution_takes_one_round(backend, monkeypatch):
    qp = separable_qp(7)
    first = solve_qp(*qp, backend=backend, options=PdnnOptions(polish=False))
    rounds = []
    real = elimination._Rounds.pattern_qp

    def counted(self, active):
        rounds.append(active.size)
        return real(self, active)
    monkeypatch.setattr(elimination._Rounds, 'pattern_qp', counted)
    again = solve_qp(*qp, backend=backend, warm_start=first.zeta,
                     options=PdnnOptions(polish=False))
    assert again.converged and len(rounds) == 1
    assert _dist(again.z, first.z) <= 1e-8


@pytest.mark.slow
@pytest.mark.parametrize('backend', BACKENDS)
def test_batched_elimination_agrees_with_single_solves(backend):
    # the problems of a batch share its rounds (rows 0 <= 1 pad the ones with fewer working
    # rows, the window is the batch's), so the paths differ: the points agree to tolerance
    qps = [separable_qp(300 + s) for s in range(5)]
    batch = solve_qp(*(np.stack(a) for a in zip(*qps)), backend=backend,
                     options=PdnnOptions(polish=False))
    assert batch.converged.all() and (batch.status == 'solved').all()
    for i, qp in enumerate(qps):
        single = solve_qp(*qp, backend=backend, options=PdnnOptions(polish=False))
        assert single.converged
        assert _dist(batch.z[i], single.z) <= 1e-7
        assert batch.residual[i] <= 1e-9


@pytest.mark.slow
@pytest.mark.parametrize('backend', BACKENDS)
def test_trusted_solver_with_elimination_equals_solve_qp(backend):
    qps = [separable_qp(400 + s) for s in range(3)]
    solve = trusted_solver(backend=backend, reuse=True, options=PdnnOptions(polish=False))
    warm = None
    for qp in qps:
        args = [np.asarray(a, float)[None] for a in qp]
        got = solve(*args, warm)
        want = solve_qp(*qp, backend=backend,
                        warm_start=None if warm is None else warm[0],
                        options=PdnnOptions(polish=False))
        np.testing.assert_array_equal(got.z[0], want.z)
        assert got.iterations[0] == want.iterations and got.status[0] == want.status
        warm = got.zeta.copy()


@pytest.mark.parametrize('backend', BACKENDS)
def test_infeasible_rows_are_reported_through_the_pattern_qp(backend):
    h, c, e, b, lo, hi = separable_qp(5)
    e[1] = -e[0]
    b[1] = -b[0] - 1.0                  # e0 x <= b0 and e0 x >= b0 + 1
    res = solve_qp(h, c, e, b, lo, hi, backend=backend, options=PdnnOptions(polish=False))
    assert res.status == 'infeasible' and not res.converged
    assert np.all(np.isfinite(res.z)) and np.all(np.isfinite(res.y))


@pytest.mark.parametrize('backend', BACKENDS)
def test_unbounded_problem_falls_back_to_the_full_network(backend):
    h, c, e, b, lo, hi = separable_qp(6, m=4)
    n = h.shape[0]
    hh = np.zeros((n + 1, n + 1))
    hh[:n, :n] = h                       # a last variable without cost curvature ...
    cc = np.append(c, -1.0)              # ... decreasing the cost ...
    ee = np.concatenate([e, np.zeros((4, 1))], axis=1)
    lo2, hi2 = np.append(lo, -np.inf), np.append(hi, np.inf)   # ... without bounds
    res = solve_qp(hh, cc, ee, b, lo2, hi2, backend=backend,
                   options=PdnnOptions(polish=False, max_iter=5000))
    assert res.status == 'unbounded' and not res.converged
    assert res.iterations <= 5000


@pytest.mark.parametrize('backend', BACKENDS)
def test_the_iteration_cap_counts_every_network_solve(backend):
    qp = separable_qp(8, q_over_r=1e5)
    for cap in (0, 3, 40):
        res = solve_qp(*qp, backend=backend, options=PdnnOptions(polish=False, max_iter=cap))
        assert res.iterations <= cap
        if not res.converged:
            assert res.status == 'max_iter'


def test_eliminate_option_is_validated():
    qp = separable_qp(9)
    with pytest.raises(QPError, match='eliminate'):
        solve_qp(*qp, options=PdnnOptions(eliminate='yes'))
    with pytest.raises(QPError, match='eliminate'):
        trusted_solver(options=PdnnOptions(eliminate=True))


@pytest.mark.kernel
@pytest.mark.skipif(not HAS_NUMBA, reason='numba missing')
def test_qps_without_separable_variables_go_straight_into_the_kernel():
    # the network's runner (reuse: one result overwritten) for them, new results otherwise
    solve = trusted_solver(backend='numba', reuse=True, options=PdnnOptions(polish=False))
    rng = np.random.default_rng(3)
    dense = []
    for _ in range(2):
        h, c, e, b, lo, hi = separable_qp(int(rng.integers(1000)))
        e = e + 0.1                                   # every column in a row
        dense.append([np.asarray(a, float)[None] for a in (h, c, e, b, lo, hi)])
    first = solve(*dense[0])
    z_first = first.z.copy()
    second = solve(*dense[1])
    assert second is first and not np.array_equal(second.z, z_first)
    np.testing.assert_array_equal(
        second.z[0], solve_qp(*(a[0] for a in dense[1]), backend='numba',
                              options=PdnnOptions(polish=False)).z)
    sep = [np.asarray(a, float)[None] for a in separable_qp(12)]
    assert solve(*sep) is not solve(*sep)


@pytest.mark.kernel
@pytest.mark.skipif(not HAS_NUMBA, reason='numba missing')
def test_trusted_elimination_reads_h_as_passed_and_equals_the_checked_path():
    # H off its symmetry by rounding and a z-only warm start: the trusted path reads
    # 0.5 (H + H') where it needs it, the checked path symmetrises first; the same numbers
    h, c, e, b, lo, hi = separable_qp(13)
    rng = np.random.default_rng(4)
    skew = h + 1e-12 * np.abs(h).max() * np.triu(rng.standard_normal(h.shape), 1)
    warm = rng.uniform(-0.5, 0.5, h.shape[0])
    args = [np.asarray(a, float)[None] for a in (skew, c, e, b, lo, hi)]
    fast = trusted_solver(backend='numba', options=PdnnOptions(polish=False))(*args, warm[None])
    checked = solve_qp(skew, c, e, b, lo, hi, backend='numba', warm_start=warm,
                       options=PdnnOptions(polish=False))
    np.testing.assert_array_equal(fast.z[0], checked.z)
    np.testing.assert_array_equal(fast.y[0], checked.y)
    assert fast.iterations[0] == checked.iterations and checked.converged
