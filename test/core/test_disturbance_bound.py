"""The dynamic-programming bound of rmpc_disturbance_bound against references."""

import json

import numpy as np
import pytest

from rmpc_controller.tools.disturbance_bound import best_end_probability, main


def test_a_robot_that_cannot_move_matches_the_monte_carlo_random_walk():
    # v = omega = 0: no policy matters, V_K(goal) is P(|sum of K uniform steps| <= r)
    out = best_end_probability(v_max=0.0, omega_max=0.0, ticks=6, grid=0.005,
                               n_step=1, n_turn=1)
    rng = np.random.default_rng(0)
    walk = rng.uniform(-0.05, 0.05, (400_000, 6, 2)).sum(axis=1)
    mc = np.mean(np.hypot(walk[:, 0], walk[:, 1]) <= 0.1)
    assert out['p_at_goal'] == pytest.approx(mc, abs=0.01)
    assert out['p_best'] == pytest.approx(out['p_at_goal'], abs=1e-9)


@pytest.mark.slow
def test_small_noise_is_rejected_and_turning_helps():
    small = best_end_probability(d_max=0.01, ticks=20, grid=0.01)
    assert small['p_best'] > 0.99
    slow = best_end_probability(omega_max=0.1, ticks=30, grid=0.01)
    fast = best_end_probability(omega_max=0.5, ticks=30, grid=0.01)
    still = best_end_probability(v_max=0.0, omega_max=0.0, ticks=30, grid=0.01,
                                 n_step=1, n_turn=1)
    assert still['p_best'] < slow['p_best'] < fast['p_best'] < 0.9


def test_cli(capsys):
    assert main(['--ticks', '5', '--grid', '0.025', '--json']) == 0
    out = json.loads(capsys.readouterr().out)
    assert 0.0 < out['p_best'] <= 1.0 and out['ticks'] == 5 and out['grid_m'] == 0.025
    assert main(['--grid', '-1']) == 2
    assert 'grid (=-1.0) must be a finite number > 0' in capsys.readouterr().err
    assert main(['--grid', '0.02']) == 2      # 0.05 / 0.02 cells: the noise would be rounded
    assert 'd_max (=0.05) must be a whole number of grid cells' in capsys.readouterr().err


# ---------------------------------------------------------------- long-run (average reward)

SMALL = dict(grid=0.01, extent=0.5)   # 101 x 101 nodes: well under a second per solve


def _clamped_noise_matrix(n: int, d_max: float, grid: float) -> np.ndarray:
    """1-D transition matrix of the trapezoid-rule uniform noise, clamped at the edges."""
    half = int(round(d_max / grid))
    k = np.ones(2 * half + 1)
    k[[0, -1]] = 0.5
    k /= k.sum()
    p = np.zeros((n, n))
    for i in range(n):
        for j, w in zip(range(i - half, i + half + 1), k):
            p[i, min(max(j, 0), n - 1)] += w
    return p


def _stationary(step, n_states: int, iterations: int = 5000) -> np.ndarray:
    """Stationary distribution of a chain given as a map pi -> pi P (power iteration)."""
    pi = np.full(n_states, 1.0 / n_states)
    for _ in range(iterations):
        nxt = step(pi)
        if np.abs(nxt - pi).sum() < 1e-10:
            break
        pi = nxt
    return nxt


def test_transition_is_rmpc_sims_plant_and_noise():
    from rmpc_controller.core.chained import from_chained, pose_error, to_chained
    from rmpc_controller.core.hold_policy import move as _move
    from rmpc_controller.core.kinematics import integrate_unicycle

    rng = np.random.default_rng(1)
    pose = rng.uniform([-1, -1, -np.pi], [1, 1, np.pi], (200, 3))
    v, w = rng.uniform(-0.5, 0.5, 200), rng.uniform(-0.5, 0.5, 200)
    chi = to_chained(pose_error(pose, np.zeros(3)))
    after = to_chained(pose_error(integrate_unicycle(pose, v, w, 0.1), np.zeros(3)))
    for i in range(200):
        n2, n1 = _move(chi[i, 2], chi[i, 1], v[i] * 0.1, w[i] * 0.1)
        assert (n2, n1) == pytest.approx((after[i, 2], after[i, 1]), abs=1e-12)
    # rmpc_sim's noise on (x1, xi1, xi2): xi1, xi2 move by exactly d1, d2, whatever x1 gets
    d = rng.uniform(-0.05, 0.05, (200, 3))
    noisy = to_chained(pose_error(from_chained(after + d), np.zeros(3)))
    assert noisy[:, 1:] == pytest.approx(after[:, 1:] + d[:, 1:], abs=1e-12)


