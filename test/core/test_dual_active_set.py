"""The dual active-set finisher of the PDNN (Goldfarb-Idnani) against OSQP and Farkas."""

import numpy as np
import pytest

from rmpc_controller.core.solver import dual_active_set as D  # noqa: N812
from rmpc_controller.core.solver.osqp_reference import solve_qp_osqp
from rmpc_controller.core.solver.random_qps import random_qp


def _run(q, reg=0.0):
    n, m = q.n, q.m
    z, y, cert = np.zeros(n), np.zeros(m), np.zeros(m)
    status = D.dual_active_set((q.H, q.c, q.E, q.b, q.z_min, q.z_max), n, m, reg,
                               10 * (m + 2 * n) + 100, z, y, cert)
    return status, z, y, cert


@pytest.mark.parametrize('kind', ['solved', 'degenerate'])
def test_strictly_convex_random_qps_match_osqp_and_the_kkt_conditions(kind):
    rng = np.random.default_rng(13)
    for _ in range(40):
        n = int(rng.integers(1, 16))
        q = random_qp(rng, n, int(rng.integers(0, 40)), float(10 ** rng.uniform(0, 4)), kind)
        status, z, y, _ = _run(q)
        assert status == D.DAS_SOLVED
        ref = solve_qp_osqp(*q.args, eps_abs=1e-10, eps_rel=1e-10)
        scale = max(1.0, np.linalg.norm(q.z_star))
        assert np.linalg.norm(z - q.z_star) / scale <= 1e-7
        assert np.linalg.norm(z - ref.z) / scale <= 1e-5    # OSQP's own accuracy
        assert np.all(y <= 0.0)
        assert np.all(q.E @ z - q.b <= 1e-9 * np.maximum(1.0, np.abs(q.b)))
        assert np.all(np.abs(y * (q.E @ z - q.b)) <= 1e-9)
        g = q.H @ z + q.c - q.E.T @ y          # the box's normal cone at z
        free = (z > q.z_min + 1e-9) & (z < q.z_max - 1e-9)
        assert np.max(np.abs(g[free]), initial=0.0) <= 1e-8 * max(1.0, np.abs(q.c).max())


def test_infeasible_rows_give_a_farkas_certificate():
    rng = np.random.default_rng(5)
    for _ in range(30):
        q = random_qp(rng, int(rng.integers(1, 12)), int(rng.integers(2, 30)), 100.0,
                      'infeasible')
        status, _, _, cert = _run(q)
        if status == D.DAS_SOLVED:          # infeasible only through the box: must fail
            pytest.fail('an infeasible QP was solved')
        assert status == D.DAS_INFEASIBLE
        assert np.all(cert >= 0.0) and cert.max() > 0.0
        # min over the box of cert^T (E z - b) > 0: no point of the box meets the rows
        g = cert @ q.E
        lo, hi = q.z_min, q.z_max
        zb = np.where(g > 0, lo, hi)
        assert np.all(np.isfinite(zb[np.abs(g) > 1e-9 * cert.max()]))
        zb = np.where(np.abs(g) > 1e-9 * cert.max(), zb, 0.0)
        assert g @ zb - cert @ q.b > 1e-9 * cert.max()


def test_a_semidefinite_hessian_is_refused_without_regularisation():
    rng = np.random.default_rng(2)
    q = random_qp(rng, 6, 8, 10.0, 'unbounded')
    assert _run(q)[0] == D.DAS_FAILED
    assert _run(q, reg=1e-6 * np.abs(q.H).max())[0] == D.DAS_SOLVED


@pytest.mark.kernel
def test_the_kernel_compiles_the_same_functions():
    numba = pytest.importorskip('numba')
    from rmpc_controller.core.solver import numba_kernel
    assert isinstance(numba_kernel.dual_active_set, numba.core.registry.CPUDispatcher)
    rng = np.random.default_rng(3)
    q = random_qp(rng, 9, 25, 1e3, 'solved')
    n, m = q.n, q.m
    out = [np.zeros(n), np.zeros(m), np.zeros(m)]
    st = numba_kernel.dual_active_set((q.H, q.c, q.E, q.b, q.z_min, q.z_max), n, m, 0.0, 500,
                                      *out)
    ref = _run(q)
    assert st == ref[0] == D.DAS_SOLVED
    np.testing.assert_allclose(out[0], ref[1], rtol=0, atol=1e-12)
    np.testing.assert_allclose(out[1], ref[2], rtol=0, atol=1e-12)


