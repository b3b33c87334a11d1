"""Tests of the PDNN QP solver, with OSQP as the reference for every PDNN solve."""

import dataclasses
import functools
import importlib.util
import os
import subprocess
import sys

import numpy as np
import pytest

from rmpc_controller.core.solver.osqp_reference import OsqpSolver, solve_qp_osqp
from rmpc_controller.core.solver.pdnn import get_solver, solve_qp
from rmpc_controller.core.solver.result import QPError, QPResult, kkt_residual, validate_qp
from rmpc_controller.core.solver.tuning import PdnnOptions

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
Z_TOL = 1e-6          # required agreement of z with OSQP (infinity norm)


def random_qp(n, m, seed):
    """Strictly convex QP of the controller's sizes with active rows and infinite bounds.

    z = 0 is feasible (inside the box, b > 0); the unconstrained optimum z0 violates
    row 0 by construction and about a fifth of the other rows.
    """
    rng = np.random.default_rng(seed)
    g = rng.standard_normal((n, n))
    h = g.T @ g / n + 0.1 * np.eye(n)
    c = rng.standard_normal(n)
    z0 = -np.linalg.solve(h, c)
    sc = np.maximum(np.abs(z0), 0.5)
    z_min = -sc * rng.uniform(0.5, 1.5, n)
    z_max = sc * rng.uniform(0.5, 1.5, n)
    z_min[rng.random(n) < 0.3] = -np.inf
    z_max[rng.random(n) < 0.3] = np.inf
    e = rng.standard_normal((m, n))
    b = np.zeros(m)
    if m:
        ez = e @ z0
        if ez[0] < 0:
            e[0] = -e[0]
            ez[0] = -ez[0]
        s = max(np.std(ez), 1e-3)
        b = np.maximum(ez + s * (0.8 + rng.standard_normal(m)), 0.05 * s)
        b[0] = max(0.5 * ez[0], 0.05 * s)
    return h, c, e, b, z_min, z_max


def osqp_ref(qp):
    ref = solve_qp_osqp(*qp, eps_abs=1e-10, eps_rel=1e-10)
    assert ref.converged
    return ref


SIZES = [(n, m) for n in (2, 5, 10, 30, 60) for m in (0, 4, 20, 120)]


@pytest.mark.parametrize('n,m', SIZES)
def test_random_qps_match_osqp(n, m):
    for seed in (n * 1000 + m, n * 1000 + m + 1):
        qp = random_qp(n, m, seed)
        ref = osqp_ref(qp)
        res = solve_qp(*qp)
        assert res.converged
        assert res.solver == 'pdnn'
        assert res.residual <= 1e-9
        assert np.max(np.abs(res.z - ref.z)) <= Z_TOL
        assert res.z.shape == (n,) and res.y.shape == (m,)
        assert np.all(np.isfinite(res.z)) and np.all(np.isfinite(res.y))
        if m:
            active = (qp[2] @ ref.z - qp[3] > -1e-8).sum()
            at_box = ((ref.z - qp[4] < 1e-8) | (qp[5] - ref.z < 1e-8)).sum()
            assert active + at_box >= 1      # the unconstrained optimum was cut off


def test_other_step_rules_and_scalings_match_osqp():
    qp = random_qp(10, 20, 7)
    ref = osqp_ref(qp)
    for kw in (dict(step='adaptive'), dict(accel='none'),
               dict(step='adaptive', accel='none'), dict(scaling='none'),
               dict(memory=3)):
        res = solve_qp(*qp, options=PdnnOptions(**kw))
        assert res.converged, kw
        assert np.max(np.abs(res.z - ref.z)) <= Z_TOL, kw


def test_projection_onto_box_is_analytic():
    p = np.array([3.0, -2.0, 0.5, -7.0, 4.0])
    lo = np.array([-1.0, -1.0, -1.0, -np.inf, 0.0])
    hi = np.array([1.0, 1.0, np.inf, 2.0, np.inf])
    res = solve_qp(np.eye(5), -p, None, None, lo, hi)
    assert res.converged
    np.testing.assert_allclose(res.z, np.clip(p, lo, hi), atol=1e-9)
    assert res.y.shape == (0,)


def test_projection_onto_half_space_is_analytic():
    p = np.array([2.0, 1.0, -1.0])
    a = np.array([1.0, 2.0, 2.0])
    beta = 0.5
    lam = max(0.0, (a @ p - beta) / (a @ a))
    res = solve_qp(np.eye(3), -p, a[None], [beta], None, None)
    assert res.converged
    np.testing.assert_allclose(res.z, p - lam * a, atol=1e-9)
    # Convention: y <= 0 and z - p - E^T y = 0, so y = -lambda.
    np.testing.assert_allclose(res.y, [-lam], atol=1e-8)
    ref = osqp_ref((np.eye(3), -p, a[None], np.array([beta]), None, None))
    np.testing.assert_allclose(ref.y, res.y, atol=1e-8)


def check_kkt(qp, z, y, tol):
    h, c, e, b, lo, hi = qp
    assert np.all(y <= tol)                                  # dual feasibility
    assert np.all(e @ z - b <= tol)                          # primal feasibility
    assert np.all(z >= lo - tol) and np.all(z <= hi + tol)
    assert np.all(np.abs(y * (e @ z - b)) <= tol * max(1.0, np.abs(y).max(initial=0)))
    w = h @ z + c - e.T @ y                                  # stationarity: w in N_box(z)
    free = (z > lo + 1e-6) & (z < hi - 1e-6)
    assert np.all(np.abs(w[free]) <= tol)
    assert np.all(w[z <= lo + 1e-6] >= -tol)
    assert np.all(w[z >= hi - 1e-6] <= tol)


def test_kkt_conditions_with_documented_sign_convention():
    for n, m, seed in ((10, 20, 3), (30, 120, 4), (5, 4, 5)):
        qp = random_qp(n, m, seed)
        res = solve_qp(*qp)
        assert res.converged
        assert np.any(res.y < -1e-6)                         # some rows are active
        check_kkt(qp, res.z, res.y, 1e-7)
        ref = osqp_ref(qp)
        check_kkt(qp, ref.z, ref.y, 1e-7)                    # OSQP y converted alike
        assert kkt_residual(validate_qp(*qp), res.z[None], res.y[None])[0] == pytest.approx(
            res.residual, rel=1e-6, abs=1e-12)


def test_warm_start_from_solution_and_shifted():
    qp = random_qp(30, 120, 11)
    cold = solve_qp(*qp)
    assert cold.converged
    again = solve_qp(*qp, warm_start=cold.zeta)
    assert again.converged and again.iterations <= 3
    from_osqp = solve_qp(*qp, warm_start=osqp_ref(qp).zeta)
    assert from_osqp.converged and from_osqp.iterations <= 3
    # Primal-only warm start (duals start at 0) is accepted and converges.
    assert solve_qp(*qp, warm_start=cold.z).converged

    # Shifted warm start: the next QP of a sequence (perturbed c and b).
    cold_total = warm_total = 0
    for seed in range(6):
        h, c, e, b, lo, hi = random_qp(10, 40, 100 + seed)
        first = solve_qp(h, c, e, b, lo, hi)
        rng = np.random.default_rng(seed)
        c2 = c + 1e-2 * rng.standard_normal(c.shape)
        b2 = b + 1e-2 * rng.standard_normal(b.shape)
        ref = osqp_ref((h, c2, e, b2, lo, hi))
        warm = solve_qp(h, c2, e, b2, lo, hi, warm_start=first.zeta)
        cold2 = solve_qp(h, c2, e, b2, lo, hi)
        assert warm.converged and cold2.converged
        assert np.max(np.abs(warm.z - ref.z)) <= Z_TOL
        cold_total += cold2.iterations
        warm_total += warm.iterations
    assert warm_total < cold_total


def stack(qps):
    return tuple(np.array(a) for a in zip(*qps))


def assert_batch_equals_single(batch, singles):
    for i, single in enumerate(singles):
        assert batch.iterations[i] == single.iterations
        assert batch.converged[i] == single.converged
        np.testing.assert_allclose(batch.z[i], single.z, rtol=0, atol=1e-12)
        np.testing.assert_allclose(batch.y[i], single.y, rtol=0, atol=1e-12)
        assert batch.residual[i] == pytest.approx(single.residual, rel=1e-9, abs=1e-15)


@pytest.mark.parametrize('kw', [dict(polish=False), dict(step='adaptive', polish=False),
                                dict(step='adaptive', accel='none', max_iter=3000,
                                     polish=False), dict()])
