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
