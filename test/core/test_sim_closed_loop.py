"""Closed loops of the core alone (rmpc_sim): the paper's four experiments and the CLI."""

import json

import numpy as np
import pytest

from rmpc_controller.core import metrics
from rmpc_controller.core.config import ControllerConfig, paper_config
from rmpc_controller.core.solver.osqp_reference import solve_qp_osqp
from rmpc_controller.core.solver.pdnn import solve_qp
from rmpc_controller.tools import scenarios, sim_cli

SCEN = scenarios.load()['scenarios']


def shipped(robot, **over):
    """Return the controller of config/<robot>.yaml as shipped, with ``over`` on top."""
    return ControllerConfig.from_dict({**scenarios.controller_params(robot), **over})


def run(name, duration=25.0, **over):
    sc = SCEN[name]
    return sim_cli.simulate(shipped(sc.robot.name, **over), np.array([sc.start]),
                            duration=duration)


@pytest.mark.parametrize('name', ['fig6', 'fig7', 'fig8', 'fig9'])
def test_paper_experiments_settle_within_20_s(name):
    res = run(name)
    s = sim_cli.summary_one(res)
    assert s['settle_time_s'] is not None and s['settle_time_s'] <= 20.0
    assert s['final_position_error_m'] <= 0.05 and s['final_heading_error_rad'] <= 0.05
    assert s['constraint_violations'] == 0
    assert s['max_abs_v'] <= 0.5 + 1e-9 and s['max_abs_omega'] <= 0.5 + 1e-9
    assert s['pdnn_not_converged'] == 0 and s['fallbacks'] == 0


@pytest.mark.slow
def test_the_papers_scheme_as_written_does_not_converge():
    """Fig. 6 with the paper's formulation parks the robot with a lateral offset."""
    sc = SCEN['fig6']
    cfg = paper_config(excitation_lambda=sc.paper['lambda'],
                       excitation_alpha=sc.paper['alpha'], solver='osqp')
    res = sim_cli.simulate(cfg, np.array([sc.start]), duration=40.0)
    assert res['settle'][0] is None
    assert res['dist'][0] > 0.5


def _active_set(h, c, e, b, lo, hi):
    """Solve one QP with daqp, an exact dual active-set method (the bench extra)."""
    import daqp
    up = np.concatenate([hi, b])
    low = np.concatenate([lo, np.full(b.shape, -1e30)])
    x, _, flag, _ = daqp.solve(np.ascontiguousarray(h), np.ascontiguousarray(c),
                               np.ascontiguousarray(e), up, low,
                               np.zeros(up.shape[0], dtype=np.int32))
    assert flag >= 1, flag
    return np.array(x)


@pytest.mark.slow
def test_pdnn_agrees_with_osqp_on_closed_loop_qps_of_all_modes():
    """PDNN vs OSQP on >= 1000 QPs recorded from closed loops in the three modes.

    Batched PDNN (cold start) against OSQP at high accuracy (daqp's active set where OSQP
    stalls): inf-norm distance <= 1e-5.
    """
    total = 0
    worst = 0.0
    for mode, name in (('none', 'fig6'), ('paper', 'fig7'), ('tightened', 'fig9')):
        res = run(name, duration=18.0, solver='osqp', robust=mode)
        for sub in ('sub1', 'sub2'):
            qps = [getattr(r, sub).qp for r in res['records']]
            h = np.concatenate([q.H for q in qps])
            c = np.concatenate([q.c for q in qps])
            e = np.concatenate([q.E for q in qps])
            b = np.concatenate([q.b for q in qps])
            lo = np.concatenate([q.z_min for q in qps])
            hi = np.concatenate([q.z_max for q in qps])
            pd = solve_qp(h, c, e, b, lo, hi)
            assert np.all(pd.converged)
            ref = solve_qp_osqp(h, c, e, b, lo, hi, eps_abs=1e-10, eps_rel=1e-10)
            z_ref = np.array(ref.z, float)
            # OSQP's ADMM stalls at 1e-10 on a few ill-conditioned QPs of the hold (QP 2 in
            # paper mode, cond(H) ~ 3e5): those get daqp's active-set solution instead
            stalled = np.flatnonzero(~np.asarray(ref.converged))
            assert stalled.size <= 3, (mode, sub, stalled)
            for i in stalled:
                z_ref[i] = _active_set(h[i], c[i], e[i], b[i], lo[i], hi[i])
            worst = max(worst, float(np.abs(pd.z - z_ref).max()))
            total += h.shape[0]
    assert total >= 1000
    assert worst <= 1e-5