def test_batched_equals_single(kw):
    qps = [random_qp(10, 40, 200 + s) for s in range(10)]
    batch = solve_qp(*stack(qps), options=PdnnOptions(**kw))
    singles = [solve_qp(*qp, options=PdnnOptions(**kw)) for qp in qps]
    assert batch.z.shape == (10, 10) and batch.y.shape == (10, 40)
    assert batch.iterations.shape == (10,) and batch.converged.dtype == bool
    assert len(set(batch.iterations.tolist())) > 3 - ('polish' not in kw)   # different its
    assert_batch_equals_single(batch, singles)
    assert np.all(batch.converged)


def test_batched_with_cap_warm_start_and_broadcasting():
    qps = [random_qp(5, 20, 300 + s) for s in range(6)]
    h, c, e, b, lo, hi = stack(qps)
    e = e[0]                                                # shared rows (broadcast)
    lo, hi = lo[0], hi[0]                                   # shared box
    singles = [solve_qp(h[i], c[i], e, b[i], lo, hi,
                        options=PdnnOptions(max_iter=40, polish=False))
               for i in range(6)]
    batch = solve_qp(h, c, e, b, lo, hi, options=PdnnOptions(max_iter=40, polish=False))
    assert_batch_equals_single(batch, singles)
    assert not np.all(batch.converged) and np.any(batch.converged)
    assert np.all(batch.iterations[~batch.converged] == 40)
    # Warm start per problem, and one warm start shared by all problems.
    full = solve_qp(h, c, e, b, lo, hi)
    ws = full.zeta + 1e-3
    batch = solve_qp(h, c, e, b, lo, hi, warm_start=ws)
    singles = [solve_qp(h[i], c[i], e, b[i], lo, hi, warm_start=ws[i]) for i in range(6)]
    assert_batch_equals_single(batch, singles)
    batch = solve_qp(h, c, e, b, lo, hi, warm_start=ws[0])
    singles = [solve_qp(h[i], c[i], e, b[i], lo, hi, warm_start=ws[0]) for i in range(6)]
    assert_batch_equals_single(batch, singles)
    for i in range(6):
        ref = osqp_ref((h[i], c[i], e, b[i], lo, hi))
        assert np.max(np.abs(batch.z[i] - ref.z)) <= Z_TOL


def test_batch_of_box_only_problems():
    qps = [random_qp(30, 0, 400 + s) for s in range(4)]
    batch = solve_qp(*stack(qps))
    assert batch.y.shape == (4, 0)
    for i, qp in enumerate(qps):
        assert np.max(np.abs(batch.z[i] - osqp_ref(qp).z)) <= Z_TOL


@pytest.mark.kernel
def test_infeasible_problem_is_reported_with_a_finite_best_iterate():
    # Rows z1 <= -1 and -z1 <= -1 contradict each other.
    h = np.eye(2)
    c = np.array([1.0, -1.0])
    e = np.array([[1.0, 0.0], [-1.0, 0.0]])
    b = np.array([-1.0, -1.0])
    for kw in (dict(), dict(step='adaptive'), dict(accel='none'), dict(scaling='none'),
               dict(step='fixed', polish=True)):
        for backend in ('numpy', 'numba'):
            res = solve_qp(h, c, e, b, -5.0, 5.0, backend=backend,
                           options=PdnnOptions(max_iter=500, **kw))
            assert res.converged is False and res.status == 'infeasible', (kw, backend)
            assert res.iterations < 500
            assert np.all(np.isfinite(res.z)) and np.all(np.isfinite(res.y))
            assert np.isfinite(res.residual) and res.residual > 1e-3
        capped = solve_qp(h, c, e, b, -5.0, 5.0, options=PdnnOptions(max_iter=50, **kw))
        assert capped.status == 'max_iter' and capped.iterations == 50
    assert not solve_qp_osqp(h, c, e, b, -5.0, 5.0).converged
    batch = solve_qp(np.stack([h, h]), np.stack([c, c]), np.stack([e, np.eye(2)]),
                     np.stack([b, [1.0, 1.0]]), -5.0, 5.0, options=PdnnOptions(max_iter=300))
    assert batch.converged.tolist() == [False, True]
    assert batch.status.tolist() == ['infeasible', 'solved']
    assert batch.iterations[0] < 300 and batch.iterations[1] < 300


def test_iteration_cap_returns_best_iterate():
    qp = random_qp(30, 120, 21)
    res = solve_qp(*qp, options=PdnnOptions(max_iter=5))
    assert res.converged is False and res.iterations == 5
    assert np.all(np.isfinite(res.z))
    zero = solve_qp(*qp, options=PdnnOptions(max_iter=0))
    assert zero.iterations == 0 and not zero.converged
    assert res.residual <= zero.residual
    np.testing.assert_allclose(zero.z, np.clip(0.0, qp[4], qp[5]))


def test_result_type_and_determinism():
    qp = random_qp(10, 20, 31)
    r1 = solve_qp(*qp)
    r2 = solve_qp(*qp)
    assert np.array_equal(r1.z, r2.z) and r1.iterations == r2.iterations
    assert isinstance(r1, QPResult) and not r1.batched
    np.testing.assert_array_equal(r1.zeta, np.concatenate([r1.z, r1.y]))
    with pytest.raises(dataclasses.FrozenInstanceError):
        r1.z = None
    # theta only rescales the network time, not the iterates.
    r1 = solve_qp(*qp, options=PdnnOptions(polish=False))
    r3 = solve_qp(*qp, options=PdnnOptions(theta=0.2, polish=False))
    assert np.array_equal(r1.z, r3.z)
    assert r3.network_time == pytest.approx(r1.network_time / 2)
    assert r1.network_time > 0
    assert solve_qp_osqp(*qp).network_time is None


def test_osqp_backend_batch_and_solver_object():
    qps = [random_qp(10, 20, 500 + s) for s in range(3)]
    batch = solve_qp_osqp(*stack(qps))
    assert batch.solver == 'osqp' and batch.z.shape == (3, 10)
    assert np.all(batch.converged) and batch.iterations.shape == (3,)
    for i, qp in enumerate(qps):
        res = solve_qp(*qp)
        assert np.max(np.abs(batch.z[i] - res.z)) <= Z_TOL
        assert np.max(np.abs(batch.y[i] - res.y)) <= 1e-5    # same sign convention
        assert np.all(batch.y[i] <= 1e-9)

    h, c, e, b, lo, hi = qps[0]
    solver = OsqpSolver(h, c, e, b, lo, hi)
    first = solver.solve()
    assert first.converged and solver.n == 10 and solver.m == 20
    solver.update(c=c + 0.1, b=b + 0.05, H=2.0 * h, E=1.5 * e)
    second = solver.solve(warm_start=first.zeta)
    ref = solve_qp_osqp(2.0 * h, c + 0.1, 1.5 * e, b + 0.05, lo, hi)
    assert second.converged
    np.testing.assert_allclose(second.z, ref.z, atol=1e-7)
    with pytest.raises(QPError, match='one unbatched QP'):
        OsqpSolver(*stack(qps))
    with pytest.raises(QPError, match=r'c must have shape \(10,\)'):
        solver.update(c=np.zeros(3))
    with pytest.raises(QPError, match='eps_abs'):
        solve_qp_osqp(*qps[0], eps_abs=-1.0)
    with pytest.raises(QPError, match='max_iter'):
        solve_qp_osqp(*qps[0], max_iter=0)


def test_get_solver():
    assert get_solver('pdnn') is solve_qp
    assert get_solver('osqp') is solve_qp_osqp
    with pytest.raises(ValueError, match="allowed values are 'pdnn', 'osqp'"):
        get_solver('cvxpy')


@pytest.mark.processes
def test_core_imports_numpy_only():
    code = ('import sys, rmpc_controller.core.solver.pdnn, rmpc_controller.core.solver.result, '
            'rmpc_controller.core.solver.osqp_reference\n'
            'bad = [m for m in ("osqp", "scipy", "rclpy", "can", "canopen", "matplotlib") '
            'if m in sys.modules]\n'
            'assert not bad, bad\n')
    subprocess.run([sys.executable, '-c', code], check=True, cwd=REPO)


# ---------------------------------------------------------------------------------------
# Validation
# ---------------------------------------------------------------------------------------


