"""rmpc_demo: the main job on the simulated robot, the full stack in one process.

The controller node (``rmpc_node``), the CAN bridge (``rmpc_can_bridge``), two simulated Elmo
drives coupled to the plant with the scenario's road and payload (``rmpc_drive_sim``) and the
recorder (``rmpc_record``) run in one process, each node spun by its own executor thread (as
separate processes would be), over python-can's ``virtual`` bus and real DDS topics, in real
time. The nodes get their parameters from ``config/<robot>.yaml`` as shipped (the bus replaced
by the virtual one); ``--excitation clock|paper`` switches the controller to the paper's clock
excitation with the robot file's or the scenario's paper lambda, alpha.

Frames: the plant and the odometry both start at the origin of ``odom`` (REP 105); the
scenario's start and goal (world frame) become a goal in ``odom``. The true pose (plant,
``/rmpc_drive_sim/ground_truth``) and the odometry are compared with the goal in the goal
frame. Writes into ``--out``: ``bag/`` (rosbag2, mcap), ``<scenario>.png`` and
``summary.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path
import sys
import threading
import time
from typing import Any, Sequence

import numpy as np

from rmpc_controller.core.chained import pose_error
from rmpc_controller.core.config import ConfigError
from rmpc_controller.core.metrics import HOLD_BOX, SETTLE_BOX, settle_time
from rmpc_controller.tools import scenarios as scen
from rmpc_controller.tools.stack.interface import Stack
from rmpc_controller.tools.stack.launch import random_domain_id
from rmpc_controller.tools.stack.plan import RunPlan, make_plan
from rmpc_controller.tools.stack.threads import ThreadStack, wait_for

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

HOLD_TIME = 2.0  # [s] the goal must stay reached before the run ends
#: settle box of the true pose [m, rad]: the required final accuracy (the true pose cannot get
#: closer than the odometry's drift; the odometry is held to the controller's SETTLE_BOX)
TRUE_BOX = HOLD_BOX


def _drive(stack: Stack, plan: RunPlan, t_goal: float, duration: float, hold_time: float,
           progress: bool) -> tuple[str, float | None]:
    """Wait for the goal to be reached and held, a fault or the end of ``duration``.

    Returns the run's status and the time the controller reported the goal reached [s].
    """
    status = 'duration ended'
    reached_at = None
    next_print = t_goal
    bridge, ctrl, sim = stack.bridge, stack.ctrl, stack.sim
    while True:
        now = time.monotonic()
        t = now - t_goal
        truth = pose_error(sim.true_pose(), plan.goal_odom)
        faults = bridge.faults
        if faults:
            status = 'fault: ' + '; '.join(faults)
            break
        if reached_at is None and ctrl.counters['goals_reached'] >= 1:
            reached_at = t
        if reached_at is not None and t - reached_at >= hold_time:
            status = 'goal reached and held'
            break
        if t > duration:
            break
        if progress and now >= next_print:
            next_print += 1.0
            _print_progress(t, truth, ctrl, plan.goal_odom)
        time.sleep(0.05)
    return status, reached_at


def _print_progress(t: float, truth: np.ndarray, ctrl, goal_odom: np.ndarray) -> None:
    p50, p99 = ctrl.tick_time_percentiles()
    odo = ctrl.odom_pose
    od = pose_error(odo, goal_odom) if odo is not None else truth
    print(f'  t {t:5.1f} s  distance {math.hypot(*truth[:2]):6.3f} m (odometry '
          f'{math.hypot(*od[:2]):6.3f})  heading {abs(truth[2]):5.3f} rad  '
          f'tick p50 {p50 * 1e3:5.2f} ms p99 {p99 * 1e3:5.2f} ms  '
          f'{ctrl.state}', file=sys.stderr)


def run(scenario: str = 'fig6', robot: str | None = None,
        start: Sequence[float] | None = None, goal: Sequence[float] = (0.0, 0.0, 0.0),
        duration: float = 90.0, out: str | Path | None = None, seed: int = 0,
        progress: bool = True, config: str | Path | None = None,
        hold_time: float = HOLD_TIME, domain_id: int | None = None,
        excitation: str | None = None, processes: bool = False) -> dict[str, Any]:
    """Run one scenario in the full stack; return the summary (also in ``out/summary.json``).

    Parameters
    ----------
    scenario : str
        Name in scenarios.yaml (fig6..fig9).
    robot : str, optional
        rob1 or rob2 (default: the scenario's).
    start, goal : sequence of 3 floats, optional
        World poses [m, m, rad] (default: the scenario's start; the origin).
    duration : float
        Longest run after the goal is sent [s].
    out : path, optional
        Output directory (default ``runs/<scenario>_<time>``); must not hold a bag.
    seed : int
        Seed of the road's random bumps / radius variation.
    progress : bool
        Print time, distance to the goal and tick time once a second (stderr).
    domain_id : int, optional
        DDS domain of the run (default: a random one in 1..100 or
        ``RMPC_DOMAIN_IDS``'s range, so that other ROS
        processes on the machine cannot cross-talk on ``odom``, ``cmd_vel``, ``goal_pose``).
    excitation : {None, 'clock', 'paper'}
        None: the robot file's controller parameters as shipped; 'clock': its clock
        excitation (its lambda, alpha); 'paper': the clock excitation with the scenario's
        paper lambda, alpha.
    processes : bool
        Run every node as its own OS process from its console script, on python-can-remote's
        bus (:mod:`rmpc_controller.tools.stack.processes`), instead of threads of this process.
    """
    plan = make_plan(scenario, robot, start, goal, out, seed, config, domain_id, excitation)
    if processes:
        from rmpc_controller.tools.stack.processes import ProcStack
        stack = ProcStack(plan)
    else:
        stack = ThreadStack(plan)
    t_wall0 = time.monotonic()
    try:
        stack.build(plan)
        t_goal = stack.send_goal(plan.goal_odom)
        if progress:
            print(f'rmpc_demo: {scenario}: {plan.robot.name} ({plan.mass:g} kg) on '
                  f'{plan.sc.road}, start {plan.start_w.round(3).tolist()}, goal '
                  f'{plan.goal_w.round(3).tolist()}; bag {plan.bag}; '
                  f'ROS_DOMAIN_ID={plan.domain_id}', file=sys.stderr)
        status, reached_at = _drive(stack, plan, t_goal, duration, hold_time, progress)
        final = stack.final_state(plan.goal_odom)
    finally:
        stack.close()
    if processes:
        from rmpc_controller.tools.stack.processes import process_report
        final['processes'] = process_report(stack)
    return _summarise(plan, status, reached_at, final, time.monotonic() - t_wall0)


#: the nodes of one robot of ``rmpc_demo`` (in its namespace)
ROBOT_NODES = ('rmpc_node', 'rmpc_can_bridge', 'rmpc_drive_sim', 'rmpc_record', 'rmpc_demo')
#: topics that every robot of a domain shares (told apart by the frame prefix, the node names)
SHARED_TOPICS = frozenset({'/tf', '/tf_static', '/diagnostics', '/parameter_events', '/rosout'})


def graph_isolation(node, namespaces: Sequence[str]) -> dict[str, dict[str, Any]]:
    """Per namespace: its nodes, and every topic they use outside it and outside the shared set.

    Read from the ROS graph as ``node`` (any node of the domain) sees it: each node's
    publishers and subscriptions. A robot isolated from the others has no foreign topic.
    """
    out = {}
    graph = node.get_node_names_and_namespaces()
    for ns in namespaces:
        nodes = sorted(name for name, n_ns in graph if n_ns == ns)
        foreign = set()
        for name in nodes:
            for get in (node.get_publisher_names_and_types_by_node,
                        node.get_subscriber_names_and_types_by_node):
                for topic, _ in get(name, ns):
                    if not topic.startswith(ns + '/') and topic not in SHARED_TOPICS:
                        foreign.add(topic)
        out[ns] = {'nodes': nodes, 'foreign_topics': sorted(foreign)}
    return out


def mirrored(pose: Sequence[float]) -> np.ndarray:
    """Return the second robot's start pose: the first one's mirrored in the x axis."""
    return np.array([pose[0], -pose[1], -pose[2]], float)


def run_robots(n: int, scenario: str = 'fig6', start: Sequence[float] | None = None,
               goal: Sequence[float] = (0.0, 0.0, 0.0), duration: float = 90.0,
               out: str | Path | None = None, seed: int = 0, progress: bool = True,
               config: str | Path | None = None, hold_time: float = HOLD_TIME,
               domain_id: int | None = None, excitation: str | None = None,
               processes: bool = False) -> dict[str, Any]:
    """Run ``n`` complete robots (rob1, rob2) at once in one DDS domain, each in its namespace.

    Robot k has the namespace ``/rob<k>``, its own robot file (``config/rob<k>.yaml``), its
    own CAN bus, frames ``rob<k>/odom`` and ``rob<k>/base_link``, its own bag in
    ``out/rob<k>/``, and its own goal: ``goal`` in its odometry frame from the scenario's
    start (rob2: the start mirrored in the x axis). Returns ``{'robots': {name: summary},
    'isolation': graph_isolation(...)}`` (also in ``out/summary.json``).
    """
    if not 1 <= n <= 2:
        raise ConfigError(f'--robots (={n}) must be 1 or 2 (the robot files rob1, rob2)')
    out = Path(out) if out else \
        Path('runs') / f'{scenario}_robots_{time.strftime("%Y%m%d_%H%M%S")}'
    if domain_id is None:
        domain_id = random_domain_id()
    data = scen.load(config)
    if scenario not in data['scenarios']:
        raise ConfigError(f'--scenario (={scenario!r}) must be one of '
                          f"{sorted(data['scenarios'])}")
    first = np.array(start if start is not None else data['scenarios'][scenario].start, float)
    plans = [make_plan(scenario, f'rob{k + 1}', first if k == 0 else mirrored(first), goal,
                   out / f'rob{k + 1}', seed + k, config, domain_id, excitation,
                   namespace=f'/rob{k + 1}') for k in range(n)]
    if processes:
        from rmpc_controller.tools.stack.processes import ProcStack
        stacks = [ProcStack(plan) for plan in plans]
    else:
        stacks = [ThreadStack(plan) for plan in plans]
    t_wall0 = time.monotonic()
    results: list[Any] = [None] * n
    try:
        for stack, plan in zip(stacks, plans):
            stack.build(plan)
        t_goals = [stack.send_goal(plan.goal_odom) for stack, plan in zip(stacks, plans)]
        if progress:
            print(f'rmpc_demo: {n} robots in ROS_DOMAIN_ID={domain_id}: ' + '; '.join(
                f'{p.namespace} start {p.start_w.round(3).tolist()} goal '
                f'{p.goal_w.round(3).tolist()}' for p in plans), file=sys.stderr)

        def drive(k: int) -> None:
            results[k] = _drive(stacks[k], plans[k], t_goals[k], duration, hold_time, False)
        threads = [threading.Thread(target=drive, args=(k,)) for k in range(n)]
        for th in threads:
            th.start()
        for th in threads:
            th.join()
        namespaces = [plan.namespace for plan in plans]
        wait_for(lambda: all(len(r['nodes']) >= len(ROBOT_NODES) for r in graph_isolation(
            stacks[0].node, namespaces).values()), 10.0, 'every node in the ROS graph')
        isolation = graph_isolation(stacks[0].node, namespaces)
        finals = [stack.final_state(plan.goal_odom) for stack, plan in zip(stacks, plans)]
    finally:
        for stack in stacks:
            stack.close()
    wall = time.monotonic() - t_wall0
    summaries = {}
    for stack, plan, (status, reached_at), final in zip(stacks, plans, results, finals):
        if processes:
            from rmpc_controller.tools.stack.processes import process_report
            final['processes'] = process_report(stack)
        summary = _summarise(plan, status, reached_at, final, wall)
        summary['namespace'] = plan.namespace
        summaries[plan.robot.name] = summary
    result = {'robots': summaries, 'isolation': isolation, 'ros_domain_id': domain_id,
              'wall_time_s': wall}
    (out / 'summary.json').write_text(json.dumps(result, indent=2) + '\n')
    return result


def _ok(summary: dict[str, Any]) -> bool:
    """Return the run's pass: the true pose within 0.1 m / 0.1 rad, processes clean."""
    ok = (summary['final_position_error_m'] <= 0.1 and summary['final_heading_error_rad'] <= 0.1)
    if 'processes' in summary:
        procs = summary['processes']
        ok = ok and not procs['tracebacks'] and all(c == 0 for c in procs['exit_codes'].values())
    return ok


def _summarise(plan: RunPlan, status: str, reached_at: float | None, final: dict[str, Any],
               wall: float) -> dict[str, Any]:
    """Summary of a run from its bag and the nodes' final state; writes the png and json."""
    from rmpc_controller.tools.plot import load_run, plot_run

    runlog = load_run(plan.bag)
    tr, od = runlog['truth'], runlog['odom']
    # the goal as recorded (the one the controller got); the plan's if the bag holds none (a
    # run that ended before the recorder saw it)
    g = runlog['goal'] if np.size(runlog['goal']) == 3 else plan.goal_odom
    e_true = pose_error(np.column_stack([tr['x'], tr['y'], tr['theta']]), g)
    e_odom = pose_error(np.column_stack([od['x'], od['y'], od['theta']]), g)
    keep_t, keep_o = tr['t'] >= 0, od['t'] >= 0
    dbg = runlog['debug']
    it = np.concatenate([dbg.get('iterations1', []), dbg.get('iterations2', [])])
    solve = (dbg['solve_time1'] + dbg['solve_time2']) if 'solve_time1' in dbg else np.zeros(0)
    cmd = runlog['cmd']
    sc, road = plan.sc, final.get('road', plan.road)
    true_final, odom_final = final['true_final'], final['odom_final']
    counters, base_status = final['counters'], final['bridge_status']
    summary = {
        'scenario': plan.scenario, 'robot': plan.robot.name, 'mass_kg': plan.mass,
        'road': sc.road, 'start': plan.start_w.tolist(), 'goal': plan.goal_w.tolist(),
        'excitation': plan.excitation['excitation'],
        'lambda': plan.excitation.get('lambda'), 'alpha': plan.excitation.get('alpha'),
        'status': status, 'seed': plan.seed, 'ros_domain_id': plan.domain_id,
        'goal_reached_time_s': reached_at,
        'settle_time_s': settle_time(tr['t'][keep_t], e_true[keep_t], TRUE_BOX),
        'settle_box_true': list(TRUE_BOX), 'settle_box_odom': list(SETTLE_BOX),
        'final_position_error_m': float(math.hypot(*true_final[:2])),
        'final_heading_error_rad': float(abs(true_final[2])),
        'settle_time_odom_s': settle_time(od['t'][keep_o], e_odom[keep_o]),
        'final_position_error_odom_m': float(math.hypot(*odom_final[:2])),
        'final_heading_error_odom_rad': float(abs(odom_final[2])),
        'odometry_drift_m': float(math.hypot(*(true_final[:2] - odom_final[:2]))),
        'max_abs_v': float(np.max(np.abs(cmd['v']))) if len(cmd['v']) else 0.0,
        'max_abs_omega': float(np.max(np.abs(cmd['omega']))) if len(cmd['omega']) else 0.0,
        'max_wheel_acceleration': road.max_wheel_acceleration,
        'motor_peak_acceleration': plan.peak_acc,
        'wheel_sliding_time_s': road.sliding_time,
        'max_slip_speed': road.max_slip_speed,
        'tick_time_ms_p50': final['tick_p50'] * 1e3, 'tick_time_ms_p99': final['tick_p99'] * 1e3,
        'solve_time_ms_p50': float(np.percentile(solve, 50) * 1e3) if len(solve) else None,
        'solve_time_ms_p99': float(np.percentile(solve, 99) * 1e3) if len(solve) else None,
        'pdnn_iterations_max': int(it.max()) if len(it) else 0,
        'pdnn_iterations_median': float(np.median(it)) if len(it) else 0.0,
        'controller': {k: counters[k] for k in ('ticks', 'fallbacks', 'not_converged',
                                                 'callback_errors', 'stale_ticks',
                                                 'rejected_odom', 'goals_reached')},
        'can_frames': dict(base_status['counters'], drives=final['drives']),
        'sync_period_ms': base_status.get('sync_period_ms'),
        'faults': {'bridge': base_status['faults'], 'drive_emcy_sent': final['sim_emcy']},
        'bag': str(plan.bag), 'bag_message_counts': runlog['counts'],
        'wall_time_s': wall,
    }
    if 'processes' in final:
        summary['processes'] = final['processes']
    png = plan.out / f'{plan.scenario}.png'
    exc = plan.excitation
    how = (f'clock excitation λ={exc["lambda"]}, α={exc["alpha"]}' if 'lambda' in exc else
           f'{exc["excitation"]} excitation')
    plot_run(runlog, png, f'{plan.scenario}: {plan.robot.name} ({plan.mass:g} kg) on {sc.road}, '
             f'full stack (controller + CAN bridge + simulated drives), {how}; true pose '
             'settled (0.1 m, 0.1 rad) at '
             + (f'{summary["settle_time_s"]:.1f} s' if summary['settle_time_s'] is not None
                else 'never'))
    summary['png'] = str(png)
    (plan.out / 'summary.json').write_text(json.dumps(summary, indent=2) + '\n')
    return summary


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``rmpc_demo``."""
    p = argparse.ArgumentParser(prog='rmpc_demo', description=__doc__.splitlines()[0])
    p.add_argument('--scenario', default='fig6', help='fig6|fig7|fig8|fig9 (scenarios.yaml)')
    p.add_argument('--robot', choices=('rob1', 'rob2'), help="default: the scenario's")
    p.add_argument('--start', nargs=3, type=float, metavar=('X', 'Y', 'THETA'))
    p.add_argument('--goal', nargs=3, type=float, metavar=('X', 'Y', 'THETA'),
                   default=(0.0, 0.0, 0.0))
    p.add_argument('--duration', type=float, default=90.0,
                   help='longest run after the goal is sent [s]')
    p.add_argument('--out', metavar='DIR', help='default: runs/<scenario>_<date>_<time>')
    p.add_argument('--seed', type=int, default=0, help='seed of the road roughness')
    p.add_argument('--config', help='path of scenarios.yaml')
    p.add_argument('--quiet', action='store_true', help='no progress lines')
    p.add_argument('--domain-id', type=int,
                   help='DDS domain (default: random in 1..100, or in the range LO-HI of the '
                        'environment variable RMPC_DOMAIN_IDS)')
    p.add_argument('--processes', action='store_true',
                   help='every node its own OS process (console scripts, python-can-remote '
                        'bus on 127.0.0.1), as on the robot')
    p.add_argument('--robots', type=int, default=1, choices=(1, 2),
                   help='2: rob1 and rob2 at once, each in its namespace (/rob1, /rob2) with its '
                        'own robot file, CAN bus, frames, bag and goal, in one DDS domain')
    p.add_argument('--excitation', choices=('clock', 'paper'),
                   help="default: the robot file's controller as shipped; 'clock': its clock "
                        "excitation (its lambda, alpha); 'paper': the clock excitation with the "
                        "scenario's paper lambda, alpha")
    a = p.parse_args(argv)
    if a.domain_id is not None and not 0 <= a.domain_id <= 232:
        p.error(f'--domain-id (={a.domain_id}) must be in [0, 232]')
    if not math.isfinite(a.duration) or not 0 < a.duration <= 3600:
        p.error(f'--duration (={a.duration}) must be in (0, 3600] s')
    from rmpc_controller.tools.stack.launch import interrupt_on_sigterm
    interrupt_on_sigterm()
    if a.robots > 1 and a.robot:
        p.error('--robot is for one robot; --robots 2 runs rob1 and rob2')
    try:
        if a.robots > 1:
            result = run_robots(a.robots, a.scenario, a.start, a.goal, a.duration, a.out,
                                a.seed, not a.quiet, a.config, domain_id=a.domain_id,
                                excitation=a.excitation, processes=a.processes)
            summaries = list(result['robots'].values())
        else:
            result = run(a.scenario, a.robot, a.start, a.goal, a.duration, a.out, a.seed,
                         not a.quiet, a.config, domain_id=a.domain_id, excitation=a.excitation,
                         processes=a.processes)
            summaries = [result]
    except (ConfigError, FileExistsError, TimeoutError, RuntimeError) as e:
        print(f'rmpc_demo: error: {e}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print('rmpc_demo: interrupted; the nodes were stopped', file=sys.stderr)
        return 130
    print(json.dumps(result, indent=2))
    ok = all(_ok(summary) for summary in summaries)
    if 'isolation' in result:
        ok = ok and not any(r['foreign_topics'] for r in result['isolation'].values())
    for summary in summaries:
        print(f"rmpc_demo: {summary.get('namespace', '')} {summary['status']}; true final error "
              f"{summary['final_position_error_m']:.3f} m, "
              f"{summary['final_heading_error_rad']:.3f} rad; wrote {summary['png']}, "
              f"{Path(summary['png']).parent / 'summary.json'}, {summary['bag']}",
              file=sys.stderr)
    return 0 if ok else 1


if __name__ == '__main__':
    sys.exit(main())
