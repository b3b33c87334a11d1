"""The polar-coordinate baseline law (core/baseline.py) against a hand computation."""

import math

import numpy as np
import pytest

from rmpc_controller.core.baseline import polar_law
from rmpc_controller.core.config import ControllerConfig
from rmpc_controller.core.kinematics import integrate_unicycle, saturate_curvature
from rmpc_controller.tools import sim_cli


def hand(x, y, theta, k_rho=1.0, k_a=3.0, k_b=2.0):
    rho = math.hypot(x, y)
    psi = math.atan2(-y, -x) if rho > 0 else 0.0
    a = (psi - theta + math.pi) % (2 * math.pi) - math.pi
    ratio = math.sin(a) * math.cos(a) / a if a != 0 else 1.0
    return k_rho * rho * math.cos(a), k_a * a + k_rho * ratio * (a + k_b * psi)


@pytest.mark.parametrize('pose', [(1.0, 2.0, 0.5), (3.0, 2.0, 0.0), (-2.0, -2.0, -1.047),
                                  (-1.0, 0.0, 0.0), (-1.0, 0.0, 0.2), (0.0, 0.0, 0.3),
                                  (0.5, -0.1, 3.0)])
def test_polar_law_is_the_hand_computation(pose):
    v, w = polar_law(np.array(pose))
    hv, hw = hand(*pose)
    assert float(v) == pytest.approx(hv, rel=1e-12, abs=1e-15)
    assert float(w) == pytest.approx(hw, rel=1e-12, abs=1e-15)


def test_one_worked_step():
    # pose (1, 2, 0.5): rho = sqrt(5), psi = atan2(-2, -1) = -2.0344, a = -2.5344
    v, w = polar_law(np.array([1.0, 2.0, 0.5]))
    assert float(v) == pytest.approx(-1.83643, abs=1e-5)
    assert float(w) == pytest.approx(-6.38252, abs=1e-5)


def test_goal_is_an_equilibrium_and_batches_work():
    v, w = polar_law(np.zeros((2, 3)))
    assert np.array_equal(v, [0.0, 0.0]) and np.array_equal(w, [0.0, 0.0])
    poses = np.array([[1.0, 2.0, 0.5], [0.5, -0.1, 3.0]])
    v, w = polar_law(poses)
    assert v.shape == w.shape == (2,)
    assert float(w[1]) == pytest.approx(hand(*poses[1])[1])


def test_rmpc_sim_applies_the_law_after_the_saturation():
    start = np.array([[1.0, 2.0, 0.5]])
    res = sim_cli.simulate(ControllerConfig(), start, duration=0.1, baseline='polar')
    v, w = saturate_curvature(*hand(*start[0]), 0.5, 0.5)
    assert res['v_applied'][0, 0] == pytest.approx(v) and res['omega_applied'][0, 0] == w
    assert np.allclose(res['poses'][1], integrate_unicycle(start, v, w, 0.1), atol=1e-14)
    assert res['qp_solves'] == 0 and res['records'] == []