def base(n=5, m=3):
    return [np.eye(n), np.ones(n), np.ones((m, n)), np.ones(m), -np.ones(n), np.ones(n)]


def with_arg(i, value, n=5, m=3):
    args = base(n, m)
    args[i] = value
    return args


@pytest.mark.parametrize('args,pattern', [
    (with_arg(0, np.eye(4, 5)), r'H must have shape \(5, 5\) or \(B, 5, 5\).*got \(4, 5\)'),
    (with_arg(0, np.ones((2, 4, 4))), r'H must have shape \(5, 5\)'),
    (with_arg(1, np.ones((2, 2, 5))), r'c must have shape \(n,\) or \(B, n\), got \(2, 2, 5\)'),
    (with_arg(1, np.ones(0)), r'c must have at least one entry'),
    (with_arg(2, np.ones((4, 5))), r'E must have shape \(3, 5\) or \(B, 3, 5\)'),
    (with_arg(2, None), r'E must have shape \(3, 5\) because b has 3 entries'),
    (with_arg(3, np.ones((2, 2, 3))), r'b must have shape \(m,\) or \(B, m\)'),
    (with_arg(4, np.ones(4)), r'z_min must have shape \(5,\)'),
    (with_arg(5, np.ones((2, 4))), r'z_max must have shape \(5,\)'),
    (with_arg(0, np.diag([1, 1, np.nan, 1, 1])), 'H contains non-finite values'),
    (with_arg(1, [1, 1, np.inf, 1, 1]), 'c contains non-finite values'),
    (with_arg(2, np.full((3, 5), np.inf)), 'E contains non-finite values'),
    (with_arg(3, [1, np.nan, 1]), 'b contains non-finite values'),
    (with_arg(4, [-1, np.nan, -1, -1, -1]), 'z_min contains NaN'),
    (with_arg(5, [np.nan, 1, 1, 1, 1]), 'z_max contains NaN'),
    (with_arg(4, [-1, -1, -1, 2.0, -1]),
     r'z_min \(index 3 = 2.0\) must be <= z_max \(= 1.0\)'),
    (with_arg(4, [np.inf, -1, -1, -1, -1]), r'z_min \(index 0\) must be < \+inf'),
    (with_arg(5, [1, -np.inf, 1, 1, 1]), r'z_max \(index 1\) must be > -inf'),
    (with_arg(0, np.triu(np.ones((5, 5)))), r'H must be symmetric: max \|H - H\^T\|'),
    (with_arg(0, -np.eye(5)), r'H must be positive semidefinite.*index 0'),
    (with_arg(0, np.eye(5) * 1j), 'H must be real'),
    (with_arg(1, ['a', 'b', 'c', 'd', 'e']), 'c must be a real numeric array'),
    (with_arg(0, None), 'H must be an array, got None'),
])
def test_validation_errors(args, pattern):
    with pytest.raises(QPError, match=pattern):
        solve_qp(*args)
    with pytest.raises(QPError, match=pattern):
        solve_qp_osqp(*args)


def test_validation_of_batches_and_warm_starts():
    h, c, e, b, lo, hi = base()
    with pytest.raises(QPError, match='batched arguments must share the batch size B, '
                                      'got H: 2, c: 3'):
        solve_qp(np.stack([h, h]), np.stack([c, c, c]), e, b, lo, hi)
    with pytest.raises(QPError, match=r'z_min \(problem 1, index 2 = 3.0\) must be <= z_max'):
        solve_qp(np.stack([h, h]), c, e, b, [lo, [-1, -1, 3.0, -1, -1]], hi)
    with pytest.raises(QPError, match=r'H must be symmetric \(problem 1\)'):
        solve_qp(np.stack([h, np.triu(np.ones((5, 5)))]), c, e, b, lo, hi)
    with pytest.raises(QPError, match=r'warm_start must have shape \(5,\) or \(8,\)'):
        solve_qp(h, c, e, b, lo, hi, warm_start=np.zeros(6))
    with pytest.raises(QPError, match=r'warm_start must have shape'):
        solve_qp(np.stack([h, h]), c, e, b, lo, hi, warm_start=np.zeros((3, 8)))
    with pytest.raises(QPError, match='warm_start contains non-finite values'):
        solve_qp(h, c, e, b, lo, hi, warm_start=np.full(5, np.nan))
    with pytest.raises(QPError, match='batch size B must be >= 1'):
        solve_qp(np.zeros((0, 5, 5)), np.zeros((0, 5)), e, b, lo, hi)


@pytest.mark.parametrize('kw,pattern', [
    (dict(theta=0.0), 'theta must be a positive finite number'),
    (dict(theta=np.inf), 'theta must be a positive finite number'),
    (dict(step='rk4'), r"step must be one of \('switch', 'fixed', 'adaptive'\)"),
    (dict(tol=-1e-9), 'tol must be a positive finite number'),
    (dict(max_iter=-1), 'max_iter must be an integer >= 0'),
    (dict(max_iter=10.5), 'max_iter must be an integer >= 0'),
    (dict(scaling='osqp'), r"scaling must be one of \('ruiz', 'none'\)"),
    (dict(accel='nesterov'), r"accel must be one of \('anderson', 'none'\)"),
    (dict(memory=0), 'memory must be an integer >= 1'),
])
def test_option_validation(kw, pattern):
    with pytest.raises(QPError, match=pattern):
        solve_qp(*base(), options=PdnnOptions(**kw))


def test_unknown_keyword_and_error_type():
    with pytest.raises(TypeError):
        solve_qp(*base(), warmstart=None)
    with pytest.raises(TypeError):
        solve_qp_osqp(*base(), rho=0.1)
    assert issubclass(QPError, ValueError)


def test_accepts_none_and_scalar_bounds_and_empty_rows():
    h = np.diag([1.0, 2.0])
    c = np.array([-4.0, 4.0])
    for e, b in ((None, None), (np.zeros((0, 2)), np.zeros(0))):
        res = solve_qp(h, c, e, b, None, 1.0)
        assert res.converged
        np.testing.assert_allclose(res.z, [1.0, -2.0], atol=1e-9)
    res = solve_qp(h, c, None, None, -1.0, 1.0)
    np.testing.assert_allclose(res.z, [1.0, -1.0], atol=1e-9)
    # h symmetric up to round-off is accepted.
    h_sym = h.copy()
    h_sym[0, 1] = 1e-13
    assert solve_qp(h_sym, c, None, None, None, None).converged


@pytest.mark.slow
def test_unchecked_path_gives_the_same_results_as_the_checked_one():
    """check=False (the controller's trusted path) returns exactly the checked results."""
    rng = np.random.default_rng(42)
    b_, n, m = 6, 7, 20
    a = rng.normal(size=(b_, n, n))
    h = np.einsum('bij,bkj->bik', a, a) + 0.1 * np.eye(n)
    c = rng.normal(size=(b_, n))
    e = rng.normal(size=(b_, m, n))
    bb = rng.uniform(0.1, 1.0, (b_, m))
    lo, hi = np.full((b_, n), -0.5), np.full((b_, n), 0.5)
    warm = rng.normal(size=(b_, n + m))
    h[:, 0, 1] += 1e-13          # symmetric only up to round-off, as the controller's H
    for polish in (False, True):
        ref = solve_qp(h, c, e, bb, lo, hi, warm_start=warm, options=PdnnOptions(polish=polish))
        fast = solve_qp(h, c, e, bb, lo, hi, warm_start=warm, check=False,
                        options=PdnnOptions(polish=polish))
        np.testing.assert_array_equal(ref.z, fast.z)
        np.testing.assert_array_equal(ref.iterations, fast.iterations)
    # cold start, and a batch large enough for the threaded driver
    reps = 70 // b_ + 1
    big = [np.concatenate([x] * reps) for x in (h, c, e, bb, lo, hi)]
    for ws in (None, np.concatenate([warm] * reps)):
        ref = solve_qp(*big, warm_start=ws, options=PdnnOptions(polish=True))
        fast = solve_qp(*big, warm_start=ws, check=False, options=PdnnOptions(polish=True))
        np.testing.assert_array_equal(ref.z, fast.z)
        np.testing.assert_array_equal(ref.y, fast.y)
        np.testing.assert_array_equal(ref.residual, fast.residual)
    # outside the fast path's contract (float32, lists, a z-only warm start) the unchecked
    # path converts like trusted_qp and still matches
    ref = solve_qp(h, c, e, bb, lo, hi, warm_start=warm[:, :n], options=PdnnOptions(polish=True))
    fast = solve_qp(h, c, e, bb, lo, hi, warm_start=warm[:, :n], check=False,
                    options=PdnnOptions(polish=True))
    np.testing.assert_array_equal(ref.z, fast.z)
    np.testing.assert_array_equal(ref.iterations, fast.iterations)
    f32 = [x.astype(np.float32).astype(np.float64) for x in (h, c, e, bb)]
    ref = solve_qp(*f32, lo, hi, warm_start=warm, options=PdnnOptions(polish=True))
    fast = solve_qp(*[x.astype(np.float32) for x in f32], lo.tolist(), hi.tolist(),
                    warm_start=warm.tolist(), check=False, options=PdnnOptions(polish=True))
    np.testing.assert_array_equal(ref.z, fast.z)
    # unbatched data (no warm start) and an unpickled array (an equal, other dtype object)
    # are outside the fast path too, and still match
    import pickle
    one = [x[0] for x in (h, c, e, bb, lo, hi)]
    ref = solve_qp(*one, options=PdnnOptions(polish=True))
    fast = solve_qp(*one, check=False, options=PdnnOptions(polish=True))
    np.testing.assert_array_equal(ref.z, fast.z)
    assert fast.z.shape == (n,)
    ref = solve_qp(h, c, e, bb, lo, hi, warm_start=warm, check=False,
                   options=PdnnOptions(polish=True))
    fast = solve_qp(pickle.loads(pickle.dumps(h)), c, e, bb, lo, hi, warm_start=warm, check=False,
                    options=PdnnOptions(polish=True))
    np.testing.assert_array_equal(ref.z, fast.z)


