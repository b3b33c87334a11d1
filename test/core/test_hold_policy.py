"""The hold policy: its cache, its rollout, and the RMPC holding a goal by it."""

import dataclasses
import math
import warnings

import numpy as np
import pytest

from rmpc_controller.core import hold_policy as hp
from rmpc_controller.core.chained import from_chained, pose_error, to_chained, wrap_angle
from rmpc_controller.core.config import ConfigError, ControllerConfig
from rmpc_controller.core.kinematics import integrate_unicycle
from rmpc_controller.core.rmpc import RMPC
from rmpc_controller.tools import scenarios as scen

#: a coarse grid that solves in about a second (the shipped one takes 10-20 s)
COARSE = dict(grid=0.025, extent=0.3, angle_grid=0.025, angle_extent=0.4)
BOX = dict(v_max=0.5, omega_max=0.5, period=0.1)


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """Give the test an empty cache directory and an empty memory."""
    monkeypatch.setenv('RMPC_CACHE_DIR', str(tmp_path / 'cache'))
    monkeypatch.setattr(hp, '_MEMO', {})
    return tmp_path / 'cache'


def test_a_policy_is_solved_once_then_loaded_from_the_cache(cache, monkeypatch):
    lines = []
    assert hp.hold_policy(noise=0.05, position_weight=2.0, solve=False, **BOX, **COARSE) is None
    pol = hp.hold_policy(noise=0.05, position_weight=2.0, log=lines.append, **BOX, **COARSE)
    assert len(lines) == 2 and 'solving the hold policy' in lines[0] and str(cache) in lines[0]
    files = list(cache.glob('hold_policy-*.npz'))
    assert len(files) == 1
    # the same policy from memory, then (memory cleared) from the file, without a solve
    assert hp.hold_policy(noise=0.05, position_weight=2.0, **BOX, **COARSE) is pol
    monkeypatch.setattr(hp, '_MEMO', {})
    monkeypatch.setattr(hp, 'solve_pose',
                        lambda **kw: pytest.fail('solved again instead of loaded'))
    again = hp.hold_policy(noise=0.05, position_weight=2.0, solve=False, **BOX, **COARSE)
    for name in ('axis', 'angle_axis', 'v', 'omega'):
        np.testing.assert_array_equal(getattr(again, name), getattr(pol, name))
    assert (again.period, again.gain) == (pol.period, pol.gain)
    # another weight is another policy: not in the cache
    assert hp.hold_policy(noise=0.05, position_weight=1.0, solve=False, **BOX, **COARSE) is None


