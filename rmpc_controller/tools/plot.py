"""rmpc_plot: panels like the paper's Figs 6-9 from a rosbag2 of a run (mcap or sqlite3).

Reads, by topic name (any namespace prefix is accepted when the name is unique):
``goal_pose`` (geometry_msgs/PoseStamped), ``odom`` (nav_msgs/Odometry), ``cmd_vel`` (Twist
or TwistStamped), ``rmpc_node/debug`` (std_msgs/Float64MultiArray, field names in
``layout.dim[0].label``) and, when present, ``rmpc_drive_sim/ground_truth``. Works with bags
of ``rmpc_record`` and of ``ros2 bag record``. A cut-off mcap is repaired into a copy first.

Panels: trajectory in the goal frame (odometry and, if recorded, the true pose), chained
states x1 = θ, ξ1, ξ2, inputs ω and v (commanded and measured), optimal increments Δu1, Δu2,
distance and heading error to the goal, and the solver (solve time of both QPs, tick time,
PDNN iterations).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
import sys
from typing import Any, Sequence

import numpy as np

from rmpc_controller.core.chained import pose_error

TOPICS = {'goal': 'goal_pose', 'odom': 'odom', 'cmd': 'cmd_vel', 'debug': 'rmpc_node/debug',
          'truth': 'rmpc_drive_sim/ground_truth'}


def _yaw(q) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def _match(names: Sequence[str], suffix: str) -> str | None:
    exact = [n for n in names if n == '/' + suffix]
    if exact:
        return exact[0]
    found = [n for n in names if n.endswith('/' + suffix)]
    return found[0] if len(found) == 1 else None


def load_run(bag: str | Path) -> dict[str, Any]:
    """Read a run's series from a rosbag2 directory.

    Returns
    -------
    dict
        ``goal`` (3,) or None; ``t0`` [ns] (time of the first goal, else of the first
        message); per source ``odom``, ``truth`` (arrays t [s], x, y, theta, v, omega),
        ``cmd`` (t, v, omega), ``debug`` (t and one array per field); ``counts`` per topic;
        ``repaired`` (the bag was cut off and read from a repaired copy).
    """
    from rmpc_controller.io.bagio import open_any
    reader = open_any(bag)
    try:
        names = [c.topic for c in reader.connections]
        topic_of = {k: _match(names, v) for k, v in TOPICS.items()}
        raw: dict[str, list] = {k: [] for k in TOPICS}
        goals = []
        conns = [c for c in reader.connections if c.topic in topic_of.values()]
        for conn, stamp, data in reader.messages(connections=conns):
            key = next(k for k, v in topic_of.items() if v == conn.topic)
            msg = reader.deserialize(data, conn.msgtype)
            if key == 'goal':
                goals.append((stamp, np.array([msg.pose.position.x, msg.pose.position.y,
                                               _yaw(msg.pose.orientation)])))
            elif key in ('odom', 'truth'):
                p, tw = msg.pose.pose, msg.twist.twist
                raw[key].append((stamp, p.position.x, p.position.y, _yaw(p.orientation),
                                 tw.linear.x, tw.angular.z))
            elif key == 'cmd':
                tw = msg.twist if hasattr(msg, 'twist') else msg
                raw[key].append((stamp, tw.linear.x, tw.angular.z))
            elif key == 'debug':
                labels = msg.layout.dim[0].label.split(',') if msg.layout.dim else []
                raw[key].append((stamp, labels, np.asarray(msg.data, float)))
        counts = {c.topic: c.msgcount for c in reader.connections}
        repaired = reader.repaired
    finally:
        reader.close()
    stamps = [s for v in raw.values() for s, *_ in v] + [s for s, _ in goals]
    if not stamps:
        raise ValueError(f'{bag}: none of the topics {sorted(TOPICS.values())} has messages')
    t0 = goals[0][0] if goals else min(stamps)
    out: dict[str, Any] = {'goal': goals[0][1] if goals else None, 't0': t0,
                           'counts': counts, 'repaired': repaired, 'topics': topic_of}
    for key, cols in (('odom', ('x', 'y', 'theta', 'v', 'omega')),
                      ('truth', ('x', 'y', 'theta', 'v', 'omega')), ('cmd', ('v', 'omega'))):
        arr = np.array([r for r in raw[key]], float).reshape(-1, len(cols) + 1)
        series = {'t': (arr[:, 0] - t0) * 1e-9}
        series.update({c: arr[:, i + 1] for i, c in enumerate(cols)})
        out[key] = series
    dbg: dict[str, np.ndarray] = {'t': np.array([(s - t0) * 1e-9 for s, _, _ in raw['debug']])}
    if raw['debug']:
        labels = raw['debug'][-1][1]
        rows = np.array([d for _, lab, d in raw['debug'] if lab == labels])
        dbg['t'] = np.array([(s - t0) * 1e-9 for s, lab, _ in raw['debug'] if lab == labels])
        dbg.update({name: rows[:, i] for i, name in enumerate(labels)})
    out['debug'] = dbg
    return out


def _in_goal_frame(series: dict[str, np.ndarray], goal) -> np.ndarray:
    pose = np.column_stack([series['x'], series['y'], series['theta']])
    if goal is None or not len(pose):
        return pose
    return pose_error(pose, np.asarray(goal, float))


def plot_run(run: dict[str, Any], path: str | Path, title: str = '') -> None:
    """Write the panels of a run (see the module docstring) to the PNG ``path``."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    goal = run['goal']
    fig, ax = plt.subplots(2, 3, figsize=(16, 9))
    a = ax[0, 0]
    for key, style, label in (('truth', 'b-', 'true pose'), ('odom', 'r--', 'odometry')):
        s = run[key]
        if not len(s['t']):
            continue
        tr = s['t'] >= 0.0
        pose = _in_goal_frame({k: v[tr] for k, v in s.items()}, goal)
        if not len(pose):
            continue
        a.plot(pose[:, 0], pose[:, 1], style, lw=1.5, label=label)
        if key == 'truth' or not len(run['truth']['t']):
            step = max(1, len(pose) // 25)
            a.quiver(pose[::step, 0], pose[::step, 1], np.cos(pose[::step, 2]),
                     np.sin(pose[::step, 2]), angles='xy', scale=25, width=0.004,
                     color='gray')
            a.plot(pose[0, 0], pose[0, 1], 'go', label='start')
    a.plot(0, 0, 'r*', ms=14, label='goal')
    a.set_xlabel('x [m] (goal frame)')
    a.set_ylabel('y [m] (goal frame)')
    a.set_title('trajectory')
    a.axis('equal')
    a.legend(fontsize=8)
    d = run['debug']
    a = ax[0, 1]
    if 'x1' in d:
        a.plot(d['t'], d['x1'], label='x1 = θ [rad]')
        a.plot(d['t'], d['xi1'], label='ξ1 [m]')
        a.plot(d['t'], d['xi2'], label='ξ2 [m]')
    a.set_title('chained states')
    a.legend(fontsize=8)
    a = ax[0, 2]
    c, o = run['cmd'], run['odom']
    a.step(c['t'], c['omega'], where='post', color='C0', label='ω command [rad/s]')
    a.step(c['t'], c['v'], where='post', color='C1', label='v command [m/s]')
    if len(o['t']):
        a.plot(o['t'], o['omega'], color='C0', lw=0.7, alpha=0.6, label='ω odometry')
        a.plot(o['t'], o['v'], color='C1', lw=0.7, alpha=0.6, label='v odometry')
    a.set_title('inputs')
    a.legend(fontsize=8)
    a = ax[1, 0]
    if 'du1' in d:
        a.plot(d['t'], d['du1'], label='Δu1')
        a.plot(d['t'], d['du2'], label='Δu2')
    a.set_title('optimal input increments')
    a.legend(fontsize=8)
    a = ax[1, 1]
    for key, style, label in (('truth', '-', 'true'), ('odom', '--', 'odometry')):
        s = run[key]
        if not len(s['t']) or goal is None:
            continue
        e = _in_goal_frame(s, goal)
        a.semilogy(s['t'], np.maximum(np.hypot(e[:, 0], e[:, 1]), 1e-4), 'C2' + style,
                   label=f'distance [m], {label}')
        a.semilogy(s['t'], np.maximum(np.abs(e[:, 2]), 1e-4), 'C3' + style,
                   label=f'|heading error| [rad], {label}')
    a.axhline(0.05, color='k', lw=0.6, ls=':')
    a.set_title('error to the goal')
    a.legend(fontsize=8)
    a = ax[1, 2]
    if 'solve_time1' in d:
        a.plot(d['t'], 1e3 * (d['solve_time1'] + d['solve_time2']), 'k-', lw=0.8,
               label='solve time, both QPs [ms]')
        a.plot(d['t'], 1e3 * d['tick_time'], 'C7:', lw=0.8, label='tick time [ms]')
        a.set_ylabel('[ms]')
        a2 = a.twinx()
        a2.semilogy(d['t'], np.maximum(d['iterations1'], 1), 'C0.', ms=2,
                    label='PDNN iterations, sub. 1')
        a2.semilogy(d['t'], np.maximum(d['iterations2'], 1), 'C1.', ms=2,
                    label='PDNN iterations, sub. 2')
        a2.set_ylabel('iterations')
        a2.legend(loc='upper right', fontsize=8)
    a.set_title('solver')
    a.legend(loc='upper left', fontsize=8)
    for a in ax.flat[1:]:
        a.set_xlabel('t [s] since the goal')
        a.grid(alpha=0.3)
    fig.suptitle(title or 'run')
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``rmpc_plot``."""
    p = argparse.ArgumentParser(prog='rmpc_plot', description=__doc__.splitlines()[0])
    p.add_argument('bag', help='rosbag2 directory (mcap or sqlite3)')
    p.add_argument('--out', metavar='FILE.png', help='default: <bag>.png next to the bag')
    p.add_argument('--title', default='')
    a = p.parse_args(argv)
    bag = Path(a.bag)
    out = Path(a.out) if a.out else bag.with_name(bag.name.rstrip('/') + '.png')
    try:
        run = load_run(bag)
    except Exception as e:  # noqa: BLE001 - report any unreadable bag as a usage error
        print(f'rmpc_plot: error: cannot read {bag}: {e}', file=sys.stderr)
        return 2
    plot_run(run, out, a.title or f'{bag.name}' + (' (cut off, repaired copy)'
                                                   if run['repaired'] else ''))
    print(f'rmpc_plot: wrote {out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
