"""Condensed prediction vs step-by-step simulation, and the QP builders vs their costs."""

import itertools

import numpy as np
import pytest

from rmpc_controller.core.chained import from_chained, to_chained
from rmpc_controller.core.kinematics import integrate_unicycle
from rmpc_controller.core.prediction import (
    add_lateral_cost,
    hold_matrix,
    predict_subsystem1,
    predict_subsystem2,
)
from rmpc_controller.core.qp import build_qp
from rmpc_controller.core.solver.osqp_reference import solve_qp_osqp

T = 0.1


def simulate1(x0, u_prev, du, n):
    u = u_prev + hold_matrix(n, du.size) @ du
    x, out = x0, []
    for j in range(n):
        x = x + T * u[j]
        out.append(x)
    return np.array(out)


def simulate2(xi0, u2_prev, u1, du, n):
    u2 = u2_prev + hold_matrix(n, du.size) @ du
    xi, out = np.array(xi0, float), []
    for j in range(n):
        xi = np.array([xi[0] + T * u1[j] * xi[1], xi[1] + T * u2[j]])
        out.extend(xi)
    return np.array(out)


@pytest.mark.parametrize('n, nu', [(1, 1), (3, 2), (15, 5), (20, 20)])
def test_subsystem1_prediction_is_exact(n, nu):
    rng = np.random.default_rng(n)
    x0, up = rng.normal(size=4), rng.normal(size=4)
    p = predict_subsystem1(x0, up, n, nu, T)
    for b in range(4):
        du = rng.normal(size=nu)
        np.testing.assert_allclose(p.f[b] + p.G[b] @ du, simulate1(x0[b], up[b], du, n),
                                   rtol=0, atol=1e-12)


@pytest.mark.parametrize('n, nu', [(1, 1), (3, 2), (15, 8), (25, 25)])
def test_subsystem2_prediction_is_exact(n, nu):
    rng = np.random.default_rng(100 + n)
    xi0, up, u1 = rng.normal(size=(3, 2)), rng.normal(size=3), rng.normal(size=(3, n))
    p = predict_subsystem2(xi0, up, u1, nu, T)
    for b in range(3):
        du = rng.normal(size=nu)
        np.testing.assert_allclose(p.f[b] + p.G[b] @ du, simulate2(xi0[b], up[b], u1[b], du, n),
                                   rtol=0, atol=1e-12)


def test_the_midpoint_prediction_is_exact_for_its_rule_and_closer_to_the_unicycle():
    """Robots marked ``midpoint``: xi1(j+1) = xi1(j) + T u1(j) (xi2(j) + T u2(j) / 2)."""
    rng = np.random.default_rng(7)
    n, nu = 12, 6
    xi0, up, u1 = rng.normal(size=(3, 2)), rng.normal(size=3), rng.normal(size=(3, n))
    mid = np.array([True, False, True])
    p = predict_subsystem2(xi0, up, u1, nu, T, midpoint=mid)
    euler = predict_subsystem2(xi0, up, u1, nu, T)
    for b in range(3):
        du = rng.normal(size=nu)
        u2 = up[b] + hold_matrix(n, nu) @ du
        xi, want = np.array(xi0[b], float), []
        for j in range(n):
            lever = xi[1] + (0.5 * T * u2[j] if mid[b] else 0.0)
            xi = np.array([xi[0] + T * u1[b, j] * lever, xi[1] + T * u2[j]])
            want.extend(xi)
        np.testing.assert_allclose(p.f[b] + p.G[b] @ du, want, rtol=0, atol=1e-12)
        if not mid[b]:
            np.testing.assert_array_equal(p.G[b], euler.G[b])
    # a robot holding the goal: full turn and full speed over one step from xi2 = 0.05
    pose = from_chained(np.array([0.02, 0.03, 0.05]))
    v, w = -0.5, 0.5
    exact = to_chained(integrate_unicycle(pose, v, w, T))[1]
    chi = to_chained(pose)
    u2 = v - w * chi[1]
    one = predict_subsystem2(chi[None, 1:], np.array([u2]), np.array([[w]]), 1, T,
                             midpoint=np.array([True]))
    plain = predict_subsystem2(chi[None, 1:], np.array([u2]), np.array([[w]]), 1, T)
    assert abs(one.f[0, 0] - exact) < 0.2 * abs(plain.f[0, 0] - exact)


