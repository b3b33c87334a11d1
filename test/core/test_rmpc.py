"""The two-subsystem controller: excitation, heading reference, batching, fallbacks."""

import math

import numpy as np
import pytest

from rmpc_controller.core.chained import wrap_angle
from rmpc_controller.core.config import ControllerConfig, paper_config
from rmpc_controller.core.kinematics import integrate_unicycle
from rmpc_controller.core.rmpc import RMPC, excitation_sign
from rmpc_controller.core.solver.osqp_reference import solve_qp_osqp


def closed_loop(cfg, starts, ticks):
    ctrl = RMPC(cfg, batch=len(starts))
    pose = np.array(starts, float)
    ctrl.reset(pose)
    recs = []
    for _ in range(ticks):
        rec = ctrl.step(pose)
        recs.append(rec)
        pose = integrate_unicycle(pose, rec.v, rec.omega, cfg.period)
    return ctrl, recs, pose


@pytest.mark.parametrize('solver', ['pdnn', 'osqp'])
def test_excitation_and_inverse_input_map(solver):
    cfg = ControllerConfig(solver=solver, excitation='clock', excitation_lambda=0.6,
                           excitation_alpha=0.4, excitation_sign='fixed')
    _, recs, _ = closed_loop(cfg, [[1.0, 0.5, 0.3]], 12)
    for k, r in enumerate(recs):
        e = 0.6 * math.exp(-0.4 * k * 0.1)
        assert r.excitation[0] == pytest.approx(e, rel=1e-12)
        assert r.u1[0] == pytest.approx(r.u1_star[0] + e, abs=1e-12)
        assert r.omega[0] == r.u1[0]
        assert r.v[0] == pytest.approx(r.u2[0] + r.u1[0] * r.xi1[0], abs=1e-12)
        assert abs(r.omega[0]) <= cfg.omega_max + 1e-6
        assert abs(r.v[0]) <= cfg.v_max + 1e-6
        assert r.sub1.converged[0] and r.sub2.converged[0]


def test_reference_mode_state_obeys_the_mpc_model_exactly():
    """Theta - theta_e(t) evolves as x1+ = x1 + T u1* (what subsystem 1 predicts)."""
    cfg = ControllerConfig(solver='osqp', excitation='clock')
    _, recs, _ = closed_loop(cfg, [[-2.0, 1.0, 2.0]], 40)
    for a, b in zip(recs[:-1], recs[1:]):
        expected = a.x1_mpc[0] + cfg.period * a.u1_star[0]
        assert wrap_angle(b.x1_mpc[0] - expected) == pytest.approx(0.0, abs=1e-9)
        # the first predicted heading is the realised one
        assert wrap_angle(a.pred_x1[0, 0] - b.x1[0]) == pytest.approx(0.0, abs=1e-9)


def test_error_excitation_is_the_line_of_sight_and_its_rate():
    """Error mode: x1 = theta - line of sight (either end), u1 = u1* + v xi1 / rho^2."""
    cfg = ControllerConfig(solver='osqp')
    ctrl, recs, _ = closed_loop(cfg, [[-2.0, 1.0, 2.0]], 40)
    v_prev = 0.0
    for a, b in zip(recs[:-1], recs[1:]):
        # the first predicted heading is the realised one
        assert wrap_angle(a.pred_x1[0, 0] - b.x1[0]) == pytest.approx(0.0, abs=1e-9)
        xi1, xi2 = a.xi1[0], a.xi2[0]
        rate = np.clip(v_prev * xi1 / (xi1 ** 2 + xi2 ** 2), -0.5, 0.5)
        assert a.excitation[0] == pytest.approx(rate, abs=1e-12)
        assert a.u1[0] == pytest.approx(a.u1_star[0] + a.excitation[0], abs=1e-12)
        v_prev = a.v[0]
    # the robot's axis points at the goal (xi1 = 0) after the first turn, the goal ahead
    # of its nearer end
    r = recs[-1]
    assert abs(r.xi1[0]) < 0.05 * abs(r.xi2[0])


def test_subsystem2_prediction_matches_the_realised_chained_state():
    """With the first u1 known, the first predicted xi is the Euler step of eq. (3)."""
    cfg = ControllerConfig(solver='osqp')
    _, recs, _ = closed_loop(cfg, [[3.0, 2.0, 0.0]], 5)
    for r in recs:
        xi1, xi2, u1, u2 = r.xi1[0], r.xi2[0], r.u1[0], r.u2[0]
        np.testing.assert_allclose(r.pred_xi[0, 0], [xi1 + 0.1 * u1 * xi2, xi2 + 0.1 * u2],
                                   atol=1e-12)


