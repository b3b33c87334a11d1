"""The minimum time to the goal's tolerance set (tools/time_optimal.py), against closed forms.

The bounds: a pure rotation takes (|theta0| - 0.05) / omega_max, a straight line (d - 0.05) /
v_max; no start is reached faster than max(rho - 0.05, |theta| - 0.05) / 0.5, and the polar
law (Aicardi et al.) is never faster than the minimum.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rmpc_controller.core.baseline import polar_law
from rmpc_controller.core.kinematics import integrate_unicycle, saturate_curvature
from rmpc_controller.tools.time_optimal import TimeOptimal

pytest.importorskip('ompl', reason='ompl is pinned in requirements-bench.txt, which '
                    'scripts/setup.sh installs')


@pytest.fixture(scope='module')
def box():
    return TimeOptimal(0.5, 0.5)


@pytest.mark.parametrize('theta', [0.3, 1.0, -2.0, 3.1])
def test_a_pure_rotation_takes_the_heading_at_omega_max(box, theta):
    assert box.set_time((0.0, 0.0, theta)) == pytest.approx((abs(theta) - 0.05) / 0.5, abs=1e-6)


@pytest.mark.parametrize('d, heading', [(2.0, 0.0), (0.7, math.pi), (3.0, 0.0)])
def test_a_straight_line_takes_the_distance_at_v_max(box, d, heading):
    # along the goal's heading, forwards (heading 0 at x = -d) or backwards (pi)
    start = (-d, 0.0, 0.0) if heading == 0.0 else (d, 0.0, 0.0)
    assert box.set_time(start) == pytest.approx((d - 0.05) / 0.5, abs=1e-6)


def test_inside_the_set_is_zero_and_the_goal_may_be_anywhere(box):
    assert box.set_time((0.03, -0.02, 0.04)) == 0.0
    goal = (1.0, -2.0, 0.7)
    start = (0.3, 0.4, -1.2)
    # the same problem moved rigidly: the same time
    e = np.array(start) - np.array(goal)
    c, s = math.cos(-goal[2]), math.sin(-goal[2])
    local = (c * e[0] - s * e[1], s * e[0] + c * e[1], start[2] - goal[2])
    assert box.set_time(start, goal) == pytest.approx(box.set_time(local), abs=1e-6)


def test_the_minimum_respects_the_lower_bounds_and_beats_the_polar_law(box):
    rng = np.random.default_rng(11)
    for start in np.c_[rng.uniform(-3, 3, (12, 2)), rng.uniform(-math.pi, math.pi, 12)]:
        t_star = box.set_time(start)
        rho = math.hypot(start[0], start[1])
        assert t_star >= max(rho - 0.05, abs(start[2]) - 0.05) / 0.5 - 1e-9
        assert t_star <= box.pose_time(start, (0.0, 0.0, 0.0)) + 1e-9   # the set is wider
        assert _polar_time(start) >= t_star


def _polar_time(start, dt=0.01, limit=120.0) -> float:
    """Settle time of the polar law on the exact unicycle (a fine step; inf if never)."""
    pose = np.array(start, float)
    t, inside_since = 0.0, None
    while t < limit:
        if math.hypot(pose[0], pose[1]) <= 0.05 and abs(pose[2]) <= 0.05:
            inside_since = t if inside_since is None else inside_since
            if t - inside_since > 2.0:
                return inside_since
        else:
            inside_since = None
        v, w = polar_law(pose[None])
        v, w = saturate_curvature(float(v[0]), float(w[0]), 0.5, 0.5)
        pose = np.asarray(integrate_unicycle(pose, v, w, dt), float)
        t += dt
    return math.inf


def test_bad_limits_are_refused():
    with pytest.raises(ValueError, match='v_max'):
        TimeOptimal(0.0, 0.5)
