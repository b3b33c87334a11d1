"""The soak's measuring pieces (``rmpc_faults --soak``; the hour-long run is a command).

The bag comparison runs on a real rosbag2 written by the recorder's writer and read back with
rosbags; the windows and slopes against values worked out by hand.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from rmpc_controller.io.bagio import CrashSafeBagWriter
from rmpc_controller.tools import soak
from rmpc_controller.tools.faults import main as faults_main


def _twist_cdr(v: float) -> bytes:
    from geometry_msgs.msg import Twist
    from rclpy.serialization import serialize_message
    msg = Twist()
    msg.linear.x, msg.angular.z = v, -v
    return serialize_message(msg)   # as the recorder's raw subscription gets it


def _bag(path, topics: dict[str, list[bytes]]) -> None:
    with CrashSafeBagWriter(path) as w:
        ids = {t: w.add_topic(t, 'geometry_msgs/msg/Twist') for t in topics}
        stamp = 1
        for t, msgs in topics.items():
            for m in msgs:
                w.write(ids[t], stamp, m)
                stamp += 1


def _received(msgs: list[bytes], armed_from: int) -> soak._Tally:
    t = soak._Tally()
    for i, m in enumerate(msgs):
        t.armed = i >= armed_from
        t.add(m)
    return t


def test_bag_tally_counts_from_the_anchor_and_finds_a_lost_message(tmp_path):
    msgs = [_twist_cdr(0.01 * i) for i in range(50)]
    # the recorder subscribed late (missed 0-4) and lost message 30; the subscriber of the
    # soak was armed from message 10 on
    _bag(tmp_path / 'lossy', {'/cmd_vel': msgs[5:30] + msgs[31:]})
    _bag(tmp_path / 'whole', {'/cmd_vel': msgs[5:]})
    got = _received(msgs, 10)
    assert got.anchor == msgs[10] and got.count == 40
    lossy = soak.bag_tallies(tmp_path / 'lossy', {'/cmd_vel': got.anchor})['/cmd_vel']
    whole = soak.bag_tallies(tmp_path / 'whole', {'/cmd_vel': got.anchor})['/cmd_vel']
    assert lossy['anchor_found'] and lossy['count'] == 39 and lossy['hash_sum'] != got.hash_sum
    assert whole['count'] == 40 and whole['hash_sum'] == got.hash_sum
    report = soak._bag_report(tmp_path / 'lossy', {'/cmd_vel': got}, notes := [])
    assert report['/cmd_vel'] == {'received': 40, 'in_bag': 39, 'lost': 1,
                                  'same_messages': False} and not notes
    report = soak._bag_report(tmp_path / 'whole', {'/cmd_vel': got}, [])
    assert report['/cmd_vel']['lost'] == 0 and report['/cmd_vel']['same_messages']


def test_bag_without_the_anchor_counts_everything_lost(tmp_path):
    msgs = [_twist_cdr(0.01 * i) for i in range(20)]
    _bag(tmp_path / 'b', {'/cmd_vel': msgs[:5]})   # the recorder stopped early
    got = _received(msgs, 10)
    report = soak._bag_report(tmp_path / 'b', {'/cmd_vel': got}, [])
    assert report['/cmd_vel']['lost'] == 10 and report['/cmd_vel']['in_bag'] == 0


def test_period_stats_and_slope_against_hand_values():
    times = np.concatenate([np.arange(0, 100) * 0.01, [0.99 + 0.03]])   # one 30 ms gap
    st = soak.period_stats_ms(list(times))
    assert st['p50'] == pytest.approx(10.0) and st['max'] == pytest.approx(30.0)
    assert soak.period_stats_ms([1.0]) == {'p50': None, 'p99': None, 'max': None}
    samples = [(t, 100.0 + 0.5 * t / 600.0) for t in range(0, 3600, 10)]   # 0.5 MB / 10 min
    samples[0] = (0.0, 50.0)   # the warm-up is left out by ``after``
    assert soak.slope_mb_per_10min(samples, 300.0) == pytest.approx(0.5)
    assert soak.slope_mb_per_10min(samples, 3590.0) is None
    assert soak.slope_mb_per_10min([(0, math.nan)] * 5, 0.0) is None


def test_rss_of_this_process_and_of_a_gone_one():
    import os
    assert 1.0 < soak.rss_mb(os.getpid()) < 1e5
    assert math.isnan(soak.rss_mb(2 ** 22 + 12345))


def test_drift_and_the_table(tmp_path, capsys):
    assert soak._drift([{'p99': 10.0}, {'p99': 11.5}]) == pytest.approx(0.15)
    assert soak._drift([{'p99': 10.0}]) is None
    doc = {'minutes': 60, 'robot': 'rob1', 'seed': 0, 'goal_period_s': 20.0, 'passed': True,
           'goals': {'sent': 180, 'reached': 180, 'time_s_p50': 7.1, 'time_s_max': 15.2},
           'faults': [], 'nodes': {'ctrl': {'rss_mb_start': 120.0, 'rss_mb_end': 121.0,
                                            'slope_mb_per_10min': 0.1}},
           'windows': [{'end_s': 300.0, 'tick_period_ms': {'p50': 100.0, 'p99': 101.0,
                                                           'max': 104.0},
                        'sync_period_ms': {'p50': 10.0, 'p99': 10.2, 'max': 11.0}}],
           'bag': {'/rob1/odom': {'received': 10, 'in_bag': 10, 'lost': 0}}}
    (tmp_path / 'soak.json').write_text(json.dumps(doc))
    assert faults_main(['--soak-table', str(tmp_path / 'soak.json')]) == 0
    out = capsys.readouterr().out
    assert '180 of 180 goals reached' in out and '| ctrl | 120.0 | 121.0 | 0.1 |' in out
    assert '| 300.0 | 100.0 / 101.0 / 104.0 | 10.0 / 10.2 / 11.0 |' in out


@pytest.mark.parametrize('args, msg', [(['--soak', '0.1'], '--soak (=0.1) must be in'),
                                       (['--soak', 'nan'], '--soak (=nan) must be in'),
                                       (['--soak', '1', '--goal-period', '1'],
                                        '--goal-period (=1.0) must be in')])
def test_soak_arguments_are_checked(args, msg, capsys):
    with pytest.raises(SystemExit) as e:
        faults_main(args)
    assert e.value.code == 2 and msg in capsys.readouterr().err


def test_goals_are_seeded_and_inside_the_box():
    centre = np.array([1.0, -2.0, 0.0])
    a = [soak._random_goal(np.random.default_rng(3), centre) for _ in range(2)]
    assert np.array_equal(a[0], a[1])
    g = np.array([soak._random_goal(rng := np.random.default_rng(4), centre)] +
                 [soak._random_goal(rng, centre) for _ in range(200)])
    assert np.all(np.abs(g[:, :2] - centre[:2]) <= soak.GOAL_BOX)
    assert np.all(np.abs(g[:, 2]) <= math.pi)