@pytest.mark.kernel
def test_the_kernel_names_the_finisher_it_was_compiled_with():
    """A change of dual_active_set.py must also change numba_kernel.py (numba's cache key)."""
    import hashlib
    import os
    pytest.importorskip('numba')
    from rmpc_controller.core.solver import numba_kernel
    with open(os.path.join(os.path.dirname(D.__file__), 'dual_active_set.py'), 'rb') as f:
        assert hashlib.sha256(f.read()).hexdigest() == numba_kernel.DUAL_ACTIVE_SET_SHA256


def _null(h):
    lam, vec = np.linalg.eigh(h)
    null = lam <= 1e-10 * max(lam[-1], 0.0)
    basis = np.zeros(h.shape)
    basis[:, :int(null.sum())] = vec[:, null]
    return basis, int(null.sum())


def _recession(q, basis=None):
    basis, p = _null(q.H) if basis is None else basis
    dz = np.zeros(q.n)
    ok = D.recession(q.c, q.E, q.z_min, q.z_max, q.n, q.m, basis, p, 2000, dz)
    return ok, dz


def test_the_recession_direction_of_a_small_qp_is_the_analytic_one():
    """H = diag(1, 0), c = (0, -2): d = (0, 1/2); a row z1 <= 5 makes the QP bounded."""
    from types import SimpleNamespace
    q = SimpleNamespace(H=np.diag([1.0, 0.0]), c=np.array([0.0, -2.0]), E=np.zeros((1, 2)),
                        b=np.array([1.0]), z_min=np.array([-1.0, -np.inf]),
                        z_max=np.array([1.0, np.inf]), n=2, m=1)
    ok, dz = _recession(q)
    assert ok
    np.testing.assert_allclose(dz, [0.0, 0.5], atol=1e-15)
    q.E = np.array([[0.0, 1.0]])
    assert not _recession(q)[0]
    q.E, q.z_max = np.zeros((1, 2)), np.array([1.0, 7.0])    # a finite bound does it too
    assert not _recession(q)[0]


def test_recession_directions_of_random_qps_against_osqp():
    """Unbounded QPs: the minimum-norm d = N w of OSQP on the same QP in w; bounded: none."""
    rng = np.random.default_rng(21)
    found = 0
    for _ in range(30):
        n = int(rng.integers(2, 20))
        q = random_qp(rng, n, int(rng.integers(0, 30)), float(10 ** rng.uniform(0, 4)),
                      'unbounded')
        basis, p = _null(q.H)
        ok, dz = _recession(q, (basis, p))
        assert ok
        found += 1
        # the reference: min 1/2 |w|^2, c^T N w <= -1, E N w <= 0, box recession, by OSQP
        nb = basis[:, :p]
        rows = [q.c @ nb] + list(q.E @ nb)
        rows += [nb[i] for i in range(n) if np.isfinite(q.z_max[i])]
        rows += [-nb[i] for i in range(n) if np.isfinite(q.z_min[i])]
        a = np.array(rows)
        rb = np.zeros(len(rows))
        rb[0] = -1.0
        ref = solve_qp_osqp(np.eye(p), np.zeros(p), a, rb, np.full(p, -np.inf),
                            np.full(p, np.inf), eps_abs=1e-10, eps_rel=1e-10)
        np.testing.assert_allclose(dz, nb @ ref.z, atol=1e-6 * max(1.0, np.abs(dz).max()))
        assert q.c @ dz <= -1.0 + 1e-9 and np.all(q.E @ dz <= 1e-9)
        assert np.linalg.norm(q.H @ dz) <= 1e-8 * np.abs(q.H).max() * np.abs(dz).max()
    assert found == 30
    for _ in range(20):          # semidefinite QPs with a solution: bounded, no direction
        q = random_qp(rng, int(rng.integers(2, 20)), int(rng.integers(0, 30)), 100.0,
                      'semidefinite')
        assert not _recession(q)[0]
