"""The input-delay prediction against the unicycle's closed form, piece by piece."""

import math

import numpy as np
import pytest

from rmpc_controller.core.latency import CommandHistory


def arc(pose, v, w, dt):
    """Return the unicycle's closed form: a circle of radius v/w (a line for w = 0)."""
    x, y, th = pose
    if w == 0.0:
        return np.array([x + v * dt * math.cos(th), y + v * dt * math.sin(th), th])
    r = v / w
    th1 = th + w * dt
    return np.array([x + r * (math.sin(th1) - math.sin(th)),
                     y - r * (math.cos(th1) - math.cos(th)),
                     math.atan2(math.sin(th1), math.cos(th1))])


def test_no_command_keeps_the_pose():
    h = CommandHistory(1.0)
    pose = np.array([0.3, -0.2, 1.0])
    np.testing.assert_array_equal(h.predict(pose, 0.0, 0.5, 0.03), pose)


def test_one_command_is_the_arc_from_when_it_acts():
    h = CommandHistory(1.0)
    h.sent(10.0, 0.4, 0.3)
    pose = np.array([1.0, 2.0, -0.5])
    # from before it acts (10.03): standing still, then the arc
    got = h.predict(pose, 9.99, 10.23, delay=0.03)
    np.testing.assert_allclose(got, arc(pose, 0.4, 0.3, 0.2), atol=1e-12)
    # no delay, from after it was sent: the arc over the whole interval
    np.testing.assert_allclose(h.predict(pose, 10.05, 10.15), arc(pose, 0.4, 0.3, 0.1),
                               atol=1e-12)


def test_commands_in_turn_are_chained_arcs():
    h = CommandHistory(1.0)
    cmds = [(0.0, 0.5, 0.0), (0.1, -0.2, 0.5), (0.2, 0.3, -0.4), (0.3, 0.0, 0.5)]
    for c in cmds:
        h.sent(*c)
    pose0 = np.array([-0.4, 0.1, 2.9])   # across the +-pi wrap
    d = 0.02
    t_from, t_to = 0.05, 0.37
    want, t = pose0, t_from
    # the wheels: (0.5, 0) until 0.12, (-0.2, 0.5) to 0.22, (0.3, -0.4) to 0.32, then (0, 0.5)
    for (v, w), t_end in zip([(0.5, 0.0), (-0.2, 0.5), (0.3, -0.4), (0.0, 0.5)],
                             [0.12, 0.22, 0.32, t_to]):
        want = arc(want, v, w, t_end - t)
        t = t_end
    np.testing.assert_allclose(h.predict(pose0, t_from, t_to, d), want, atol=1e-12)


def test_the_interval_reversed_or_empty_keeps_the_pose():
    h = CommandHistory(1.0)
    h.sent(0.0, 0.5, 0.5)
    pose = np.array([0.0, 0.0, 0.0])
    np.testing.assert_array_equal(h.predict(pose, 1.0, 1.0), pose)
    np.testing.assert_array_equal(h.predict(pose, 1.0, 0.5), pose)


def test_old_commands_are_dropped_but_the_one_in_effect_is_kept():
    h = CommandHistory(0.5)
    for k in range(20):
        h.sent(0.1 * k, 0.01 * k, 0.0)
    assert len(h) <= 7
    # the command in effect 0.5 s before the newest (sent at 1.4 s) is still known
    assert h.twist_at(1.45) == (0.01 * 14, 0.0)
    assert h.twist_at(1.95) == (0.01 * 19, 0.0)


def test_a_time_before_the_newest_is_a_clock_reset():
    h = CommandHistory(1.0)
    h.sent(5.0, 0.5, 0.0)
    h.sent(1.0, 0.1, 0.0)
    assert len(h) == 1 and h.twist_at(5.0) == (0.1, 0.0)
    h.clear()
    assert len(h) == 0 and h.twist_at(5.0) == (0.0, 0.0)


@pytest.mark.parametrize('bad', [math.nan, math.inf])
def test_non_finite_is_refused(bad):
    h = CommandHistory(1.0)
    with pytest.raises(ValueError, match='finite'):
        h.sent(0.0, bad, 0.0)
    with pytest.raises(ValueError, match='delay'):
        h.predict(np.zeros(3), 0.0, 1.0, bad)
    with pytest.raises(ValueError, match='keep'):
        CommandHistory(bad)
    with pytest.raises(ValueError, match='keep'):
        CommandHistory(0.0)


def test_compensation_restores_the_loop_a_delay_breaks():
    """A 0.2 s input delay makes the shipped controller ring about the goal.

    Predicted over the delay by the commands sent, it settles (10 ms plant steps).
    """
    from rmpc_controller.core.chained import pose_error
    from rmpc_controller.core.config import ControllerConfig
    from rmpc_controller.core.kinematics import integrate_unicycle, saturate_curvature
    from rmpc_controller.core.rmpc import RMPC
    from rmpc_controller.tools import scenarios as scen

    cfg = ControllerConfig.from_dict(scen.controller_params('rob1'))
    start = np.array([0.8, 0.6, 0.2])
    delay, dt = 0.2, 0.01

    def run(compensate: bool) -> np.ndarray:
        ctrl = RMPC(cfg)
        hist = CommandHistory(1.0)
        pose = start.copy()
        ctrl.reset(pose_error(pose[None], np.zeros(3)))
        dist = []
        for k in range(200):           # 20 s of ticks
            t = k * cfg.period
            meas = hist.predict(pose, t, t + delay, delay) if compensate else pose
            rec = ctrl.step(pose_error(meas[None], np.zeros(3)))
            v, w = saturate_curvature(float(rec.v[0]), float(rec.omega[0]),
                                      cfg.v_max, cfg.omega_max)
            hist.sent(t, v, w)
            for j in range(10):        # the plant under the delayed commands
                tau = t + j * dt
                pose = integrate_unicycle(pose, *hist.twist_at(tau - delay), dt)
            dist.append(math.hypot(pose[0], pose[1]))
        return np.array(dist)

    late, compensated = run(False), run(True)
    assert late[-50:].max() > 0.05                # still ringing in the last 5 s
    assert compensated[-50:].max() < 0.05         # settled