@pytest.mark.slow
def test_long_run_gain_is_bracketed_grows_as_noise_shrinks_and_is_below_the_end_bound():
    from rmpc_controller.tools.disturbance_bound import long_run_fraction

    gains = []
    for d in (0.05, 0.03, 0.02):
        out = long_run_fraction(d_max=d, **SMALL)
        lo, g, hi = (out['long_run_fraction_lower'], out['long_run_fraction'],
                     out['long_run_fraction_upper'])
        assert out['long_run_converged'] and lo <= g <= hi and hi - lo < 1e-4
        gains.append(g)
    assert 0.5 < gains[0] < gains[1] < gains[2] < 1.0, gains
    # a fraction of all ticks can be no better than the best chance at one tick
    assert gains[0] < best_end_probability(d_max=0.05, ticks=40, **SMALL)['p_best'] - 0.1


def test_a_robot_that_cannot_move_gets_the_random_walks_stationary_fraction():
    from rmpc_controller.tools.disturbance_bound import long_run_fraction

    grid, d = SMALL['grid'], 0.05
    axis = grid * np.arange(-50, 51)
    p1 = _clamped_noise_matrix(len(axis), d, grid)
    # the zero policy: the chain is the product of two independent 1-D clamped walks
    w, vecs = np.linalg.eig(p1.T)
    pi1 = np.real(vecs[:, np.argmin(np.abs(w - 1.0))])
    pi1 /= pi1.sum()
    e2, e1 = np.meshgrid(axis, axis, indexing='ij')
    inside = np.hypot(e2, e1) <= 0.1 + 1e-12
    zero = float((np.outer(pi1, pi1) * inside).sum())
    still = long_run_fraction(d_max=d, v_max=0.0, omega_max=0.0, n_step=1, n_turn=1,
                              **SMALL)
    assert still['long_run_fraction_lower'] - 1e-6 <= zero <= \
        still['long_run_fraction_upper'] + 1e-6
    best = long_run_fraction(d_max=d, **SMALL)
    assert best['long_run_fraction_lower'] > 10 * zero   # control helps, a lot


@pytest.mark.slow
def test_the_optimal_policy_achieves_the_gain_on_the_chain_and_in_simulation():
    import scipy.sparse as sp

    from rmpc_controller.core.chained import pose_error, to_chained
    from rmpc_controller.core.kinematics import integrate_unicycle
    from rmpc_controller.tools.disturbance_bound import long_run_policy

    grid, d = SMALL['grid'], 0.05
    pol = long_run_policy(d_max=d, **SMALL)
    axis = pol.axis
    n = len(axis)
    assert np.all(np.abs(pol.v) <= 0.5) and np.all(np.abs(pol.omega) <= 0.5)
    # the grid chain of the node policy, built independently: the plant from each node with
    # its command (heading 0: xi2 = x, xi1 = -y), bilinear weights, then the clamped noise
    e2, e1 = np.meshgrid(axis, axis, indexing='ij')
    pose = np.stack([e2.ravel(), -e1.ravel(), np.zeros(n * n)], axis=-1)
    nxt = to_chained(pose_error(integrate_unicycle(pose, pol.v.ravel(), pol.omega.ravel(),
                                                   0.1), np.zeros(3)))
    x2 = np.clip((nxt[:, 2] - axis[0]) / grid, 0, n - 1)
    x1 = np.clip((nxt[:, 1] - axis[0]) / grid, 0, n - 1)
    i2 = np.minimum(np.floor(x2).astype(int), n - 2)
    i1 = np.minimum(np.floor(x1).astype(int), n - 2)
    f2, f1 = x2 - i2, x1 - i1
    rows = np.repeat(np.arange(n * n), 4)
    cols = np.stack([i2 * n + i1, i2 * n + i1 + 1, (i2 + 1) * n + i1,
                     (i2 + 1) * n + i1 + 1], axis=-1).ravel()
    vals = np.stack([(1 - f2) * (1 - f1), (1 - f2) * f1, f2 * (1 - f1), f2 * f1],
                    axis=-1).ravel()
    move = sp.csr_matrix((vals, (rows, cols)), shape=(n * n, n * n))
    p1 = _clamped_noise_matrix(n, d, grid)

    def step(pi):
        return (p1.T @ (move.T @ pi).reshape(n, n) @ p1).ravel()
    pi = _stationary(step, n * n)
    inside = (np.hypot(e2, e1) <= 0.1 + 1e-12).ravel()
    assert float(pi[inside].sum()) == pytest.approx(pol.gain, abs=2e-3)
    # replayed in rmpc_sim's own plant and noise (continuous state, nearest node's command)
    within = _replay(lambda chi: pol.command(chi[:, 1], chi[:, 2]), d,
                     lambda chi: np.hypot(chi[:, 1], chi[:, 2]) <= 0.1)
    assert within == pytest.approx(pol.gain, abs=0.03)


