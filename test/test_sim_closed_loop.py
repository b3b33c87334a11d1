"""Closed loops of the core alone (rmpc_sim): the paper's four experiments and the CLI."""

import json

import numpy as np
import pytest

from rmpc_controller.core.config import ControllerConfig, paper_config
from rmpc_controller.core.osqp_backend import solve_qp_osqp
from rmpc_controller.core.pdnn import solve_qp
from rmpc_controller.tools import scenarios, sim_cli

SCEN = scenarios.load()['scenarios']


def run(name, duration=25.0, **over):
    sc = SCEN[name]
    cfg = ControllerConfig.from_dict({'excitation_lambda': sc.tuned['lambda'],
                                      'excitation_alpha': sc.tuned['alpha'], **over})
    return sim_cli.simulate(cfg, np.array([sc.start]), duration=duration)


@pytest.mark.parametrize('name', ['fig6', 'fig7', 'fig8', 'fig9'])
def test_paper_experiments_settle_within_20_s(name):
    res = run(name)
    s = sim_cli.summary_one(res)
    assert s['settle_time_s'] is not None and s['settle_time_s'] <= 20.0
    assert s['final_position_error_m'] <= 0.05 and s['final_heading_error_rad'] <= 0.05
    assert s['constraint_violations'] == 0
    assert s['max_abs_v'] <= 0.5 + 1e-9 and s['max_abs_omega'] <= 0.5 + 1e-9
    assert s['pdnn_not_converged'] == 0 and s['fallbacks'] == 0


def test_the_papers_scheme_as_written_does_not_converge():
    """Fig. 6 with the paper's formulation parks the robot with a lateral offset."""
    sc = SCEN['fig6']
    cfg = paper_config(excitation_lambda=sc.paper['lambda'],
                       excitation_alpha=sc.paper['alpha'], solver='osqp')
    res = sim_cli.simulate(cfg, np.array([sc.start]), duration=40.0)
    assert res['settle'][0] is None
    assert res['dist'][0] > 0.5


def test_pdnn_agrees_with_osqp_on_closed_loop_qps_of_all_modes():
    """PDNN vs OSQP on >= 1000 QPs recorded from closed loops in the three modes.

    Batched PDNN (cold start) against OSQP at high accuracy: inf-norm distance <= 1e-5.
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
            assert np.all(ref.converged)
            worst = max(worst, float(np.abs(pd.z - ref.z).max()))
            total += h.shape[0]
    assert total >= 1000
    assert worst <= 1e-5


def test_osqp_backend_gives_the_same_closed_loop():
    a = run('fig7', duration=15.0, solver='pdnn')
    b = run('fig7', duration=15.0, solver='osqp')
    assert np.abs(a['poses'] - b['poses']).max() < 1e-4


def test_tightened_mode_under_uniform_disturbance_keeps_state_bounds():
    sc = SCEN['fig6']
    cfg = ControllerConfig(excitation_lambda=sc.tuned['lambda'],
                           excitation_alpha=sc.tuned['alpha'], robust='tightened',
                           solver='osqp')
    res = sim_cli.simulate(cfg, np.array([sc.start]), duration=30.0, disturbance='uniform',
                           seed=4)
    assert res['stats']['state_violations'][0] == 0
    assert res['stats']['plan_violations'][0] == 0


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


def test_cli_random_starts(capsys):
    assert sim_cli.main(['--random-starts', '4', '--seed', '2', '--duration', '50',
                         '--json']) == 0
    out = json.loads(capsys.readouterr().out)
    assert out['runs'] == 4 and out['settled_fraction'] == 1.0
    assert out['constraint_violations'] == 0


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