def test_the_lateral_cost_is_the_weighted_square_of_xi1_predicted():
    """add_lateral_cost adds weight ||xi1(k+1..k+N)||^2 as a quadratic in QP 1's du."""
    rng = np.random.default_rng(5)
    b, n, nu = 3, 15, 5
    xi0, x2, known = rng.normal(size=(b, 2)), rng.normal(size=(b, n + 1)), rng.normal(size=(b, n))
    weight = np.array([2.0, 0.0, 5.0])
    h0 = rng.normal(size=(b, nu + 2, nu + 2))
    c0 = rng.normal(size=(b, nu + 2))
    h, c = h0.copy(), c0.copy()
    add_lateral_cost(h, c, xi0, x2, known, weight, nu, T)
    for i in range(b):
        du = rng.normal(size=nu)
        u1 = known[i] + hold_matrix(n, nu) @ du
        xi1, path = xi0[i, 0], []
        for j in range(n):
            xi1 += T * u1[j] * 0.5 * (x2[i, j] + x2[i, j + 1])
            path.append(xi1)
        free = known[i].copy()
        xi1, base = xi0[i, 0], []
        for j in range(n):
            xi1 += T * free[j] * 0.5 * (x2[i, j] + x2[i, j + 1])
            base.append(xi1)
        z = np.r_[du, 0.0, 0.0]
        added = 0.5 * z @ (h[i] - h0[i]) @ z + (c[i] - c0[i]) @ z
        # the cost up to its constant (the value at du = 0)
        assert added == pytest.approx(weight[i] * (np.sum(np.square(path)) -
                                                    np.sum(np.square(base))), abs=1e-9)
    np.testing.assert_array_equal(h[1], h0[1])
    np.testing.assert_array_equal(h[:, nu:], h0[:, nu:])


def test_chained_euler_model_matches_unicycle_to_second_order():
    """One Euler step of eq. (3) vs the exact unicycle over T: error O(T^2)."""
    pose = np.array([1.3, -0.7, 0.4])
    v, w = 0.4, -0.3
    errs = []
    for dt in (0.1, 0.05, 0.025):
        chi = to_chained(pose)
        u1, u2 = w, v - w * chi[1]
        euler = chi + dt * np.array([u1, u1 * chi[2], u2])
        exact = to_chained(integrate_unicycle(pose, v, w, dt))
        errs.append(np.abs(euler - exact).max())
        assert np.abs(from_chained(euler) - integrate_unicycle(pose, v, w, dt)).max() < dt ** 2
    assert errs[0] / errs[1] == pytest.approx(4.0, rel=0.1)
    assert errs[1] / errs[2] == pytest.approx(4.0, rel=0.1)


def test_disturbance_bound_is_the_exact_worst_case():
    """w_bound equals the max over all vertex disturbance sequences (N = 3)."""
    n = 3
    u1 = np.array([[0.4, -0.7, 0.2]])
    p = predict_subsystem2(np.zeros((1, 2)), np.zeros(1), u1, 2, T)
    worst = np.zeros(2 * n)
    for signs in itertools.product((-1.0, 1.0), repeat=2 * n):
        d = np.array(signs).reshape(n, 2)
        xi, dev = np.zeros(2), []
        for j in range(n):
            xi = np.array([xi[0] + T * u1[0, j] * xi[1], xi[1]]) + d[j]
            dev.extend(xi)
        worst = np.maximum(worst, np.abs(dev))
    np.testing.assert_allclose(p.w_bound[0], worst, rtol=0, atol=1e-12)
    np.testing.assert_allclose(predict_subsystem1(np.zeros(1), np.zeros(1), 4, 2, T).w_bound[0],
                               [1, 2, 3, 4])


def _qp_case(mode, seed=0, d_max=0.05, x_max=10.0):
    rng = np.random.default_rng(seed)
    n, nu = 6, 3
    u1 = rng.uniform(-0.5, 0.5, (1, n))
    p = predict_subsystem2(rng.normal(size=(1, 2)), np.array([0.1]), u1, nu, T)
    w = rng.uniform(0.05, 1.0, (1, 2 * n))
    lim = np.full((1, 2 * n), x_max)
    qp = build_qp(p, w, 0.1, np.array([0.1]), np.zeros((1, nu)), 7.57, 2.0, -lim, lim, mode,
                  d_max)
    return p, w, qp


