"""The shortest paths of core/reeds_shepp.py and the reference that tracks them.

The lengths are checked against OMPL's ReedsSheppStateSpace (an independent implementation),
the paths against their goals (walked with :func:`sample`), closed forms (straight lines,
a quarter circle), and the closed loop against the minimum time.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rmpc_controller.core import reeds_shepp as rs
from rmpc_controller.core.chained import wrap_angle
from rmpc_controller.core.config import ControllerConfig
from rmpc_controller.core.reference import ShortestPath


def _goals(n, seed=0):
    rng = np.random.default_rng(seed)
    g = np.column_stack([rng.uniform(-4, 4, n), rng.uniform(-4, 4, n),
                         rng.uniform(-math.pi, math.pi, n)])
    g[: n // 5, :2] *= 0.03          # near the start, where the short words with cusps are
    return g


def test_the_shortest_lengths_are_ompls():
    ob = pytest.importorskip('ompl.base', reason='ompl is pinned in requirements-bench.txt')
    space = ob.ReedsSheppStateSpace(1.0)
    a, b = space.allocState(), space.allocState()
    g = _goals(3000)
    ref = []
    for x, y, phi in g:
        a.setX(0.0)
        a.setY(0.0)
        a.setYaw(0.0)
        b.setX(x)
        b.setY(y)
        b.setYaw(phi)
        ref.append(space.distance(a, b))
    length = rs.candidates(g[:, 0], g[:, 1], g[:, 2])[2].min(axis=0)
    np.testing.assert_allclose(length, ref, rtol=0, atol=1e-9)
    planned, end = rs.plan(g[:, 0], g[:, 1], g[:, 2], np.full(len(g), -1, np.int64), 0.0,
                           np.array([1e9]))
    np.testing.assert_allclose(planned, ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(end[:, 0, :2], g[:, :2], atol=1e-9)


def test_every_candidate_that_exists_ends_at_its_goal():
    g = _goals(2000, seed=1)
    letters, parts, length = rs.candidates(g[:, 0], g[:, 1], g[:, 2])
    assert letters.shape == (rs.N_CANDIDATES, 5) and parts.shape == (rs.N_CANDIDATES, 5, 2000)
    found = 0
    for k in range(rs.N_CANDIDATES):
        ok = np.isfinite(length[k])
        found += ok.sum()
        end = rs.sample(np.broadcast_to(letters[k], (ok.sum(), 5)), parts[k][:, ok].T,
                        np.array([1e9]))[:, 0]
        if k == 0:
            assert rs.sample(letters[:1], parts[k][:, :1].T, [0.0])[0, 0].tolist() == [0] * 3
        np.testing.assert_allclose(end[:, :2], g[ok, :2], atol=1e-9)
        np.testing.assert_allclose(wrap_angle(end[:, 2] - g[ok, 2]), 0.0, atol=1e-9)
        np.testing.assert_allclose(np.abs(parts[k][:, ok]).sum(axis=0), length[k, ok])
    assert found > 2000                     # several words reach most goals


@pytest.mark.parametrize('goal, length', [((2.0, 0.0, 0.0), 2.0), ((-1.5, 0.0, 0.0), 1.5),
                                          ((1.0, 1.0, math.pi / 2), math.pi / 2),
                                          ((-1.0, 1.0, -math.pi / 2), math.pi / 2)])
def test_closed_forms(goal, length):
    got, mid = rs.plan(*([v] for v in goal), np.full(1, -1, np.int64), 0.0,
                       np.array([length / 2]))
    assert got[0] == pytest.approx(length, abs=1e-12)
    # halfway along, the pose is on the straight line or the quarter circle
    mid = mid[0, 0]
    if goal[2] == 0.0:
        np.testing.assert_allclose(mid, [goal[0] / 2, 0.0, 0.0], atol=1e-12)
    else:
        assert math.hypot(mid[0], mid[1] - 1.0) == pytest.approx(1.0, abs=1e-12)


def test_one_robot_and_a_batch_give_the_same_paths():
    g = _goals(50, seed=2)
    _, parts, length = rs.candidates(g[:, 0], g[:, 1], g[:, 2])
    for i in (0, 7, 33):
        _, p1, l1 = rs.candidates(g[i:i + 1, 0], g[i:i + 1, 1], g[i:i + 1, 2])
        np.testing.assert_array_equal(l1[:, 0], length[:, i])
        np.testing.assert_array_equal(p1[..., 0], parts[..., i])


def _config(**kw):
    base = dict(reference='shortest_path', align_radius=0.1, align_exit_radius=0.2,
                align_lateral=0.045, align_exit_lateral=0.05)
    base.update(kw)
    return ControllerConfig.from_dict(base)


def test_the_reference_is_the_path_at_full_speed_in_the_goal_frame():
    cfg = _config()
    ref = ShortestPath(cfg, 1)
    # 2 m behind the goal, facing it: a straight line at v_max
    out = ref.update(np.array([[-2.0, 0.0, 0.0]]))
    n = max(cfg.n1, cfg.n2)
    steps = cfg.v_max * cfg.period * np.arange(1, n + 1)
    np.testing.assert_allclose(out.xy[0, :, 0], -2.0 + steps, atol=1e-12)
    np.testing.assert_allclose(out.xy[0, :, 1], 0.0, atol=1e-12)
    np.testing.assert_allclose(out.rate, 0.0, atol=1e-12)
    assert out.length[0] == pytest.approx(2.0) and not out.aligning[0]
    # the pose (0.3, 1.3, 0) lies on the unit circle about (0.3, 0.3): at full speed on it
    # heading -pi/2 (turning right, radius v_max / omega_max = 1), the goal a quarter away
    out = ref.update(np.array([[-1.0, 1.0, -math.pi / 2]]))
    assert out.length[0] == pytest.approx(math.pi / 2)
    np.testing.assert_allclose(out.rate[0], cfg.omega_max, atol=1e-12)
    radius = np.hypot(out.xy[0, :, 0], out.xy[0, :, 1] - 0.0)
    centre = np.hypot(out.xy[0, :, 0] - 0.0, out.xy[0, :, 1] - 1.0)
    np.testing.assert_allclose(centre, 1.0, atol=1e-12)
    assert np.all(radius >= 0.0)


def test_near_the_goal_the_reference_turns_on_the_spot_holding_the_position():
    cfg = _config()
    ref = ShortestPath(cfg, 2)
    out = ref.update(np.array([[0.03, 0.01, 0.5], [0.5, 0.02, 0.0]]))
    assert out.aligning.tolist() == [True, False]
    turn = cfg.omega_max * cfg.period            # 0.05 rad a step, while more than 2 are left
    want = [0.5 - turn * j for j in range(9)] + [0.1 / 2 ** j for j in range(1, 7)]
    np.testing.assert_allclose(out.theta[0], want + [0.0])
    np.testing.assert_allclose(out.rate[0], np.diff(want + [0.0]) / cfg.period)
    moving = np.arange(1, len(want) + 1) >= 9     # held while more than one step is left
    np.testing.assert_allclose(out.xy[0, ~moving], [[0.03, 0.01]] * (~moving).sum())
    np.testing.assert_allclose(out.xy[0, moving], 0.0)
    # it stays aligning until it is farther than align_exit_radius
    assert ref.update(np.array([[0.15, 0.0, 0.0], [0.5, 0.02, 0.0]])).aligning[0]
    assert not ref.update(np.array([[0.25, 0.0, 0.0], [0.5, 0.02, 0.0]])).aligning[0]
    # off the goal's axis by more than align_lateral it does not start aligning
    assert not ShortestPath(cfg, 1).update(np.array([[0.0, 0.06, 0.0]])).aligning[0]


def test_a_robot_resting_off_the_axis_plans_the_path_again():
    from rmpc_controller.core.reference import STUCK_TICKS
    cfg = _config()
    ref = ShortestPath(cfg, 1)
    assert ref.update(np.array([[0.05, 0.04, 0.2]])).aligning[0]
    # pushed to 6 cm off the axis while it turned and moved: it may still settle ...
    for _ in range(STUCK_TICKS - 1):
        assert ref.update(np.array([[0.005, 0.06, 0.0]])).aligning[0]
    # ... but resting there it plans the path to the goal again
    out = ref.update(np.array([[0.005, 0.06, 0.0]]))
    assert not out.aligning[0] and out.length[0] > 0.06 and out.word[0] >= 0
    assert not out.returning[0]        # the path, not the line of sight
    # a robot that only passes there (noise) stays aligning
    ref = ShortestPath(cfg, 1)
    ref.update(np.array([[0.05, 0.04, 0.2]]))
    for k in range(3 * STUCK_TICKS):
        assert ref.update(np.array([[0.005, 0.06 if k % 2 else 0.03, 0.0]])).aligning[0]


def test_a_robot_pushed_off_the_goal_it_holds_comes_back_by_the_line_of_sight():
    cfg = _config(align_exit_radius=0.5, align_max_lateral=0.2)
    ref = ShortestPath(cfg, 1)

    def at(x, y, th):
        return ref.update(np.array([[x, y, th]]))
    out = at(0.03, 0.01, 0.5)
    assert out.aligning[0] and not out.holding[0]      # still turning to the goal heading
    out = at(0.0, 0.01, 0.02)
    assert out.aligning[0] and out.holding[0] and not out.returning[0]
    out = at(0.0, 0.15, 0.0)                            # off the axis, within the limit
    assert out.aligning[0] and out.holding[0]
    out = at(0.0, 0.25, 0.0)                            # beyond align_max_lateral: at once
    assert not out.aligning[0] and out.returning[0] and not out.holding[0]
    assert at(0.1, 0.15, 0.5).returning[0]              # on its way back
    out = at(0.02, 0.01, 0.0)
    assert out.aligning[0] and out.holding[0] and not out.returning[0]
    # pushed beyond align_exit_radius it plans the path, and only holds after turning again
    out = at(0.6, 0.0, 0.0)
    assert not out.aligning[0] and not out.returning[0] and out.word[0] >= 0
    out = at(0.3, 0.1, 0.0)
    assert not out.returning[0] and out.word[0] >= 0
    out = at(0.05, 0.01, 0.3)
    assert out.aligning[0] and not out.holding[0]
    # the first turn on the spot holds the position, a holding robot's does not
    assert np.allclose(out.xy[0, 0], [0.05, 0.01])
    at(0.0, 0.0, 0.0)
    assert np.allclose(at(0.05, 0.01, 0.3).xy[0], 0.0)


def test_holding_the_goal_under_noise_is_better_with_the_hold_terms():
    """The shipped hold_q_lateral / hold_q_xi1 against the same files without them.

    Without the hold policy, which holds a disturbed robot instead (test_hold_policy.py).
    """
    from rmpc_controller.tools import scenarios, sim_cli
    cfg = ControllerConfig.from_dict({**scenarios.controller_params('rob1'),
                                      'hold_policy': False})
    assert cfg.hold_q_lateral > 0 and cfg.hold_q_xi1 > 0
    off = ControllerConfig.from_dict({**cfg.to_dict(), 'hold_q_lateral': 0.0,
                                      'hold_q_xi1': 0.0})
    starts = np.zeros((20, 3))
    got = [sim_cli.simulate(c, starts, duration=30.0, disturbance='uniform', noise=0.03,
                            seed=4, keep_history=False)['hold'] for c in (cfg, off)]
    assert got[0]['hold_fraction'] > got[1]['hold_fraction'] + 0.04, got
    assert got[0]['hold_pose_fraction'] > got[1]['hold_pose_fraction'] + 0.04, got


def test_the_word_changes_only_for_a_path_shorter_by_the_hysteresis():
    cfg = _config(path_hysteresis=0.05, align_radius=1e-6, align_exit_radius=1e-6)
    rng = np.random.default_rng(3)
    n = 400
    before = np.column_stack([rng.uniform(-1, 1, (n, 2)), rng.uniform(-math.pi, math.pi, n)])
    after = before + rng.uniform(-0.05, 0.05, (n, 3))
    ref = ShortestPath(cfg, n)
    first = ref.update(before).word
    second = ref.update(after).word
    c, s = np.cos(after[:, 2]), np.sin(after[:, 2])
    gx, gy = -c * after[:, 0] - s * after[:, 1], s * after[:, 0] - c * after[:, 1]
    _, _, length = rs.candidates(gx, gy, -after[:, 2])       # radius 1 m in rob1's box
    idx = np.arange(n)
    best = np.argmin(length, axis=0)
    keep = length[first, idx] <= length[best, idx] + 0.05
    np.testing.assert_array_equal(second, np.where(keep, first, best))
    assert np.sum(keep & (first != best)) >= 5          # kept a word that is not the best
    free = ShortestPath(_config(path_hysteresis=0.0, align_radius=1e-6,
                                align_exit_radius=1e-6), n)
    free.update(before)
    np.testing.assert_array_equal(length[free.update(after).word, idx], length[best, idx])


def test_the_shipped_controller_reaches_starts_near_the_goal_close_to_the_minimum_time():
    pytest.importorskip('ompl', reason='ompl is pinned in requirements-bench.txt')
    from rmpc_controller.tools import scenarios, sim_cli
    from rmpc_controller.tools.time_optimal import TimeOptimal
    cfg = ControllerConfig.from_dict(scenarios.controller_params('rob1'))
    assert cfg.reference == 'shortest_path'
    rng = np.random.default_rng(11)
    starts = np.column_stack([rng.uniform(-1, 1, (24, 2)), rng.uniform(-math.pi, math.pi, 24)])
    starts[0] = (0.21, -0.23, 1.05)      # the worst start of the line-of-sight reference
    res = sim_cli.simulate(cfg, starts, duration=12.0)
    best = TimeOptimal(cfg.v_max, cfg.omega_max)
    ratio = [t / best.set_time(p) for t, p in zip(res['settle'], starts)]
    assert all(t is not None for t in res['settle'])
    assert max(ratio) < 1.6 and np.median(ratio) < 1.15, ratio
    assert res['stats']['plan_violations'].sum() == res['stats']['not_converged'].sum() == 0