def test_trusted_solver_equals_solve_qp_and_checks_its_options_once():
    from rmpc_controller.core.solver.pdnn import trusted_solver
    rng = np.random.default_rng(7)
    b_, n, m = 3, 6, 15
    a = rng.normal(size=(b_, n, n))
    h = np.einsum('bij,bkj->bik', a, a) + 0.1 * np.eye(n)
    c, e = rng.normal(size=(b_, n)), rng.normal(size=(b_, m, n))
    bb = rng.uniform(0.1, 1.0, (b_, m))
    lo, hi = np.full((b_, n), -0.5), np.full((b_, n), 0.5)
    warm = rng.normal(size=(b_, n + m))
    for backend in ('numpy', None):
        solve = trusted_solver(backend=backend, options=PdnnOptions(tol=1e-8, polish=True))
        for w in (None, warm):
            ref = solve_qp(h, c, e, bb, lo, hi, warm_start=w,
                           backend=backend, options=PdnnOptions(tol=1e-8, polish=True))
            got = solve(h, c, e, bb, lo, hi, w)
            np.testing.assert_array_equal(ref.z, got.z)
            np.testing.assert_array_equal(ref.y, got.y)
            np.testing.assert_array_equal(ref.iterations, got.iterations)
            assert got.converged.dtype == bool and got.iterations.dtype == np.int64
        got = solve(h[0], c[0], e[0], bb[0], lo[0], hi[0])      # unbatched: checked path
        assert got.z.shape == (n,)
        # data the kernel does not take as they are: converted first, as solve_qp does
        for odd in ((h.astype(np.float32), c, e, bb, lo, hi), (h, c.tolist(), e, bb, lo, hi),
                    (h, c, e.astype('>f8'), bb, lo, hi),
                    (h, c, e, bb, np.ma.masked_array(lo), hi)):
            ref = solve_qp(*odd, backend=backend, check=False,
                           options=PdnnOptions(tol=1e-8, polish=True))
            got = solve(*odd)
            np.testing.assert_array_equal(ref.z, got.z)
            assert got.converged.all()
    with pytest.raises(QPError, match='tol'):
        trusted_solver(options=PdnnOptions(tol=-1.0))


def _batched(*arrays):
    return [np.asarray(a, np.float64)[None] for a in arrays]


@pytest.mark.parametrize('backend', ['numba', 'numpy'])
def test_trusted_solver_with_reuse_overwrites_one_result_equal_to_fresh_ones(backend):
    """reuse=True: one QPResult, overwritten by each solve of its sizes; else as reuse=False.

    A sequence of one size, warm-started as the controller does (from a copy), with an
    infeasible QP between solved ones (the status names are rewritten in full, not cut to
    the first name's length), a batch of two, a QP of another size and data the kernel
    refuses (float32): every result equals a fresh solver's, bitwise.
    """
    from rmpc_controller.core.solver.pdnn import trusted_solver
    if backend == 'numba' and importlib.util.find_spec('numba') is None:
        pytest.fail('numba is pinned in requirements.txt and must be installed')
    kept = trusted_solver(backend=backend, reuse=True, options=PdnnOptions(tol=1e-8))
    fresh = trusted_solver(backend=backend, options=PdnnOptions(tol=1e-8))
    bad = (np.eye(2), np.array([1.0, -1.0]), np.array([[1.0, 0.0], [-1.0, 0.0]]),
           np.array([-1.0, -1.0]), np.full(2, -5.0), np.full(2, 5.0))
    qps = [random_qp(2, 2, s) for s in range(3)] + [bad] + [random_qp(2, 2, s) for s in (4, 5)]
    first, warm, statuses = None, None, []
    for qp in qps:
        got = kept(*_batched(*qp), warm)
        ref = fresh(*_batched(*qp), warm)
        for f in ('z', 'y', 'converged', 'iterations', 'residual', 'status'):
            np.testing.assert_array_equal(getattr(got, f), getattr(ref, f), err_msg=f)
        statuses.append(str(got.status[0]))
        if backend == 'numba':
            first = first or got
            assert got is first and got.z is first.z
        warm = None if got.status[0] != 'solved' else \
            np.concatenate([got.z, got.y], axis=1)              # a copy, as RMPC keeps it
    assert statuses == ['solved'] * 3 + ['infeasible'] + ['solved'] * 2
    # a batch of two, another size, refused data: new results (the kept one is replaced)
    pair = [np.concatenate([a, b]) for a, b in zip(_batched(*qps[0]), _batched(*bad))]
    for data in (pair, pair, _batched(*random_qp(5, 12, 1)),
                 [a.astype(np.float32) for a in _batched(*qps[1])]):
        got = kept(*data)
        ref = fresh(*data)
        for f in ('z', 'y', 'iterations', 'status'):
            np.testing.assert_array_equal(getattr(got, f), getattr(ref, f), err_msg=f)
    assert kept(*pair).status.tolist() == ['solved', 'infeasible']
    with pytest.raises(QPError, match='reuse'):
        trusted_solver(reuse='yes')


def test_pdnn_backends_share_constants_and_do_not_import_each_other():
    """The two backends share tuning and do not import each other's module.

    The kernel never imports pdnn; pdnn imports the kernel only lazily (in ``_backend``).
    """
    import ast
    core = os.path.join(REPO, 'rmpc_controller', 'core', 'solver')

    def imported(name):
        tree = ast.parse(open(os.path.join(core, name)).read())
        out = []
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom):
                out += [(node.module or '') + ':' + a.name for a in node.names]
            elif isinstance(node, ast.Import):
                out += [a.name for a in node.names]
        return out
    kernel = imported('numba_kernel.py')
    assert not [i for i in kernel if i in (':pdnn',) or i.startswith('pdnn:')
                or 'core.solver.pdnn:' in i or i.endswith('core.solver.pdnn')], kernel
    assert any(i.startswith('tuning') or i == ':tuning' for i in kernel)
    assert any(i == ':tuning' for i in imported('pdnn.py'))


@pytest.mark.kernel
@pytest.mark.skipif(importlib.util.find_spec('numba') is None, reason='numba missing')
@pytest.mark.parametrize('step', ['fixed', 'adaptive', 'switch'])
def test_backends_agree_step_by_step_without_anderson(step):
    """After every one of the first Euler steps the two backends hold the same iterate."""
    qp = random_qp(6, 15, 77)
    for k in list(range(0, 12)) + [50, 300]:
        ref = solve_qp(*qp,
                       backend='numpy',
                       options=PdnnOptions(step=step, accel='none', polish=False, max_iter=k))
        fast = solve_qp(*qp,
                        backend='numba',
                        options=PdnnOptions(step=step, accel='none', polish=False, max_iter=k))
        assert fast.iterations == ref.iterations and fast.status == ref.status, k
        np.testing.assert_allclose(fast.zeta, ref.zeta, rtol=0, atol=1e-11, err_msg=str(k))