@pytest.mark.slow
def test_osqp_backend_gives_the_same_closed_loop():
    a = run('fig7', duration=15.0, solver='pdnn')
    b = run('fig7', duration=15.0, solver='osqp')
    assert np.abs(a['poses'] - b['poses']).max() < 1e-4


@pytest.mark.slow
def test_tightened_mode_under_uniform_disturbance_keeps_state_bounds():
    sc = SCEN['fig6']
    cfg = shipped('rob1', robust='tightened', solver='osqp')
    res = sim_cli.simulate(cfg, np.array([sc.start]), duration=30.0, disturbance='uniform',
                           seed=4)
    assert res['stats']['state_violations'][0] == 0
    assert res['stats']['plan_violations'][0] == 0


@pytest.mark.slow
def test_cli_json_and_plot(tmp_path, capsys):
    png = tmp_path / 'fig9.png'
    assert sim_cli.main(['--scenario', 'fig9', '--duration', '15', '--solver', 'osqp',
                         '--plot', str(png), '--json']) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ('settle_time_s', 'final_position_error_m', 'final_heading_error_rad',
                'max_abs_v', 'max_abs_omega', 'constraint_violations', 'qp_solves',
                'pdnn_iterations_max', 'pdnn_not_converged'):
        assert key in out
    assert out['qp_solves'] == 300 and out['settle_time_s'] <= 15
    assert png.stat().st_size > 20000


@pytest.mark.slow
def test_cli_random_starts(capsys):
    assert sim_cli.main(['--random-starts', '4', '--seed', '2', '--duration', '50',
                         '--json']) == 0
    out = json.loads(capsys.readouterr().out)
    assert out['runs'] == 4 and out['settled_fraction'] == 1.0
    assert out['constraint_violations'] == 0
    assert out['time_optimal_s']['max'] < out['settle_time_s_max']
    assert out['settle_over_time_optimal']['median'] >= 1.0


@pytest.mark.slow
@pytest.mark.parametrize('baseline', [[], ['--baseline', 'polar']])
def test_cli_random_starts_are_measured_against_the_minimum_time(tmp_path, capsys, baseline):
    per_run = tmp_path / 'per_run.json'
    assert sim_cli.main(['--random-starts', '3', '--seed', '5', '--duration', '40', '--json',
                         '--per-run', str(per_run), *baseline]) == 0
    out = json.loads(capsys.readouterr().out)
    rows = json.loads(per_run.read_text())
    assert len(rows) == 3 and out['controller'] == ('polar' if baseline else 'rmpc')
    for r in rows:   # no controller beats the minimum time
        assert r['settle_time_s'] is not None and r['settle_time_s'] >= r['time_optimal_s']
        assert r['settle_over_time_optimal'] == pytest.approx(
            r['settle_time_s'] / r['time_optimal_s'])
    ratios = sorted(r['settle_over_time_optimal'] for r in rows)
    assert out['settle_over_time_optimal']['median'] == pytest.approx(ratios[1])
    # the position arrives first; what is left of the settle time is the final turn
    for r in rows:
        assert r['position_time_s'] <= r['settle_time_s']
        assert 0.0 <= r['heading_error_at_position_rad'] <= np.pi
    after = sorted(r['settle_time_s'] - r['position_time_s'] for r in rows)
    assert out['after_position_s']['median'] == pytest.approx(after[1])
    assert out['position_time_s']['max'] == pytest.approx(max(r['position_time_s'] for r in rows))
    assert out['time_optimal_s']['max'] == pytest.approx(max(r['time_optimal_s'] for r in rows))


@pytest.mark.slow
def test_cli_runs_repeats_the_scenario_with_independent_disturbances(capsys):
    assert sim_cli.main(['--scenario', 'fig9', '--runs', '6', '--duration', '20',
                         '--disturbance', 'uniform', '--robust', 'tightened', '--solver',
                         'osqp', '--json']) == 0
    out = json.loads(capsys.readouterr().out)
    assert out['runs'] == 6 and out['state_constraint_violations'] == 0
    assert out['final_position_error_m_median'] <= out['final_position_error_m_max']
    assert 0.0 <= out['ended_within_0.1m_fraction'] <= 1.0
    # independent draws: the six runs do not end at the same place
    assert out['final_position_error_m_max'] > out['final_position_error_m_median'] + 1e-6