@pytest.mark.parametrize('mode', ['none', 'tightened', 'paper'])
def test_qp_objective_equals_mpc_cost(mode):
    """1/2 z'Hz + c'z + const equals ||f + G du (+ d)||_Q^2 + R ||du||^2 for any z."""
    p, w, qp = _qp_case(mode)
    rng = np.random.default_rng(5)
    nu = qp.nu

    def cost(z):
        x = p.f[0] + p.G[0] @ z[:nu] + (z[nu:] if qp.n_dist else 0.0)
        return x @ (w[0] * x) + 0.1 * z[:nu] @ z[:nu]

    def quad(z):
        return 0.5 * z @ qp.H[0] @ z + qp.c[0] @ z

    const = cost(np.zeros(qp.H.shape[1]))
    for _ in range(5):
        z = rng.normal(size=qp.H.shape[1])
        assert quad(z) + const == pytest.approx(cost(z), rel=1e-12, abs=1e-12)
    assert qp.n_dist == (12 if mode == 'paper' else 0)


def test_unconstrained_qp_solution_is_the_least_squares_optimum():
    p, w, qp = _qp_case('none')
    res = solve_qp_osqp(qp.H[0], qp.c[0], qp.E[0], qp.b[0], qp.z_min[0], qp.z_max[0])
    # the same problem as a stacked least-squares problem, solved independently
    a = np.vstack([np.sqrt(w[0])[:, None] * p.G[0], np.sqrt(0.1) * np.eye(qp.nu)])
    rhs = np.concatenate([-np.sqrt(w[0]) * p.f[0], np.zeros(qp.nu)])
    ls = np.linalg.lstsq(a, rhs, rcond=None)[0]
    assert np.abs(ls).max() < 2.0  # the box is inactive in this case
    np.testing.assert_allclose(res.z, ls, atol=1e-7)


def test_tightened_plan_keeps_bounds_for_every_disturbance():
    """Tightened plan: every vertex disturbance sequence stays inside the bounds.

    The nominal plan of the same problem does not.
    """
    x_max = 0.9
    n, nu, dmax = 6, 3, 0.05
    u1 = np.full((1, n), 0.4)
    xi0 = np.array([[0.2, 0.8]])
    p = predict_subsystem2(xi0, np.array([0.0]), u1, nu, T)
    w = np.full((1, 2 * n), 1.0)
    lim = np.full((1, 2 * n), x_max)
    exits = {}
    for mode in ('none', 'tightened'):
        qp = build_qp(p, w, 1e-3, np.zeros(1), np.zeros((1, nu)), 7.57, 2.0, -lim, lim, mode,
                      dmax)
        # push the optimum outwards so that the state rows bind
        c = qp.c[0] - 50.0 * qp.E[0, 2 * nu:2 * nu + 2 * n].sum(axis=0)
        res = solve_qp_osqp(qp.H[0], c, qp.E[0], qp.b[0], qp.z_min[0], qp.z_max[0])
        assert res.converged
        u2 = hold_matrix(n, nu) @ res.z
        worst = 0.0
        for signs in itertools.product((-dmax, dmax), repeat=n):
            xi = xi0[0].copy()
            for j in range(n):
                xi = np.array([xi[0] + T * u1[0, j] * xi[1], xi[1] + T * u2[j]])
                xi = xi + signs[j]
                worst = max(worst, np.abs(xi).max())
        exits[mode] = worst
    assert exits['tightened'] <= x_max + 1e-9
    assert exits['none'] > x_max


def test_violation_measures_rows_and_box():
    _, _, qp = _qp_case('none')
    z = np.zeros((1, qp.H.shape[1]))
    assert qp.violation(z)[0] == 0.0
    z[0, 0] = 2.5
    assert qp.violation(z)[0] == pytest.approx(0.5)
    with pytest.raises(ValueError, match='mode'):
        build_qp(*_qp_case('none')[:1], np.ones((1, 12)), 0.1, np.zeros(1), np.zeros((1, 3)),
                 1.0, 1.0, -np.ones((1, 12)), np.ones((1, 12)), mode='minmax')