def test_unconstrained_first_tick_equals_the_lq_optimum():
    """Small state, no active bound: the first increment is -H^-1 c of the condensed LQ."""
    cfg = paper_config(solver='pdnn', excitation_lambda=0.01, excitation_alpha=1.0)
    ctrl = RMPC(cfg)
    ctrl.reset()
    rec = ctrl.step(np.array([0.02, -0.01, 0.03]))
    for qp, z in ((rec.sub1.qp, rec.sub1.z), (rec.sub2.qp, rec.sub2.z)):
        lq = -np.linalg.solve(qp.H[0], qp.c[0])
        assert np.all(qp.E[0] @ lq < qp.b[0]) and np.all(np.abs(lq) < qp.z_max[0])
        np.testing.assert_allclose(z[0], lq, atol=1e-7)


@pytest.mark.parametrize('xy, sign', [((3, 2), -1), ((-2, -2), -1), ((1, -1), 1),
                                      ((-1, 1), 1), ((2, 0), 1)])
def test_excitation_sign_follows_the_line_of_sight(xy, sign):
    lam = excitation_sign(np.array([[xy[0], xy[1], 0.3]]), np.array([0.75]))
    assert lam[0] == pytest.approx(0.75 * sign)


def test_batched_lockstep_equals_single_runs():
    starts = [[3.0, 2.0, 0.0], [-1.0, 1.0, 1.5], [0.5, -2.0, -2.0]]
    cfg = ControllerConfig(solver='pdnn')
    _, recs, pose = closed_loop(cfg, starts, 25)
    for i, s in enumerate(starts):
        _, r1, p1 = closed_loop(cfg, [s], 25)
        np.testing.assert_allclose(pose[i], p1[0], atol=1e-9)
        np.testing.assert_allclose([r.v[i] for r in recs], [r.v[0] for r in r1],
                                   atol=1e-9)


def test_pdnn_and_osqp_controllers_agree_tick_by_tick():
    _, ra, pa = closed_loop(ControllerConfig(solver='pdnn'), [[3.0, 2.0, 0.0]], 60)
    _, rb, pb = closed_loop(ControllerConfig(solver='osqp'), [[3.0, 2.0, 0.0]], 60)
    np.testing.assert_allclose([r.v[0] for r in ra], [r.v[0] for r in rb], atol=1e-5)
    np.testing.assert_allclose(pa, pb, atol=1e-5)


def test_pdnn_at_its_cap_falls_back_and_stays_in_bounds():
    cfg = ControllerConfig(solver='pdnn', pdnn_max_iter=1, pdnn_polish=False)
    _, recs, _ = closed_loop(cfg, [[3.0, 2.0, 0.0]], 5)
    assert all(r.sub1.fallback[0] or r.sub2.fallback[0] for r in recs)
    for r in recs:
        assert np.isfinite(r.v).all() and np.isfinite(r.omega).all()
        assert r.sub1.violation[0] <= 1e-6 and r.sub2.violation[0] <= 1e-6
        assert abs(r.omega[0]) <= cfg.omega_max + 1e-6
    shift = ControllerConfig(solver='pdnn', pdnn_max_iter=1, pdnn_polish=False, fallback='shift')
    _, recs, _ = closed_loop(shift, [[3.0, 2.0, 0.0]], 3)
    assert all(np.isfinite(r.v).all() for r in recs)


@pytest.mark.slow
def test_rearm_restarts_the_excitation_after_a_push():
    cfg = ControllerConfig(solver='osqp', excitation='clock')
    ctrl, _, pose = closed_loop(cfg, [[1.0, -1.0, -1.5]], 200)
    assert np.hypot(*pose[0, :2]) < 0.05 and ctrl.rearms[0] == 0
    pushed = pose + np.array([[0.0, 0.4, 0.0]])
    rec = ctrl.step(pushed)
    assert ctrl.rearms[0] == 1 and rec.tau[0] == 0.0
    assert abs(rec.lam[0]) == pytest.approx(0.75 * 0.4, rel=0.01)


@pytest.mark.slow
def test_disturbance_trigger_holds_a_robot_pushed_around_near_the_goal():
    # The sim's uniform disturbance (|d| <= 0.05 on x1, xi1, xi2 each tick), 24 robots in
    # lockstep from fig6's start, 40 s: with the prediction-error trigger on, the excitation
    # restarts when the robot is pushed away, so it stays near the goal; without it the
    # robot drifts once the excitation has died out.
    from rmpc_controller.tools.sim_cli import simulate
    starts = np.tile([[3.0, 2.0, 0.0]], (24, 1))
    final = {}
    for thr in (0.0, 0.01):
        cfg = ControllerConfig(robust='tightened', excitation='clock',
                               rearm_prediction_error=thr)
        run = simulate(cfg, starts, duration=40.0, disturbance='uniform', seed=3,
                       keep_history=False)
        poses = run['poses']
        final[thr] = np.hypot(poses[-100:, :, 0], poses[-100:, :, 1])   # last 10 s
    assert np.median(final[0.01]) < 0.25 < np.median(final[0.0])
    assert np.median(final[0.01]) < 0.5 * np.median(final[0.0])