@pytest.mark.parametrize('backend', ['numpy', 'numba'])
def test_polish_releases_a_box_bound_just_beyond_an_active_row(backend):
    """A subsystem-1 QP of the closed loop (rmpc_sim --random-starts 1000 --seed 1).

    z1's box bound (-0.833) lies 4e-5 beyond the row -z1 <= 0.83296 that is active at the
    solution, together with the four rows below it.  The network's iterate sits on the box,
    so the predicted set was "z1 at its bound" with the row dropped as dependent, and the
    polished point violated the row by 4e-5 at every try: 20 000 iterations, not
    converged.  The polish now releases the bound the predicted row contradicts.
    """
    if backend == 'numba' and importlib.util.find_spec('numba') is None:
        pytest.fail('numba is pinned in requirements.txt and must be installed')
    d = np.load(os.path.join(REPO, 'test', 'data', 'qp_box_beyond_row.npz'))
    qp = tuple(d[k] for k in ('H', 'c', 'E', 'b', 'z_min', 'z_max'))
    ref = osqp_ref(qp)
    for warm in (d['warm'], None):
        res = solve_qp(*qp, warm_start=warm, backend=backend)
        assert res.converged and res.status == 'solved'
        assert res.iterations <= 50
        assert np.max(np.abs(res.z - ref.z)) <= Z_TOL
    # the row, not the box, is what holds z1
    assert ref.z[0] > d['z_min'][0] + 1e-5


@pytest.mark.kernel
def test_independent_rows_take_the_active_rows_in_the_stable_order_of_w():
    """The kernel sorts only the active rows; the rows it keeps are numpy's.

    numpy's reference takes the rows in ``np.argsort(w, kind='stable')`` order; the kernel
    insertion-sorts the active rows alone.  Duplicated (dependent) rows, ties in w, NaN
    (sorted last) and more active rows than free variables make the kept set depend on
    that order.
    """
    from rmpc_controller.core.solver import numba_kernel as kernel
    from rmpc_controller.core.solver import pdnn, tuning
    rng = np.random.default_rng(3)
    dropped = nan_kept = 0
    for _ in range(400):
        n, m = int(rng.integers(2, 9)), int(rng.integers(1, 60))
        es = rng.standard_normal((m, n))
        es[rng.random(m) < 0.2] = es[0]                   # dependent rows
        w = np.round(rng.standard_normal(m), 1)           # ties
        w[rng.random(m) < 0.15] = np.nan
        act = np.zeros(n + m, np.int8)
        act[:n] = rng.choice([-1, 0, 0, 1], n)
        act[n:] = rng.random(m) < 0.4
        zeta = np.concatenate([np.zeros(n), w])
        ref = act.copy()
        pdnn._independent_rows(es, ref, zeta, n)
        got = act.copy()
        kernel.independent_rows(es, got, zeta, np.zeros(n + m), n, m, tuning.POLISH_INDEPENDENT)
        np.testing.assert_array_equal(got, ref)
        dropped += int((ref != act).any())
        nan_kept += int((ref[n:] & np.isnan(w)).any())
    assert dropped > 100 and nan_kept > 10, (dropped, nan_kept)


def _arrowhead(rng, nd, ns):
    """SPD H of the paper's robust mode's pattern: ns variables coupled to the nd first only."""
    n = nd + ns
    h = np.zeros((n, n))
    a = rng.standard_normal((nd, nd))
    h[:nd, :nd] = a @ a.T + nd * np.eye(nd)
    for i in range(nd, n):
        cols = rng.choice(nd, int(rng.integers(1, nd + 1)), replace=False)
        h[i, cols] = h[cols, i] = 0.3 * rng.standard_normal(cols.size)
        h[i, i] = 1.0 + rng.random()
    return h + np.abs(h).sum(1).max() * np.eye(n)     # diagonally dominant: SPD


@pytest.mark.kernel
def test_polish_without_active_rows_is_the_cholesky_solution_of_h_ff():
    """A set without active rows: H_ff z_f = -c_f - H_fx z_x by Cholesky.

    In a minimum-degree order; it equals LAPACK's solution, and an H_ff that is not
    positive definite is refused (the LU then takes it).
    """
    from rmpc_controller.core.solver import numba_kernel as kernel
    rng = np.random.default_rng(11)
    for trial in range(60):
        h = _arrowhead(rng, int(rng.integers(1, 9)), int(rng.integers(0, 31))) \
            if trial % 2 else _spd(rng, int(rng.integers(1, 30)))
        n = h.shape[0]
        perm = rng.permutation(n)                    # the sparse variables anywhere
        h = np.ascontiguousarray(h[np.ix_(perm, perm)])
        eta = rng.standard_normal(n)
        act = np.where(rng.random(n) < 0.2, rng.choice([-1, 1], n), 0).astype(np.int8)
        free = act == 0
        nf = int(free.sum())
        out = np.where(act < 0, -0.5, np.where(act > 0, 0.7, 0.0))
        kkt, rhs = np.empty((n, n)), np.empty(n)
        assert kernel.polish_free(h, eta, act, n, out, kkt, rhs, nf, 1e-13)
        ref = np.linalg.solve(h[np.ix_(free, free)], -eta[free] - h[np.ix_(free, ~free)]
                              @ out[~free])
        np.testing.assert_allclose(out[free], ref, rtol=1e-10, atol=1e-12)
        assert np.all(out[act < 0] == -0.5) and np.all(out[act > 0] == 0.7)
    # indefinite or semidefinite H_ff: refused, nothing taken
    for h in (np.diag([1.0, -1.0, 2.0]), np.array([[1.0, 1.0], [1.0, 1.0]])):
        n = h.shape[0]
        out = np.zeros(n)
        assert not kernel.polish_free(h, np.ones(n), np.zeros(n, np.int8), n, out,
                                 np.empty((n, n)), np.empty(n), n, 1e-13)
    # the degree order keeps the arrowhead's factor free of fill
    h = _arrowhead(rng, 8, 30)                       # the dense variables first
    a, r = np.triu(h).copy(), np.ones(h.shape[0])
    assert kernel.cholesky_solve(a, r, h.shape[0], 1e-13, np.abs(h).max(),
                            kernel.upper_envelope(a, h.shape[0]))
    # (the fill moves each row's envelope to the diagonal: still the solution)
    np.testing.assert_allclose(r, np.linalg.solve(h, np.ones(h.shape[0])), rtol=1e-10,
                               atol=1e-12)
    dense = np.count_nonzero(np.triu(a))
    kkt = np.zeros_like(h)
    out = np.zeros(h.shape[0])
    kernel.polish_free(h, np.ones(h.shape[0]), np.zeros(h.shape[0], np.int8), h.shape[0], out,
                  kkt, np.empty(h.shape[0]), h.shape[0], 1e-13)
    assert np.count_nonzero(np.triu(kkt)) <= np.count_nonzero(np.triu(h))
    assert dense > 2 * np.count_nonzero(np.triu(h))
    # an envelope that starts past zeros inside a row and gets filled from an earlier row
    # (row 1 has no entry past its diagonal; row 0 fills it at column 3)
    g = np.array([[4.0, 1.0, 0.0, 1.0], [1.0, 5.0, 0.0, 0.0], [0.0, 0.0, 6.0, 1.0],
                  [1.0, 0.0, 1.0, 7.0]])
    a, r = np.triu(g).copy(), np.arange(1.0, 5.0)
    first = kernel.upper_envelope(a, 4)
    assert list(first) == [1, 4, 3, 4]
    assert kernel.cholesky_solve(a, r, 4, 1e-13, 7.0, first)
    np.testing.assert_allclose(r, np.linalg.solve(g, np.arange(1.0, 5.0)), rtol=1e-12)
    np.testing.assert_allclose(np.triu(a).T @ np.triu(a), g, rtol=1e-12, atol=1e-12)