def test_a_damaged_or_foreign_cache_file_is_solved_anew(cache, monkeypatch):
    pol = hp.hold_policy(noise=0.05, position_weight=0.0, **BOX, **COARSE)
    (path,) = cache.glob('hold_policy-*.npz')
    good = path.read_bytes()
    for bad in (b'not a policy', good[:len(good) // 2]):    # garbage, a file cut short
        path.write_bytes(bad)
        monkeypatch.setattr(hp, '_MEMO', {})
        assert hp.hold_policy(noise=0.05, position_weight=0.0, solve=False, **BOX,
                              **COARSE) is None
    again = hp.hold_policy(noise=0.05, position_weight=0.0, **BOX, **COARSE)
    np.testing.assert_array_equal(again.v, pol.v)
    # a file of another key under this name (a hash collision) is not taken
    with np.load(path) as z:
        data = dict(z)
    data['key'] = np.array('another key')
    np.savez(path, **data)
    monkeypatch.setattr(hp, '_MEMO', {})
    assert hp.hold_policy(noise=0.05, position_weight=0.0, solve=False, **BOX, **COARSE) is None


def test_an_unwritable_cache_warns_and_still_gives_the_policy(tmp_path, monkeypatch):
    blocker = tmp_path / 'file'
    blocker.write_text('x')
    monkeypatch.setenv('RMPC_CACHE_DIR', str(blocker / 'cache'))   # below a file
    monkeypatch.setattr(hp, '_MEMO', {})
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter('always')
        pol = hp.hold_policy(noise=0.05, position_weight=0.0, **BOX, **COARSE)
    assert pol.v.shape == (25, 25, 33)
    assert any('could not be cached' in str(w.message) for w in caught)


def test_the_cache_directory(monkeypatch, tmp_path):
    monkeypatch.setenv('RMPC_CACHE_DIR', str(tmp_path))
    assert hp.cache_dir() == tmp_path
    monkeypatch.delenv('RMPC_CACHE_DIR')
    monkeypatch.setenv('XDG_CACHE_HOME', str(tmp_path / 'xdg'))
    assert hp.cache_dir() == tmp_path / 'xdg' / 'rmpc_controller'


def test_a_bad_setting_is_named(cache):
    with pytest.raises(ValueError, match=r'noise \(=0.03\) must be a whole number of grid'):
        hp.hold_policy(noise=0.03, position_weight=0.0, **BOX, **COARSE)
    with pytest.raises(ValueError, match=r'position_weight \(=-1.0\) must be a finite'):
        hp.hold_policy(noise=0.05, position_weight=-1.0, **BOX, **COARSE)


def test_the_rollout_is_the_policy_on_the_exact_unicycle(cache):
    pol = hp.hold_policy(noise=0.05, position_weight=2.0, **BOX, **COARSE)
    rng = np.random.default_rng(4)
    start = np.c_[rng.uniform(-0.2, 0.2, (6, 2)), rng.uniform(-0.3, 0.3, 6)]
    start[0] = [0.0, 0.0, 3.1]      # near the wrap: the heading is unwrapped
    theta, xy = pol.rollout(start, 12)
    assert theta.shape == (6, 13) and xy.shape == (6, 12, 2)
    for i in range(6):               # one robot at a time, by hand
        pose, th = start[i].copy(), start[i, 2]
        assert theta[i, 0] == th
        for j in range(12):
            x1, xi1, xi2 = to_chained(pose)
            v, w = pol.command(x1, xi1, xi2)
            pose = integrate_unicycle(pose, float(v), float(w), 0.1)
            th += 0.1 * float(w)
            assert xy[i, j] == pytest.approx(pose[:2], abs=1e-12)
            assert theta[i, j + 1] == pytest.approx(th, abs=1e-12)
            assert math.isclose(wrap_angle(theta[i, j + 1] - pose[2]), 0.0, abs_tol=1e-9)


def test_the_configuration_needs_whole_cells():
    base = ControllerConfig.from_dict(scen.controller_params('rob1'))
    assert base.hold_policy and base.hold_policy_noise == 0.04
    for change, message in ((dict(hold_policy_noise=0.045),
                             r'hold_policy_noise \(=0.045\) must be a whole number of 0.01'),
                            (dict(omega_max=0.55, period=0.1 + 1e-3),
                             r'omega_max \* period \(=0.05555\) must be a whole number'),
                            (dict(hold_policy_noise=0.2),
                             r'hold_policy_noise \(=0.2\) must be a finite number in '
                             r'\[0.01, 0.1\]'),
                            (dict(hold_policy_radius=0.5), r'hold_policy_radius \(=0.5\)')):
        with pytest.raises(ConfigError, match=message):
            ControllerConfig.from_dict({**base.to_dict(), **change})
    # without the policy its grid does not matter
    ControllerConfig.from_dict({**base.to_dict(), 'hold_policy': False,
                                'hold_policy_noise': 0.045})


def _run(cfg, starts, noise, ticks, quiet_after=None, seed=1):
    """rmpc_sim's plant and noise (|d| <= noise on x1, xi1, xi2) for ``ticks`` periods.

    After ``quiet_after`` ticks the noise stops. Returns the poses (ticks + 1, K, 3), the
    commands (ticks, K, 2) and which robots the policy held at each tick (ticks, K).
    """
    ctrl = RMPC(cfg, batch=len(starts))
    rng = np.random.default_rng(seed)
    pose = np.array(starts, float)
    poses, cmds, held = [pose.copy()], [], []
    for k in range(ticks):
        rec = ctrl.step(pose_error(pose, np.zeros(3)))
        held.append(ctrl.by_policy.copy())
        cmds.append(np.c_[rec.v, rec.omega])
        pose = np.atleast_2d(integrate_unicycle(pose, rec.v, rec.omega, cfg.period))
        if quiet_after is None or k < quiet_after:
            pose = from_chained(to_chained(pose) + rng.uniform(-noise, noise, pose.shape))
            pose[:, 2] = wrap_angle(pose[:, 2])
        poses.append(pose.copy())
    return np.array(poses), np.array(cmds), np.array(held)


@pytest.mark.slow
def test_without_a_disturbance_the_policy_never_holds_and_nothing_changes():
    cfg = ControllerConfig.from_dict(scen.controller_params('rob1'))
    off = dataclasses.replace(cfg, hold_policy=False)
    starts = [[1.0, 0.5, 0.3], [-0.3, 0.2, 2.0], [0.05, -0.02, 0.0], [2.5, -1.0, -2.5]]
    poses, cmds, held = _run(cfg, starts, 0.0, 150)
    poses_off, cmds_off, _ = _run(off, starts, 0.0, 150)
    assert not held.any()
    np.testing.assert_array_equal(cmds, cmds_off)
    dist = np.hypot(poses[-1, :, 0], poses[-1, :, 1])
    assert np.all(dist < 0.05) and np.all(np.abs(poses[-1, :, 2]) < 0.05)


@pytest.mark.slow
def test_under_a_disturbance_the_policy_holds_better_and_lets_go_when_it_ends():
    cfg = ControllerConfig.from_dict(scen.controller_params('rob1'))
    off = dataclasses.replace(cfg, hold_policy=False)
    starts = np.zeros((40, 3))
    # 30 s at |d| <= 0.05 (fig6's hold at that noise: 0.53 within 0.1 m without the policy)
    poses, cmds, held = _run(cfg, starts, 0.05, 450, quiet_after=300)
    poses_off, _, _ = _run(off, starts, 0.05, 300)
    within = np.hypot(poses[1:301, :, 0], poses[1:301, :, 1]) <= 0.1
    within_off = np.hypot(poses_off[1:, :, 0], poses_off[1:, :, 1]) <= 0.1
    assert held[50:300].mean() > 0.8          # engaged within a few ticks of the noise
    assert within[100:].mean() > within_off[100:].mean() + 0.03
    # the noise has stopped: the miss falls below half of hold_policy_engage, the policy
    # lets go, and the robots come to rest at the goal within its tolerance
    assert not held[-50:].any()
    last = poses[-1]
    assert np.all(np.hypot(last[:, 0], last[:, 1]) < 0.05)
    assert np.all(np.abs(last[:, 2]) < 0.05)
    assert np.all(np.abs(cmds[-10:]).max(axis=(0, 2)) < 0.05)


def test_the_robot_files_hold_by_the_policy_rmpc_compile_solves():
    # rmpc_compile solves the default configuration's policy: the robot files' must be it
    default = ControllerConfig()
    for robot in ('rob1', 'rob2'):
        cfg = ControllerConfig.from_dict(scen.controller_params(robot))
        assert cfg.hold_policy, robot
        assert (cfg.v_max, cfg.omega_max, cfg.period, cfg.hold_policy_noise,
                cfg.hold_policy_position_weight) == \
            (default.v_max, default.omega_max, default.period, default.hold_policy_noise,
             default.hold_policy_position_weight), robot


@pytest.mark.slow
def test_a_single_push_at_the_goal_does_not_engage_the_policy():
    # one large miss counts as twice hold_policy_engage at most: pushed sideways once, the
    # robot comes back by the hold terms and the aligning region, as without the policy
    cfg = ControllerConfig.from_dict(scen.controller_params('rob1'))
    for push in (0.15, 0.6):
        out = []
        for c in (cfg, dataclasses.replace(cfg, hold_policy=False)):
            ctrl = RMPC(c, batch=1)
            pose = np.array([[0.3, 0.1, 0.2]])
            held = []
            for k in range(300):
                rec = ctrl.step(pose_error(pose, np.zeros(3)))
                held.append(bool(ctrl.by_policy[0]))
                pose = np.atleast_2d(integrate_unicycle(pose, rec.v, rec.omega, c.period))
                if k == 150:
                    pose[0, 1] += push
            assert not any(held), push
            assert np.hypot(*pose[0, :2]) < 0.05 and abs(pose[0, 2]) < 0.05, push
            out.append(pose.copy())
        np.testing.assert_array_equal(out[0], out[1])