@pytest.mark.slow
def test_disturbance_trigger_leaves_an_undisturbed_approach_alone():
    on = ControllerConfig(solver='osqp', excitation='clock', rearm_prediction_error=0.01)
    ctrl, recs, pose = closed_loop(on, [[3.0, 2.0, 0.0]], 200)
    assert ctrl.rearms[0] == 0
    assert max(r.prediction_error[0] for r in recs) < 0.5 * on.rearm_prediction_error
    _, _, pose_off = closed_loop(ControllerConfig(solver='osqp', excitation='clock'),
                                 [[3.0, 2.0, 0.0]], 200)
    np.testing.assert_allclose(pose, pose_off, atol=1e-12)


def test_bad_inputs_are_rejected():
    ctrl = RMPC(ControllerConfig())
    with pytest.raises(ValueError, match='pose_error must be finite'):
        ctrl.step(np.array([np.nan, 0.0, 0.0]))
    with pytest.raises(ValueError, match=r'batch \(=0\)'):
        RMPC(ControllerConfig(), batch=0)


def test_osqp_backend_is_a_reference_for_the_recorded_qps():
    cfg = ControllerConfig(solver='pdnn', robust='paper')
    _, recs, _ = closed_loop(cfg, [[-2.0, -2.0, -1.0]], 10)
    for r in recs:
        for qp, z in ((r.sub1.qp, r.sub1.z), (r.sub2.qp, r.sub2.z)):
            ref = solve_qp_osqp(qp.H[0], qp.c[0], qp.E[0], qp.b[0], qp.z_min[0], qp.z_max[0])
            assert np.abs(np.asarray(ref.z) - z[0]).max() <= 1e-5


def test_fallback_keeps_the_velocity_rows_when_it_drops_the_state_rows():
    from rmpc_controller.core.qp import QPData
    # z wants 10; input rows |z| <= 5; state rows z <= -1 and -z <= -1 (infeasible);
    # one extra (velocity) row z <= 3
    e = np.array([[[1.0], [-1.0], [1.0], [-1.0], [1.0]]])
    b = np.array([[5.0, 5.0, -1.0, -1.0, 3.0]])
    one = QPData(np.array([[[1.0]]]), np.array([[-10.0]]), e, b, np.array([[-9.0]]),
                 np.array([[9.0]]), 1, 2)
    assert one.without_state_rows().E.shape[1] == 3
    zeta = np.zeros((1, 6))
    z = RMPC._fallback_osqp(one, zeta, 0, same=False)
    assert z[0] == pytest.approx(3.0, abs=1e-3)       # not 5: the velocity row was kept
    plain = QPData(one.H, one.c, e[:, :4], b[:, :4], one.z_min, one.z_max, 1, 2)
    assert RMPC._fallback_osqp(plain, np.zeros((1, 5)), 0, same=False)[0] == \
        pytest.approx(5.0, abs=1e-3)                  # no extra rows: input rows only


def test_an_osqp_controller_ignores_the_pdnn_backend_variable(monkeypatch):
    # the PDNN backend is resolved at the first PDNN solve, so an OSQP controller neither
    # needs numba nor fails on a bad $RMPC_PDNN_BACKEND; a PDNN controller names it
    from rmpc_controller.core.solver.result import QPError
    monkeypatch.setenv('RMPC_PDNN_BACKEND', 'fortran')
    rec = RMPC(ControllerConfig(solver='osqp')).step(np.array([[1.0, 1.0, 0.0]]))
    assert np.isfinite(rec.v).all()
    with pytest.raises(QPError, match='backend must be one of'):
        RMPC(ControllerConfig(solver='pdnn')).step(np.array([[1.0, 1.0, 0.0]]))


@pytest.mark.kernel
def test_each_subsystem_keeps_its_own_reused_pdnn_result():
    """RMPC solves each subsystem with its own solver, whose one result is reused per tick.

    The results are overwritten in place (trusted_solver(reuse=True)); the controller's
    tick-by-tick agreement with OSQP (above) shows it copies all it keeps before that.
    """
    r = RMPC(ControllerConfig(solver='pdnn'))
    seen = {1: [], 2: []}
    real = r._pdnn_solver

    def spy(sub):
        solve = real(sub)

        def wrapped(*args):
            seen[sub].append(solve(*args))
            return seen[sub][-1]
        return wrapped
    r._pdnn_solver = spy
    for _ in range(4):
        r.step(np.array([[3.0, 2.0, 0.0]]))
    assert len(seen[1]) == len(seen[2]) == 4
    assert all(res is seen[1][0] for res in seen[1])
    assert all(res is seen[2][0] for res in seen[2])
    assert seen[1][0] is not seen[2][0]