@pytest.mark.kernel
def test_polish_at_a_vertex_solves_with_the_active_rows_alone():
    """As many active rows as free variables: B z_f = b_a - E_ax z_x, B^T y = H z + c.

    The kernel's two solves with one LU of B give the KKT system's solution (LAPACK on the
    whole system), and the numpy backend's ``_kkt_solve`` too; a singular B is refused.
    """
    from rmpc_controller.core.solver import numba_kernel as kernel
    from rmpc_controller.core.solver import pdnn
    rng = np.random.default_rng(5)
    for _ in range(80):
        n, m = int(rng.integers(1, 12)), int(rng.integers(1, 40))
        nf = int(rng.integers(1, min(n, m) + 1))
        h = _spd(rng, n)
        es = rng.standard_normal((m, n))
        eta = rng.standard_normal(n + m)
        act = np.zeros(n + m, np.int8)
        act[rng.choice(n, n - nf, replace=False)] = rng.choice([-1, 1], n - nf)
        act[n + rng.choice(m, nf, replace=False)] = 1
        free, rows = act[:n] == 0, act[n:] != 0
        out = np.zeros(n + m)
        out[:n] = np.where(act[:n] < 0, -0.3, np.where(act[:n] > 0, 0.4, 0.0))
        zfix = np.where(free, 0.0, out[:n])
        kkt = np.block([[h[np.ix_(free, free)], -es[np.ix_(rows, free)].T],
                        [es[np.ix_(rows, free)], np.zeros((nf, nf))]])
        rhs = np.concatenate([-eta[:n][free] - h[free] @ zfix,
                              -eta[n:][rows] - es[rows] @ zfix])
        ref = np.linalg.solve(kkt, rhs)
        scale = max(1.0, np.abs(ref).max()) * np.linalg.cond(kkt)
        got = out.copy()
        assert kernel.polish_vertex(h, es, eta, act, n, m, got, np.empty((n, n)), np.empty(n + m),
                               nf, 1e-13)
        np.testing.assert_allclose(np.concatenate([got[:n][free], got[n:][rows]]), ref,
                                   rtol=0, atol=1e-13 * scale)
        assert np.all(got[:n][~free] == out[:n][~free]) and np.all(got[n:][~rows] == 0.0)
        np.testing.assert_allclose(pdnn._kkt_solve(kkt, rhs, nf, nf, False), ref, rtol=0,
                                   atol=1e-13 * scale)
    es = np.array([[1.0, 2.0], [2.0, 4.0]])          # dependent rows: B singular
    act = np.array([0, 0, 1, 1], np.int8)
    assert not kernel.polish_vertex(np.eye(2), es, np.ones(4), act, 2, 2, np.zeros(4),
                               np.empty((2, 2)), np.empty(4), 2, 1e-13)


def _spd(rng, n):
    a = rng.standard_normal((n, n))
    return a @ a.T + 0.1 * np.eye(n)


def _functions(name):
    import ast
    tree = ast.parse(open(os.path.join(REPO, 'rmpc_controller', 'core', 'solver', name)).read())
    return {node.name: node for node in ast.walk(tree) if isinstance(node, ast.FunctionDef)}


def _body_lines(node):
    """Lines of a function body without its docstring."""
    import ast
    body = node.body
    if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant) \
            and isinstance(body[0].value.value, str):
        body = body[1:]
    return body[-1].end_lineno - body[0].lineno + 1 if body else 0


@pytest.mark.parametrize('name', ['pdnn.py', 'numba_kernel.py'])
def test_no_function_of_the_backends_is_longer_than_80_lines(name):
    long = {f: n for f, node in _functions(name).items() if (n := _body_lines(node)) > 80}
    assert not long, long


def test_backends_define_and_run_the_same_phases_in_the_same_order():
    """Both loops call the phases of tuning.PHASES, in that order."""
    import ast

    from rmpc_controller.core.solver.tuning import PHASES
    ref, ker = _functions('pdnn.py'), _functions('numba_kernel.py')
    for phase in PHASES:
        assert '_' + phase in ref and phase in ker, phase

    def calls(node, strip):
        out = [(c.lineno, c.col_offset, c.func.id) for c in ast.walk(node)
               if isinstance(c, ast.Call) and isinstance(c.func, ast.Name)]
        names = [n[len(strip):] if strip and n.startswith(strip) else n for _, _, n in
                 sorted(out)]
        return [n for n in names if n in PHASES]
    assert calls(ref['_run'], '_') == list(PHASES)
    assert calls(ker['solve_one'], '') == list(PHASES)


@pytest.mark.slow
@pytest.mark.kernel
@pytest.mark.skipif(importlib.util.find_spec('numba') is None, reason='numba missing')
@pytest.mark.parametrize('step', ['switch', 'adaptive', 'fixed'])
def test_backends_agree_phase_by_phase(step, monkeypatch):
    """Each phase of the kernel, fed the numpy backend's state, gives its output.

    Before every phase the numpy state (problem 0 of a batch of one) is copied into the
    kernel's state vectors (``S_*``, ``V_*``: the same names), both phases run, and every
    state quantity is compared (rounding only: BLAS vs plain loops).  With a short switch
    window where every check is a stall, the switch, adaptive beta, Anderson and restart
    (plain network) branches all run.
    """
    from rmpc_controller.core.solver import numba_kernel as kernel
    from rmpc_controller.core.solver import pdnn, tuning
    monkeypatch.setattr(tuning, 'SWITCH_WINDOW', 7)
    monkeypatch.setattr(tuning, 'SWITCH_PROGRESS', 1e-12)   # every check is a stall
    kc = np.array(tuning.vector())
    qp = random_qp(6, 15, 78)
    opts = tuning.PdnnOptions(step=step, polish=False)
    ko = np.array(opts.vector())
    data = validate_qp(*qp, None)
    prob = pdnn._scale(data, opts.scaling)
    sp = kernel.scale(data.H[0], data.c[0], data.E[0], data.b[0], data.z_min[0], data.z_max[0],
                 ko, kc)
    for name, a in zip(('gt', 'es', 'eta', 'lo', 'hi', 'lo_u', 'hi_u', 'xs', 'fs'), sp[1:]):
        np.testing.assert_allclose(a, getattr(prob, name)[0], rtol=1e-14, err_msg=name)
    st = pdnn._initial_point(data, prob, opts)
    k = data.n + data.m
    vs, sc = np.zeros((kernel.NV, k)), np.zeros(kernel.NS)
    kernel.initial_point(sp, np.zeros(k), False, ko, vs, sc)
    memory = opts.memory
    aa = tuple(np.zeros(s) for s in ((memory, k), (memory, k), (memory, memory),
                                     (memory, memory), (memory,)))
    vec = [n for n in dir(kernel) if n.startswith('V_')]
    sca = [n for n in dir(kernel) if n.startswith('S_')]

    def sync():       # numpy state -> kernel state
        for v in vec:
            x = getattr(st, v[2:].lower(), None)
            if isinstance(x, np.ndarray):
                vs[getattr(kernel, v)] = x[0]
        for s in sca:
            x = getattr(st, s[2:].lower(), None)
            if isinstance(x, np.ndarray):
                sc[getattr(kernel, s)] = x[0]
        sc[kernel.S_ITERATION] = st.iteration
        sc[kernel.S_ALPHA_FIX] = 0.0 if st.alpha_fix is None else st.alpha_fix[0]
        sc[kernel.S_NEW_BETA] = st.beta[0] if getattr(st, 'new_beta', None) is None \
            else st.new_beta[0]
        for a, b in zip(aa, (st.s_hist, st.f_hist, st.gram)):
            a[...] = b[0]

    def compare(phase):
        # cand is scratch, read only after anderson_candidate (numpy's zeta aliases it)
        skip = () if phase == 'anderson_candidate' else ('V_CANDIDATE',)
        for v in vec:
            x = getattr(st, v[2:].lower(), None)
            if isinstance(x, np.ndarray) and v not in skip:
                np.testing.assert_allclose(vs[getattr(kernel, v)], x[0], rtol=1e-11, atol=1e-13,
                                           err_msg=f'{phase}: {v}')
        for s in sca:
            x = getattr(st, s[2:].lower(), None)
            if isinstance(x, np.ndarray):
                np.testing.assert_allclose(sc[getattr(kernel, s)], float(x[0]), rtol=1e-11,
                                           atol=1e-13, err_msg=f'{phase}: {s}')
    compare('initial_point')
    seen = set()
    for _ in range(40):
        sync()
        pdnn._track_best(prob, st)
        kernel.track_best(sp, vs, sc)
        compare('track_best')
        sync()
        pdnn._switch_phase(prob, st, opts)
        kernel.switch_phase(sp, vs, sc, ko, kc)
        compare('switch_phase')
        st.iteration += 1
        sync()
        pdnn._euler_step(prob, st, opts)
        kernel.euler_step(sp, vs, sc, ko, kc)
        compare('euler_step')
        sync()
        pdnn._beta_update(st)
        kernel.beta_update(vs, sc, kc)
        if st.new_beta is not None:
            assert sc[kernel.S_NEW_BETA] == pytest.approx(st.new_beta[0], rel=1e-12)
            seen.add('beta')
        sync()
        pdnn._anderson_record(st, 2 * memory)
        kernel.anderson_record(vs, sc, aa, 2 * memory)
        compare('anderson_record')
        sync()
        attempt = pdnn._anderson_candidate(prob, st)
        assert kernel.anderson_candidate(sp, vs, sc, aa, kc) == bool(attempt[0])
        compare('anderson_candidate')
        seen.add('attempt' if attempt[0] else 'no attempt')
        sync()
        pdnn._anderson_accept(prob, st, attempt)
        kernel.anderson_accept(sp, vs, sc, kc, bool(attempt[0]))
        compare('anderson_accept')
        sync()
        pdnn._beta_commit(st)
        kernel.beta_commit(sc)
        compare('beta_commit')
        if st.adaptive[0]:
            seen.add('adaptive')
        if st.plain[0]:
            seen.add('plain')
    want = {'fixed': {'attempt', 'no attempt'},
            'adaptive': {'attempt', 'beta'},
            'switch': {'attempt', 'adaptive', 'beta', 'plain'}}[step]
    assert want <= seen, seen