def _replay(command, d, inside, k=500, ticks=250, skip=50):
    """Fraction of ticks after ``skip`` with ``inside(chi)``, k robots from the goal.

    rmpc_sim's plant and noise: the exact unicycle for one period of ``command(chi)``, then
    |d| <= ``d`` on (x1, xi1, xi2), the heading wrapped.
    """
    from rmpc_controller.core.chained import from_chained, pose_error, to_chained, wrap_angle
    from rmpc_controller.core.kinematics import integrate_unicycle
    rng = np.random.default_rng(7)
    pose = np.zeros((k, 3))
    within = []
    for t in range(ticks):
        v, w = command(to_chained(pose_error(pose, np.zeros(3))))
        pose = integrate_unicycle(pose, v, w, 0.1)
        pose = from_chained(to_chained(pose_error(pose, np.zeros(3))) +
                            rng.uniform(-d, d, (k, 3)))
        pose[:, 2] = wrap_angle(pose[:, 2])
        if t >= skip:
            within.append(inside(to_chained(pose_error(pose, np.zeros(3)))))
    return float(np.mean(within))


def test_cli_long_run(capsys):
    args = ['--long-run', '--grid', '0.025', '--extent', '0.4', '--ticks', '5', '--json']
    assert main(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert 0.0 < out['long_run_fraction_lower'] <= out['long_run_fraction'] <= \
        out['long_run_fraction_upper'] <= 1.0
    assert out['long_run_converged'] and out['p_best'] > out['long_run_fraction']
    assert 'long-run fraction' in out['long_run_meaning']
    assert 'after the last' in out['final_instant_meaning']
    assert main(['--long-run', '--tol', '0', '--grid', '0.025']) == 2
    assert 'tol (=0.0) must be a finite number > 0' in capsys.readouterr().err


# ------------------------------------------------------ long run, the pose (x1 too, 3-D)

#: 25 x 25 x 33 nodes, 55 controls: a fraction of a second per solve
POSE_SMALL = dict(grid=0.025, extent=0.3, angle_grid=0.025, angle_extent=0.4)


def _pose_solve(**kw):
    from rmpc_controller.core.hold_policy import solve_pose

    args = dict(radius=0.1, heading_radius=0.1, d_max=0.05, d_heading=None, v_max=0.5,
                omega_max=0.5, period=0.1, n_step=11, tol=1e-4, max_iter=2000, **POSE_SMALL)
    args.update(kw)
    return solve_pose(**args)


def test_pose_gain_is_bracketed_below_the_position_gain_and_grows_as_noise_shrinks():
    from rmpc_controller.tools.disturbance_bound import long_run_fraction

    gains = []
    for d in (0.075, 0.05, 0.025):
        out = _pose_solve(d_max=d)[0]
        lo, g, hi = (out['long_run_pose_fraction_lower'], out['long_run_pose_fraction'],
                     out['long_run_pose_fraction_upper'])
        assert out['long_run_pose_converged'] and lo <= g <= hi and hi - lo < 1e-4
        assert out['d_heading'] == d
        # the same (xi2, xi1) grid and controls (turns k 0.025): a pose policy is one of
        # the position problem's (history-dependent) policies, with a smaller reward
        pos = long_run_fraction(d_max=d, grid=0.025, extent=0.3, n_turn=5)
        assert hi <= pos['long_run_fraction_lower']
        gains.append(g)
    assert 0.0 < gains[0] < gains[1] < gains[2] < 1.0, gains


def test_pose_symmetric_and_full_solves_agree():
    out_s, pol_s = _pose_solve(symmetric=True)
    out_f, pol_f = _pose_solve(symmetric=False)
    for key in ('long_run_pose_fraction', 'long_run_pose_fraction_lower',
                'long_run_pose_fraction_upper'):
        assert out_s[key] == pytest.approx(out_f[key], abs=1e-9)
    assert out_s['long_run_pose_iterations'] == out_f['long_run_pose_iterations']
    np.testing.assert_allclose(pol_s.relative_value, pol_f.relative_value, atol=1e-9)
    assert np.array_equal(pol_s.v, pol_f.v) and np.array_equal(pol_s.omega, pol_f.omega)


def test_a_pose_that_cannot_move_gets_the_random_walks_stationary_fraction():
    from rmpc_controller.tools.disturbance_bound import long_run_pose_fraction

    grid, d, d0 = 0.025, 0.05, 0.025       # and a heading noise of its own
    axis = grid * np.arange(-8, 9)          # extent 0.2, on both the position and x1 axes

    def stationary(p):
        w, vecs = np.linalg.eig(p.T)
        pi = np.real(vecs[:, np.argmin(np.abs(w - 1.0))])
        return pi / pi.sum()

    # the zero policy: three independent 1-D clamped walks
    pi_xi = stationary(_clamped_noise_matrix(len(axis), d, grid))
    pi_x1 = stationary(_clamped_noise_matrix(len(axis), d0, grid))
    e2, e1 = np.meshgrid(axis, axis, indexing='ij')
    inside = ((np.hypot(e2, e1) <= 0.1 + 1e-12)[:, :, None] &
              (np.abs(axis) <= 0.1 + 1e-12)[None, None, :])
    zero = float(np.einsum('i,j,k,ijk->', pi_xi, pi_xi, pi_x1, inside))
    still = long_run_pose_fraction(d_max=d, d_heading=d0, v_max=0.0, omega_max=0.0, n_step=1,
                                   grid=grid, extent=0.2, angle_grid=grid, angle_extent=0.2)
    assert still['long_run_pose_converged'] and still['pose_controls'] == 1
    assert still['long_run_pose_fraction_lower'] - 1e-6 <= zero <= \
        still['long_run_pose_fraction_upper'] + 1e-6


@pytest.mark.slow
def test_the_optimal_pose_policy_achieves_the_gain_on_the_chain_and_in_simulation():
    import scipy.sparse as sp

    from rmpc_controller.core.chained import from_chained, pose_error, to_chained
    from rmpc_controller.core.kinematics import integrate_unicycle
    from rmpc_controller.tools.disturbance_bound import long_run_pose_policy

    grid, d = 0.025, 0.05
    pol = long_run_pose_policy(d_max=d, grid=grid, extent=0.4, angle_grid=grid,
                               angle_extent=0.6)
    axis, angles = pol.axis, pol.angle_axis
    n, m = len(axis), len(angles)
    assert np.all(np.abs(pol.v) <= 0.5) and np.all(np.abs(pol.omega) <= 0.5 + 1e-12)
    # the grid chain of the node policy, built independently: rmpc_sim's plant from each
    # node (x1, xi1, xi2) with its command, bilinear weights in (xi2, xi1) and the nearest
    # x1 node (the turn is a whole number of cells), then the clamped noise on each axis
    e2, e1, th = (a.ravel() for a in np.meshgrid(axis, axis, angles, indexing='ij'))
    pose = from_chained(np.stack([th, e1, e2], axis=-1))
    nxt = to_chained(pose_error(integrate_unicycle(pose, pol.v.ravel(), pol.omega.ravel(),
                                                   0.1), np.zeros(3)))
    j = np.clip(np.rint((nxt[:, 0] - angles[0]) / grid), 0, m - 1).astype(int)
    assert np.abs(nxt[:, 0] - (th + 0.1 * pol.omega.ravel())).max() < 1e-9
    x2 = np.clip((nxt[:, 2] - axis[0]) / grid, 0, n - 1)
    x1 = np.clip((nxt[:, 1] - axis[0]) / grid, 0, n - 1)
    i2 = np.minimum(np.floor(x2).astype(int), n - 2)
    i1 = np.minimum(np.floor(x1).astype(int), n - 2)
    f2, f1 = x2 - i2, x1 - i1
    rows = np.repeat(np.arange(n * n * m), 4)
    cols = np.stack([(i2 * n + i1) * m + j, (i2 * n + i1 + 1) * m + j,
                     ((i2 + 1) * n + i1) * m + j, ((i2 + 1) * n + i1 + 1) * m + j],
                    axis=-1).ravel()
    vals = np.stack([(1 - f2) * (1 - f1), (1 - f2) * f1, f2 * (1 - f1), f2 * f1],
                    axis=-1).ravel()
    move = sp.csr_matrix((vals, (rows, cols)), shape=(n * n * m,) * 2)
    p_xi, p_x1 = _clamped_noise_matrix(n, d, grid), _clamped_noise_matrix(m, d, grid)

    def step(pi):
        q = (p_xi.T @ (move.T @ pi).reshape(n, n * m)).reshape(n, n, m)
        return (np.matmul(p_xi.T, q) @ p_x1).ravel()
    pi = _stationary(step, n * n * m)
    inside = ((np.hypot(e2, e1) <= 0.1 + 1e-12) & (np.abs(th) <= 0.1 + 1e-12))
    assert float(pi[inside].sum()) == pytest.approx(pol.gain, abs=2e-3)
    # replayed in rmpc_sim's own plant and noise (continuous state, nearest node's command)
    within = _replay(lambda chi: pol.command(chi[:, 0], chi[:, 1], chi[:, 2]), d,
                     lambda chi: (np.hypot(chi[:, 1], chi[:, 2]) <= 0.1) &
                     (np.abs(chi[:, 0]) <= 0.1))
    # sampling error about 0.01; this coarse grid's model is pessimistic by about 0.03
    # (the interpolation adds diffusion: 0.475 here, 0.507 on a 1 cm grid)
    assert within == pytest.approx(pol.gain, abs=0.04)


def test_cli_long_run_pose(capsys):
    coarse = ['--grid', '0.025', '--extent', '0.4', '--ticks', '5', '--pose-grid', '0.025',
              '--pose-extent', '0.3', '--angle-grid', '0.025', '--angle-extent', '0.4']
    assert main(['--long-run', '--pose', *coarse, '--json']) == 0
    out = json.loads(capsys.readouterr().out)
    assert 0.0 < out['long_run_pose_fraction_lower'] <= out['long_run_pose_fraction'] <= \
        out['long_run_pose_fraction_upper'] < out['long_run_fraction']
    assert out['long_run_pose_converged'] and out['long_run_pose_iterations'] > 1
    assert out['long_run_pose_time_s'] > 0 and 'heading' in out['long_run_pose_meaning']
    assert (out['heading_radius_rad'], out['d_heading'], out['angle_grid_rad'],
            out['angle_extent_rad'], out['pose_grid_m'], out['pose_extent_m']) == \
        pytest.approx((0.1, 0.05, 0.025, 0.4, 0.025, 0.3))
    assert main(['--pose', '--json']) == 2
    assert '--pose needs --long-run' in capsys.readouterr().err
    assert main(['--angle-grid', '0.01']) == 2
    assert '--angle-grid needs --pose' in capsys.readouterr().err
    for args, message in (
            ('--pose-grid 0', 'pose_grid (=0.0) must be a finite number > 0'),
            ('--pose-grid 0.03', 'd_max (=0.05) must be a whole number of pose_grid cells'),
            ('--pose-grid 0.25', 'pose_grid (=0.25) must be in (0, radius]'),
            ('--pose-extent 0.1', 'pose_extent (=0.1) must be at least 2 radius'),
            ('--angle-grid nan', 'angle_grid (=nan) must be a finite number > 0'),
            ('--angle-grid 0.03 --d-heading 0.03',
             'omega_max * period (=0.05) must be a whole number of angle_grid cells'),
            ('--angle-grid 0.2', 'angle_grid (=0.2) must be in (0, heading_radius]'),
            ('--angle-extent 0.1', 'angle_extent (=0.1) must be at least 2 heading_radius'),
            ('--heading-radius -1', 'heading_radius (=-1.0) must be a finite number > 0'),
            ('--d-heading -0.01', 'd_heading (=-0.01) must be a finite number >= 0'),
            ('--d-heading 0.015', 'd_heading (=0.015) must be a whole number of angle_grid'),
            ('--tol 0', 'tol (=0.0) must be a finite number > 0')):
        assert main(['--long-run', '--pose', *args.split()]) == 2, args
        assert message in capsys.readouterr().err, args


def test_a_position_weight_buys_position_hold_with_pose_hold():
    from rmpc_controller.tools.disturbance_bound import replay_pose_policy

    res0, pose_only = _pose_solve()
    assert res0['position_weight'] == 0.0
    res, mixed = _pose_solve(position_weight=10.0)
    assert res['long_run_pose_converged'] and res['position_weight'] == 10.0
    # the mixed reward's gain: at least the pose policy's (pose + 10 position, replayed
    # below), at most the pose bound plus 10 times a fraction
    assert res0['long_run_pose_fraction'] < res['long_run_pose_fraction'] <= \
        res0['long_run_pose_fraction'] + 10.0 + 1e-9
    held0 = replay_pose_policy(pose_only, 0.05, runs=200, duration=30.0, seed=3)
    held = replay_pose_policy(mixed, 0.05, runs=200, duration=30.0, seed=3)
    # the mixed policy holds the position more, the pose less, than the pose's own policy
    assert held['hold_fraction'] > held0['hold_fraction'] + 0.03
    assert held['hold_pose_fraction'] < held0['hold_pose_fraction']
    # the replay against the grid model's gains (coarse grid: within its 0.04)
    assert held0['hold_pose_fraction'] == pytest.approx(res0['long_run_pose_fraction'],
                                                        abs=0.05)
    with pytest.raises(ValueError, match=r'position_weight \(=-1.0\) must be a finite'):
        _pose_solve(position_weight=-1.0)


def test_replay_is_rmpc_sims_plant_and_noise():
    from rmpc_controller.tools.disturbance_bound import replay_pose_policy

    pol = _pose_solve()[1]
    # the replay, against this file's own (independent) replay with the same noise draws:
    # the first tick of one robot from the goal
    one = replay_pose_policy(pol, 0.0, runs=3, duration=0.2, seed=1)
    assert one == {'hold_fraction': 1.0, 'hold_pose_fraction': 1.0}   # no noise: stays
    held = replay_pose_policy(pol, 0.05, runs=300, duration=30.0, seed=5)
    own = _replay(lambda chi: pol.command(chi[:, 0], chi[:, 1], chi[:, 2]), 0.05,
                  lambda chi: (np.hypot(chi[:, 1], chi[:, 2]) <= 0.1) &
                  (np.abs(chi[:, 0]) <= 0.1), k=300, ticks=300, skip=150)
    assert held['hold_pose_fraction'] == pytest.approx(own, abs=0.03)
    for kw, message in ((dict(noise=-0.1), r'noise \(=-0.1\) must be in \[0, 10\]'),
                        (dict(noise=float('nan')), r'noise \(=nan\)'),
                        (dict(noise=0.05, runs=0), r'runs \(=0\) must be an integer >= 1'),
                        (dict(noise=0.05, duration=0.1), r'duration \(=0.1\) must be at '
                                                         r'least 2 periods')):
        with pytest.raises(ValueError, match=message):
            replay_pose_policy(pol, **kw)


def test_cli_replay(capsys):
    coarse = ['--grid', '0.025', '--extent', '0.4', '--ticks', '5', '--pose-grid', '0.025',
              '--pose-extent', '0.3', '--angle-grid', '0.025', '--angle-extent', '0.4']
    assert main(['--long-run', '--pose', *coarse, '--replay', '0.05', '0.025',
                 '--position-weight', '2', '--replay-runs', '20', '--json']) == 0
    out = json.loads(capsys.readouterr().out)
    assert out['replay_position_weight'] == 2.0 and 'replayed' in out['replay_meaning']
    assert [(r['noise'], r['runs'], r['seed']) for r in out['replay']] == \
        [(0.05, 20, 1), (0.025, 20, 1)]
    for r in out['replay']:
        assert 0.0 < r['hold_pose_fraction'] <= r['hold_fraction'] <= 1.0
    # less noise, more held
    assert out['replay'][1]['hold_fraction'] > out['replay'][0]['hold_fraction']
    for args, message in (
            ('--replay 0.05', '--replay needs --pose'),
            ('--long-run --pose --position-weight 1', '--position-weight needs --replay'),
            ('--long-run --pose --replay-seed 3', '--replay-seed needs --replay'),
            ('--long-run --pose --replay nan', '--replay (=nan) must be in [0, 10]'),
            ('--long-run --pose --replay 0.05 --replay-runs 0',
             '--replay-runs (=0) must be an integer >= 1'),
            ('--long-run --pose --replay 0.05 --position-weight -2',
             '--position-weight (=-2.0) must be a finite number >= 0')):
        assert main(args.split()) == 2, args
        assert message in capsys.readouterr().err, args