@pytest.mark.parametrize('args, match', [
    (['--scenario', 'fig5'], r"--scenario \(='fig5'\) must be one of"),
    (['--set', 'n1=0'], r'n1 \(=0\) must be an integer in \[1, 100\]'),
    (['--set', 'frobnicate=1'], r"unknown controller parameter\(s\) \['frobnicate'\]"),
    (['--start', 'nan', '0', '0'], r'--start .* must be finite'),
    (['--lambda', '0'], r'excitation_lambda \(=0\) must be nonzero'),
])
def test_cli_rejects_bad_input(args, match, capsys):
    assert sim_cli.main(args + ['--json']) == 2
    import re
    assert re.search(match, capsys.readouterr().err)


def test_cli_rejects_bad_duration(capsys):
    with pytest.raises(SystemExit):
        sim_cli.main(['--duration', '-1'])
    assert 'must be in (0, 3600]' in capsys.readouterr().err


# ----------------------------------------------------------------- options of rmpc_sim
def setup_of(*args):
    return sim_cli.setup(sim_cli.parse_args(list(args)))


@pytest.mark.parametrize('args, robot', [((), 'rob1'), (('--scenario', 'fig7'), 'rob2'),
                                         (('--random-starts', '3'), 'rob1')])
def test_default_controller_is_the_robot_files_rmpc_node_section(args, robot):
    import yaml
    path = scenarios.config_dir() / f'{robot}.yaml'
    section = yaml.safe_load(path.read_text())['/**/rmpc_node']['ros__parameters']
    cfg = setup_of(*args).config.to_dict()
    shared = set(section) & set(cfg)
    assert {'excitation', 'excitation_lambda', 'n1', 'd2_max', 'solver'} <= shared
    assert {k: cfg[k] for k in shared} == {k: section[k] for k in shared}
    from rmpc_controller.ros.params import NODE_PARAMS
    assert set(section) - shared <= set(NODE_PARAMS)   # the rest is the node's own


def test_excitation_options():
    error = setup_of('--scenario', 'fig8')
    assert error.config.excitation == 'error' and error.excitation is None
    clock = setup_of('--scenario', 'fig8', '--excitation', 'clock')
    assert clock.config.excitation == 'clock'
    assert clock.excitation == {'lambda': 0.75, 'alpha': 0.3}
    paper = setup_of('--scenario', 'fig8', '--excitation', 'paper', '--alpha', '0.1')
    assert paper.config.excitation == 'clock'
    assert paper.excitation == {'lambda': SCEN['fig8'].paper['lambda'], 'alpha': 0.1}
    # everything but the excitation is the robot file's
    same = {k: v for k, v in clock.config.to_dict().items() if k != 'excitation'}
    assert same == {k: v for k, v in error.config.to_dict().items() if k != 'excitation'}
    formulation = setup_of('--scenario', 'fig6', '--formulation', 'paper')
    assert formulation.config == paper_config(excitation_lambda=1.2, excitation_alpha=0.62)


def test_xy_max_sets_the_square_of_the_random_starts(capsys):
    default = setup_of('--random-starts', '200', '--seed', '3')
    wide = setup_of('--random-starts', '200', '--seed', '3', '--xy-max', '8')
    assert np.abs(default.starts[:, :2]).max() <= 3.0
    assert 3.0 < np.abs(wide.starts[:, :2]).max() <= 8.0
    assert np.allclose(wide.starts[:, :2], default.starts[:, :2] * 8.0 / 3.0)
    assert sim_cli.main(['--random-starts', '2', '--xy-max', '8', '--duration', '0.5',
                         '--solver', 'osqp', '--json']) == 0
    assert json.loads(capsys.readouterr().out)['xy_max'] == 8.0
    with pytest.raises(SystemExit):
        sim_cli.main(['--scenario', 'fig6', '--xy-max', '8'])
    assert '--xy-max needs --random-starts' in capsys.readouterr().err


def test_noise_sets_the_simulated_disturbance_not_the_controllers_bound(capsys):
    from rmpc_controller.core.chained import to_chained, wrap_angle
    from rmpc_controller.core.kinematics import integrate_unicycle
    a = sim_cli.parse_args(['--scenario', 'fig6', '--runs', '2', '--noise', '0.02',
                            '--robust', 'tightened', '--solver', 'osqp', '--seed', '7'])
    assert a.disturbance == 'uniform'        # implied by --noise
    run = sim_cli.setup(a)
    assert run.config.d1_max == run.config.d2_max == 0.05    # as in rob1.yaml
    ticks = 20
    res = sim_cli.simulate(run.config, run.starts, duration=ticks * 0.1, seed=7,
                           disturbance=a.disturbance, noise=a.noise)
    assert res['noise'] == [0.02] * 3
    poses = res['poses']
    clean = integrate_unicycle(poses[:-1], res['v_applied'], res['omega_applied'], 0.1)
    d = to_chained(poses[1:]) - to_chained(clean)
    d[..., 0] = wrap_angle(d[..., 0])
    want = np.random.default_rng(7).uniform(-0.02, 0.02, (ticks, 2, 3))
    assert np.abs(d - want).max() < 1e-9
    assert sim_cli.main(['--scenario', 'fig6', '--duration', '0.5', '--noise', '0.03',
                         '--solver', 'osqp', '--json']) == 0
    out = json.loads(capsys.readouterr().out)
    assert out['disturbance'] == 'uniform' and out['noise'] == [0.03] * 3
    with pytest.raises(SystemExit):
        sim_cli.main(['--noise', '0.02', '--disturbance', 'none'])
    assert '--noise needs --disturbance uniform' in capsys.readouterr().err