#: QPs of random_suite(10000, seed 0) the dual active-set finisher answers: at a
#: stall of the network, the cap at small n with many rows (714: n = 2, m = 4, cond 48,
#: Anderson ran the multipliers along a ray; 3147: n = 1, m = 151; 911: n = 2, m = 171), a
#: degenerate vertex (1391), a semidefinite H (2143, 4192), infeasible rows no network
#: certificate had caught (87, 423) and unbounded QPs (338, 728); as the refinement of an
#: inexact answer, residuals that met tol 1e-9 with z 1e-4 from z* (180, 1205, 1895, 4040:
#: cond(H) 2e4 to 5e5).  And QPs the polish's regularised retry of a singular KKT system
#: solves: a semidefinite H with at most one row (2603: n = 36, m = 1; 5219: n = 26, box
#: only), which ended at the cap before.  And unbounded QPs whose certificate is the
#: minimum-norm direction of unbounded descent (``dual_active_set.recession``): 3228 (n = 47,
#: m = 3, cond 4e5) and (1, 8479), QP 8479 of random_suite(10000, seed 1) (n = 26, m = 15,
#: H of rank 10), which no earlier candidate certified.  And an infeasible QP whose scaled
#: active set looks singular to the finisher, so that it certifies it on the unscaled QP
#: (9256: n = 14, m = 36, cond 6e5; the network alone needs the cap or more).  And a QP
#: that needs the polish's KKT solve as accurate as the LU (111: n = 38, m = 24, cond 8e5;
#: a Schur-complement solve, tried once, left it at the cap).  And a
#: QP where the refinement's point must be taken although its residual is not smaller
#: ((1, 2222): n = 6, m = 133, eigenvalues of H 1e-7 to 0.1; the polished point, 1e-4 from
#: z*, and the finisher's, 5e-10 from it, both at residual ~1.1e-11, the floor of rounding).
FINISHED_RANDOM = (714, 3147, 911, 1391, 2143, 4192, 87, 423, 338, 728, 180, 1205, 1895,
                   4040, 2603, 5219, 3228, 9256, (1, 8479), 111, (1, 2222))


@functools.lru_cache(maxsize=4)
def _suite(count, seed):
    """random_suite(count, seed), made once per test session (QP 9256 needs all before it)."""
    from rmpc_controller.core.solver.random_qps import random_suite
    return tuple(random_suite(count, seed))


def _random_failures(indices, backend):
    """Failures among the QPs ``indices`` (of seed 0, or (seed, index) pairs)."""
    pairs = [i if isinstance(i, tuple) else (0, i) for i in indices]
    suites = {s: _suite(max(i for t, i in pairs if t == s) + 1, s) for s, _ in pairs}
    bad = []
    for seed, i in pairs:
        q = suites[seed][i]
        res = solve_qp(*q.args, backend=backend)
        if q.z_star is None:
            if res.status != q.status:
                bad.append((i, q.status, res.status, int(res.iterations)))
            continue
        if q.kind == 'semidefinite':
            f = lambda z: 0.5 * z @ q.H @ z + q.c @ z   # noqa: E731
            d = abs(f(res.z) - f(q.z_star)) / max(1.0, abs(f(q.z_star)))
        else:
            d = np.linalg.norm(res.z - q.z_star) / max(1.0, np.linalg.norm(q.z_star))
        if res.status != 'solved' or d > 1e-6:
            bad.append((i, res.status, int(res.iterations), d))
    return bad


@pytest.mark.slow
@pytest.mark.parametrize('backend', ['numpy', 'numba'])
def test_the_finisher_solves_or_certifies_where_the_network_stalls(backend):
    if backend == 'numba' and importlib.util.find_spec('numba') is None:
        pytest.fail('numba is pinned in requirements.txt and must be installed')
    assert not _random_failures(FINISHED_RANDOM, backend)


@pytest.mark.slow
@pytest.mark.kernel
@pytest.mark.skipif(importlib.util.find_spec('numba') is None, reason='numba missing')
@pytest.mark.parametrize('index', [714, 87, 338])
def test_backends_agree_on_the_finish_phase(index):
    """The phase 'finish' of both backends, on the same state, gives the same answer.

    QP 714 of random_suite(seed 0) is solvable, 87 infeasible, 338 unbounded; the finisher
    solves from scratch, so the state is the initial point with the finisher due.
    """
    from rmpc_controller.core.solver import numba_kernel as kernel
    from rmpc_controller.core.solver import pdnn, tuning
    from rmpc_controller.core.solver.random_qps import random_suite
    q = random_suite(index + 1, 0)[index]
    opts = tuning.PdnnOptions()
    ko, kc = np.array(opts.vector()), np.array(tuning.vector())
    data = validate_qp(*q.args, None)
    prob = pdnn._scale(data, opts.scaling)
    st = pdnn._initial_point(data, prob, opts)
    pdnn._track_best(prob, st)
    st.finish[:] = 1
    out = pdnn._Outputs(1, q.n, q.m)
    pdnn._finish_phase(prob, st, opts, out)
    h = kernel.symmetrise(data.H[0], q.n)
    raw = (h, data.c[0], data.E[0], data.b[0], data.z_min[0], data.z_max[0])
    sp = kernel.scale(*raw, ko, kc)
    k = q.n + q.m
    vs, sc = np.zeros((kernel.NV, k)), np.zeros(kernel.NS)
    kernel.initial_point(sp, np.zeros(k), False, ko, vs, sc)
    kernel.track_best(sp, vs, sc)
    sc[kernel.S_FINISH] = 1.0
    ws, acts = kernel.polish_workspace(k, True)
    z_out, y_out, info = np.zeros(q.n), np.zeros(q.m), np.zeros(5)
    assert kernel.finish_phase(raw, sp, vs, sc, ko, kc, ws, acts, np.zeros((q.n, q.n)), z_out,
                          y_out, info)
    assert st.done[0] and sc[kernel.S_FINISH] == 2.0 and st.finish[0] == 2
    want = {'solved': 1, 'infeasible': 2, 'unbounded': 3}[q.status]
    assert out.status[0] == int(info[4]) == want
    np.testing.assert_allclose(z_out, out.z[0], rtol=0, atol=1e-9)
    np.testing.assert_allclose(y_out, out.y[0], rtol=0, atol=1e-9)


@pytest.mark.slow
@pytest.mark.kernel
@pytest.mark.skipif(importlib.util.find_spec('numba') is None, reason='numba missing')
@pytest.mark.parametrize('seed', [3, 4, 5])
def test_backends_agree_on_the_warm_polish(seed):
    """Phase 'warm polish': a warm start near the solution is solved unscaled, at once.

    Both backends take the polished point (the same, and OSQP's) with 0 iterations; from
    a far warm start (the first of 10 N(0, 1) draws whose polish chain numpy declines) the
    kernel declines too and its polish sets are back at their start; with polish=False
    the phase does nothing.
    """
    from rmpc_controller.core.solver import numba_kernel as kernel
    from rmpc_controller.core.solver import pdnn, tuning
    qp = random_qp(10, 40, seed)
    n, m, k = 10, 40, 50
    ref = osqp_ref(qp)
    rng = np.random.default_rng(seed)
    near = ref.zeta + 1e-4 * rng.standard_normal(k)
    kc = np.array(tuning.vector())
    far = next(w for w in (10 * rng.standard_normal(k) for _ in range(20))
               if not pdnn._warm_polish(validate_qp(*qp, w), tuning.PdnnOptions(),
                                        pdnn._Outputs(1, n, m))[0])
    for warm, polish, want in ((near, True, True), (far, True, False), (near, False, False)):
        opts = tuning.PdnnOptions(polish=polish)
        ko = np.array(opts.vector())
        data = validate_qp(*qp, warm)
        out = pdnn._Outputs(1, n, m)
        solved = pdnn._warm_polish(data, opts, out)
        h = kernel.symmetrise(data.H[0], n)
        raw = (h, data.c[0], data.E[0], data.b[0], data.z_min[0], data.z_max[0])
        ws, acts = kernel.polish_workspace(k, True)
        z_out, y_out, info = np.zeros(n), np.zeros(m), np.zeros(5)
        got = kernel.warm_polish(raw, data.warm_start[0], True, ko, kc, ws, acts, z_out, y_out,
                            info)
        assert bool(solved[0]) is want and got is want
        if want:
            assert out.status[0] == int(info[4]) == 1 and out.it[0] == info[1] == 0
            assert out.res[0] <= 1e-9 and info[2] <= 1e-9
            np.testing.assert_allclose(z_out, out.z[0], rtol=0, atol=1e-10)
            np.testing.assert_allclose(y_out, out.y[0], rtol=0, atol=1e-10)
            assert np.max(np.abs(z_out - ref.z)) <= Z_TOL
        else:
            assert out.status[0] == 0 and not out.conv[0]
            assert not acts[:2].any() and (acts[2] == 2).all()


def test_a_declined_warm_polish_leaves_the_solve_as_without_it(monkeypatch):
    """Where the warm polish declines, the numpy solve is bitwise the one without it."""
    from rmpc_controller.core.solver import pdnn
    qp = random_qp(10, 40, 6)
    rng = np.random.default_rng(6)
    warm = next(w for w in (10 * rng.standard_normal(50) for _ in range(20))
                if not pdnn._warm_polish(validate_qp(*qp, w), pdnn.PdnnOptions(),
                                         pdnn._Outputs(1, 10, 40))[0])
    with_phase = solve_qp(*qp, warm_start=warm, backend='numpy')
    monkeypatch.setattr(pdnn, '_warm_polish',
                        lambda data, opts, out: np.zeros(data.batch_size, dtype=bool))
    without = solve_qp(*qp, warm_start=warm, backend='numpy')
    assert with_phase.converged and with_phase.iterations > 0
    for name in ('z', 'y', 'iterations', 'residual', 'network_time', 'status'):
        np.testing.assert_array_equal(getattr(with_phase, name), getattr(without, name))


@pytest.mark.kernel
@pytest.mark.skipif(importlib.util.find_spec('numba') is None, reason='numba missing')
def test_every_layout_and_write_flag_runs_the_one_compiled_driver():
    """C, Fortran, strided, broadcast and read-only batches run the drivers' one signature.

    The drivers are compiled for read-only arrays of any layout and then closed to new
    signatures, so a mix numba had not seen would be refused (the runner returns None)
    instead of compiling the kernel again; the results are bitwise those of plain C arrays
    (serial and threaded).
    """
    from rmpc_controller.core.solver import numba_kernel as kernel
    from rmpc_controller.core.solver import tuning
    for nb in (3, kernel.PARALLEL_FROM):
        qps = [random_qp(6, 15, 900 + i) for i in range(nb)]
        plain = [np.ascontiguousarray(np.stack([q[j] for q in qps])) for j in range(6)]
        run = kernel.trusted_runner(tuning.PdnnOptions())
        want = run(*plain, None)
        fortran = [np.asfortranarray(a) for a in plain]
        strided = [np.repeat(a, 2, axis=-1)[..., ::2] for a in plain]
        frozen = [a.copy() for a in plain]
        for a in frozen:
            a.flags.writeable = False
        box = [np.broadcast_to(plain[j][:1], plain[j].shape) for j in (4, 5)]
        same = plain[:4] + box                       # stride-0 bounds, as one box for all
        want_box = run(*plain[:4], *[np.ascontiguousarray(b) for b in box], None)
        for data, ref in ((fortran, want), (strided, want), (frozen, want), (same, want_box)):
            assert not all(a.flags.c_contiguous and a.flags.writeable for a in data)
            got = run(*data, None)
            for g, w in zip(got, ref):
                np.testing.assert_array_equal(g, w)
        assert ref[2].all()
    for drive in (kernel._driver(False), kernel._driver(True)):
        assert drive.signatures == [kernel.signature()]
    # a float32 batch is not compiled for: numba refuses it and the runner runs nothing
    assert run(*[a.astype(np.float32) for a in plain], None) is None
    assert kernel._driver(False).signatures == [kernel.signature()]


@pytest.mark.slow
@pytest.mark.processes
@pytest.mark.build
@pytest.mark.kernel
def test_rmpc_compile_readies_both_drivers(tmp_path):
    """``rmpc_compile --json`` (the install step) compiles or loads the drivers, exit 0."""
    pytest.importorskip('numba')
    exe = os.path.join(os.path.dirname(sys.executable), 'rmpc_compile')
    cmd = [exe] if os.path.exists(exe) else [sys.executable, '-m',
                                             'rmpc_controller.tools.compile_kernel']
    proc = subprocess.run(cmd + ['--json'], capture_output=True, text=True, timeout=900,
                          cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    import json
    out = json.loads(proc.stdout)
    assert set(out['seconds']) == {'serial', 'parallel', 'eliminate', 'planner', 'hold_policy'}
    assert all(s >= 0 for s in out['seconds'].values())
    assert os.path.isdir(out['cache_dir'])
    assert any(f.startswith('numba_kernel._drive_serial') and f.endswith('.nbi')
               for f in os.listdir(out['cache_dir']))
    from rmpc_controller.tools import compile_kernel
    stamp = json.loads(open(os.path.join(out['cache_dir'], compile_kernel.STAMP)).read())
    assert stamp == compile_kernel.environment()
    assert compile_kernel.stale_cache(out['cache_dir'])[0] == []
    from rmpc_controller.core import reeds_shepp  # the shortest-path planner, stamped too
    planner = reeds_shepp.cache_dir()
    assert any(f.startswith('reeds_shepp._plan') for f in os.listdir(planner))
    assert any(f.startswith('reference._track') for f in os.listdir(planner))
    assert compile_kernel.stale_cache(planner) == ([], compile_kernel.environment())
    proc = subprocess.run(cmd + ['--serial-only'], capture_output=True, text=True,
                          timeout=900, cwd=tmp_path)
    assert proc.returncode == 0 and 'serial driver' in proc.stdout
    assert 'parallel' not in proc.stdout and 'elimination' not in proc.stdout


def test_a_kernel_cache_of_other_versions_or_without_its_stamp_is_stale(tmp_path, monkeypatch):
    """rmpc_compile removes a cache that numba would load although numpy & co. changed."""
    import json

    from rmpc_controller.tools import compile_kernel
    here = {'python': '3.11.7', 'numpy': '1.26.4', 'scipy': '1.11.4', 'numba': '0.68.1',
            'llvmlite': '0.50.0'}
    monkeypatch.setattr(compile_kernel, 'environment', lambda: dict(here))
    assert compile_kernel.stale_cache(None) == ([], None)
    assert compile_kernel.stale_cache(str(tmp_path)) == ([], None)      # nothing cached
    files = [tmp_path / 'numba_kernel._drive_serial-1.py311.nbi',
             tmp_path / 'numba_kernel._drive_serial-1.py311.1.nbc']
    for f in files:
        f.write_bytes(b'x')
    assert compile_kernel.stale_cache(str(tmp_path)) == (sorted(files), None)   # no stamp
    stamp = tmp_path / compile_kernel.STAMP
    stamp.write_text('not json')
    assert compile_kernel.stale_cache(str(tmp_path))[0] == sorted(files)
    stamp.write_text(json.dumps({**here, 'numpy': '2.4.6'}))
    stale, old = compile_kernel.stale_cache(str(tmp_path))
    assert stale == sorted(files) and old['numpy'] == '2.4.6'
    stamp.write_text(json.dumps(here))
    assert compile_kernel.stale_cache(str(tmp_path)) == ([], here)