@pytest.mark.slow
def test_polar_baseline_settles_fig6_with_the_same_fields(capsys):
    assert sim_cli.main(['--scenario', 'fig6', '--json']) == 0
    rmpc = json.loads(capsys.readouterr().out)
    assert sim_cli.main(['--scenario', 'fig6', '--baseline', 'polar', '--json']) == 0
    polar = json.loads(capsys.readouterr().out)
    assert set(polar) == set(rmpc)
    assert (rmpc['controller'], polar['controller']) == ('rmpc', 'polar')
    assert polar['settle_time_s'] is not None and polar['settle_time_s'] <= 20.0
    assert polar['max_abs_v'] <= 0.5 + 1e-12 and polar['max_abs_omega'] <= 0.5 + 1e-12
    assert polar['qp_solves'] == polar['pdnn_iterations_max'] == polar['fallbacks'] == 0
    assert polar['solver'] is None and polar['constraint_violations'] == 0


@pytest.mark.slow
def test_hold_fractions_from_the_poses():
    cfg = shipped('rob1', solver='osqp')
    starts = np.repeat([[0.06, 0.03, 0.08]], 4, axis=0)
    res = sim_cli.simulate(cfg, starts, duration=6.0, disturbance='uniform', noise=0.02,
                           seed=3, keep_history=False)
    out = sim_cli.summary_many(res)
    # independently: the poses after the last 30 of the 60 ticks, goal at the origin
    last = res['poses'][31:]
    assert last.shape == (30, 4, 3)
    near = np.hypot(last[..., 0], last[..., 1]) <= 0.1
    aligned = np.abs(np.angle(np.exp(1j * last[..., 2]))) <= 0.1
    assert out['hold_fraction'] == pytest.approx(near.mean(), abs=1e-12)
    assert out['hold_pose_fraction'] == pytest.approx((near & aligned).mean(), abs=1e-12)
    assert 0.0 < out['hold_fraction'] < 1.0
    settled = [s for s in res['settle'] if s is not None]
    want = np.percentile(settled, 90) if settled else None
    assert out['settle_time_s_p90'] == pytest.approx(want)


def test_the_position_arrival_is_the_first_sample_within_the_radius():
    t = np.array([0.0, 0.1, 0.2, 0.3])
    dist = np.array([[0.3, 0.3, 0.3], [0.05, 0.2, 0.3], [0.2, 0.04, 0.3], [0.01, 0.01, 0.3]])
    yaw = np.array([[1.0, 1.0, 1.0], [0.7, 0.6, 1.0], [0.2, 0.4, 1.0], [0.0, 0.0, 1.0]])
    assert metrics.position_arrivals(t, dist, yaw) == [(0.1, 0.7), (0.2, 0.4), None]
    got = sim_cli.arrival_stats([0.3, 0.3, None], metrics.position_arrivals(t, dist, yaw))
    assert got['position_time_s'] == {'median': pytest.approx(0.15), 'p90': pytest.approx(0.19),
                                      'max': pytest.approx(0.2)}
    assert got['after_position_s']['max'] == pytest.approx(0.2)
    assert got['heading_error_at_position_rad']['max'] == pytest.approx(0.7)


def test_hold_fractions_pool_the_last_half_of_the_ticks():
    # 4 ticks (5 poses), 2 runs: the last half are the poses after ticks 3 and 4
    dist = np.array([[9, 9], [9, 9], [9, 9], [0.05, 0.2], [0.1, 0.01]])
    yaw = np.array([[0, 0], [0, 0], [0, 0], [0.2, 0.0], [0.1, 0.05]])
    assert metrics.hold_fractions(dist, yaw) == {'hold_fraction': 0.75,
                                                 'hold_pose_fraction': 0.5}
