"""rmpc_sim: closed-loop simulation of the RMPC core alone (no ROS), faster than real time.

The plant is the exact unicycle integrated over each period with the command held, after the
paper's curvature-preserving saturation at the robot's v_max, omega_max.  Optionally a
uniform disturbance |d| <= d_max is added to the chained coordinates each tick.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
import json
import math
from pathlib import Path
import sys
import time
from typing import Any, Sequence

import numpy as np

from rmpc_controller.core.baseline import polar_law
from rmpc_controller.core.chained import from_chained, pose_error, to_chained, wrap_angle
from rmpc_controller.core.config import ConfigError, ControllerConfig, paper_config
from rmpc_controller.core.kinematics import integrate_unicycle, saturate_curvature
from rmpc_controller.core.metrics import hold_fractions, position_arrivals, settle_times
from rmpc_controller.core.rmpc import PLAN_TOL, RMPC
from rmpc_controller.core.robot import RobotConfig, VelocityLimits
from rmpc_controller.tools import scenarios as scen

#: what ``--baseline`` may run instead of the RMPC (None: the RMPC)
BASELINES = (None, 'polar')
#: ``--excitation``: the robot file's (error), its clock excitation, the paper's lambda/alpha
EXCITATIONS = ('error', 'clock', 'paper')


def simulate(config: ControllerConfig, starts: np.ndarray, *, duration: float = 60.0,
             v_max: float | None = None, omega_max: float | None = None,
             disturbance: str = 'none',
             seed: int = 0, keep_history: bool = True, noise: float | None = None,
             baseline: str | None = None) -> dict[str, Any]:
    """Run ``len(starts)`` closed loops in lockstep (goal at the origin, heading 0).

    Parameters
    ----------
    config : ControllerConfig
        Controller parameters (with a baseline: only its period and state bounds are used).
    starts : ndarray, shape (K, 3)
        Start poses (x, y, theta) [m, m, rad].
    duration : float
        Simulated time [s].
    v_max, omega_max : float, optional
        Saturation of the command [m/s, rad/s] (default: those of
        :class:`~rmpc_controller.core.robot.VelocityLimits`).
    disturbance : {'none', 'uniform'}
        Additive disturbance on the chained coordinates (x1, xi1, xi2) each tick, uniform in
        [-D, D] independently per coordinate, run and tick.
    seed : int
        Seed of the disturbance.
    noise : float, optional
        The bound D of the disturbance on all three coordinates; default: the controller's
        d1_max (x1) and d2_max (xi1, xi2). Either way the controller keeps its own bounds.
    baseline : {None, 'polar'}
        None: the RMPC; 'polar': the polar-coordinate law of
        :func:`~rmpc_controller.core.baseline.polar_law` instead (same plant, saturation,
        noise draws).

    Returns
    -------
    dict
        'poses' (ticks+1, K, 3), 'records' (the RMPC ticks' ``TickRecord``), 'v_applied' and
        'omega_applied' (ticks, K: the saturated commands the plant got; both only with
        ``keep_history``), 'noise' (the bound on (x1, xi1, xi2), None without disturbance)
        and per-run metrics.
    """
    starts = np.asarray(starts, float).reshape(-1, 3)
    if not np.all(np.isfinite(starts)):
        raise ValueError(f'start poses must be finite, got {starts.tolist()}')
    box = VelocityLimits()
    v_max = box.v_max if v_max is None else v_max
    omega_max = box.omega_max if omega_max is None else omega_max
    if disturbance not in ('none', 'uniform'):
        raise ValueError(f"disturbance (={disturbance!r}) must be 'none' or 'uniform'")
    if baseline not in BASELINES:
        raise ValueError(f'baseline (={baseline!r}) must be one of {BASELINES}')
    if noise is not None and not (math.isfinite(noise) and 0.0 <= noise <= 10.0):
        raise ValueError(f'noise (={noise}) must be in [0, 10]')
    k = starts.shape[0]
    ctrl = RMPC(config, batch=k) if baseline is None else None
    goal = np.zeros(3)
    if ctrl is not None:
        ctrl.reset(pose_error(starts, goal))
    rng = np.random.default_rng(seed)
    ticks = int(round(duration / config.period))
    pose = starts.copy()
    poses = [pose.copy()]
    records = []
    applied: list[tuple[np.ndarray, np.ndarray]] = []
    stats = {'plan_violations': np.zeros(k, int), 'state_violations': np.zeros(k, int),
             'not_converged': np.zeros(k, int), 'fallbacks': np.zeros(k, int),
             'it_max': np.zeros(k, int), 'max_v': np.zeros(k), 'max_w': np.zeros(k)}
    dmax = (np.full(3, float(noise)) if noise is not None else
            np.array([config.d1_max, config.d2_max, config.d2_max]))
    tick_times = []
    for _ in range(ticks):
        err = pose_error(pose, goal)
        if ctrl is None:
            t0 = time.perf_counter()
            v, w = polar_law(err)
            tick_times.append(time.perf_counter() - t0)
        else:
            rec = ctrl.step(err)
            tick_times.append(rec.tick_time)
            v, w = rec.v, rec.omega
        v, w = saturate_curvature(v, w, v_max, omega_max)
        v, w = np.atleast_1d(v), np.atleast_1d(w)
        pose = np.atleast_2d(integrate_unicycle(pose, v, w, config.period))
        if disturbance == 'uniform':
            chi = to_chained(pose_error(pose, goal)) + rng.uniform(-dmax, dmax, (k, 3))
            pose = np.atleast_2d(from_chained(chi))
            pose[:, 2] = wrap_angle(pose[:, 2])
        chi = to_chained(pose_error(pose, goal))
        out = ((np.abs(chi[:, 0]) > config.x1_max + PLAN_TOL) |
               (np.abs(chi[:, 1:]) > config.xi_max + PLAN_TOL).any(axis=1))
        stats['state_violations'] += out
        if ctrl is not None:
            s1, s2 = rec.sub1, rec.sub2
            bad_plan = (s1.violation > PLAN_TOL) | (s2.violation > PLAN_TOL)
            stats['plan_violations'] += bad_plan
            stats['not_converged'] += (~s1.converged).astype(int) + (~s2.converged)
            stats['fallbacks'] += s1.fallback.astype(int) + s2.fallback
            stats['it_max'] = np.maximum(stats['it_max'],
                                         np.maximum(s1.iterations, s2.iterations))
        stats['max_v'] = np.maximum(stats['max_v'], np.abs(v))
        stats['max_w'] = np.maximum(stats['max_w'], np.abs(w))
        poses.append(pose.copy())
        if keep_history:
            if ctrl is not None:
                records.append(rec)
            applied.append((v, w))
    poses = np.array(poses)
    err = pose_error(poses, goal)
    dist = np.hypot(err[..., 0], err[..., 1])
    yaw = np.abs(err[..., 2])
    times = config.period * np.arange(ticks + 1)
    settle = settle_times(times, dist, yaw)
    tt = np.array(tick_times)
    v_applied = np.array([a[0] for a in applied]).reshape(-1, k)
    omega_applied = np.array([a[1] for a in applied]).reshape(-1, k)
    return {'poses': poses, 'records': records, 'v_applied': v_applied,
            'omega_applied': omega_applied, 'settle': settle, 'dist': dist[-1],
            'arrival': position_arrivals(times, dist, yaw),
            'yaw': yaw[-1], 'stats': stats,
            'qp_solves': 2 * ticks * k if ctrl is not None else 0,
            'tick_time': tt, 'times': times, 'hold': hold_fractions(dist, yaw),
            'noise': dmax.tolist() if disturbance == 'uniform' else None,
            'controller': baseline or 'rmpc'}


def summary_one(res: dict[str, Any]) -> dict[str, Any]:
    """JSON summary of a single run."""
    st = res['stats']
    it = np.concatenate([np.r_[r.sub1.iterations, r.sub2.iterations]
                         for r in res['records']]) if res['records'] else np.zeros(1)
    return {
        'settle_time_s': res['settle'][0],
        'final_position_error_m': float(res['dist'][0]),
        'final_heading_error_rad': float(res['yaw'][0]),
        'max_abs_v': float(st['max_v'][0]),
        'max_abs_omega': float(st['max_w'][0]),
        'constraint_violations': int(st['plan_violations'][0] + st['state_violations'][0]),
        'state_constraint_violations': int(st['state_violations'][0]),
        'plan_constraint_violations': int(st['plan_violations'][0]),
        'qp_solves': int(res['qp_solves']),
        'pdnn_iterations_max': int(st['it_max'][0]),
        'pdnn_iterations_median': float(np.median(it)),
        'pdnn_not_converged': int(st['not_converged'][0]),
        'fallbacks': int(st['fallbacks'][0]),
        'tick_time_ms_p50': float(np.percentile(res['tick_time'], 50) * 1e3),
        'tick_time_ms_p99': float(np.percentile(res['tick_time'], 99) * 1e3),
        **res['hold'],
    }


def summary_many(res: dict[str, Any]) -> dict[str, Any]:
    """JSON summary of a Monte-Carlo batch."""
    st = res['stats']
    settled = [s for s in res['settle'] if s is not None]
    n = len(res['settle'])
    return {
        'runs': n,
        'settled_fraction': len(settled) / n,
        'settle_time_s_median': float(np.median(settled)) if settled else None,
        'settle_time_s_p90': float(np.percentile(settled, 90)) if settled else None,
        'settle_time_s_max': float(np.max(settled)) if settled else None,
        'final_position_error_m_median': float(np.median(res['dist'])),
        'final_position_error_m_p90': float(np.percentile(res['dist'], 90)),
        'final_position_error_m_max': float(np.max(res['dist'])),
        'ended_within_0.1m_fraction': float(np.mean(res['dist'] <= 0.1)),
        'constraint_violations': int(st['plan_violations'].sum() + st['state_violations'].sum()),
        'state_constraint_violations': int(st['state_violations'].sum()),
        'plan_constraint_violations': int(st['plan_violations'].sum()),
        'qp_solves': int(res['qp_solves']),
        'pdnn_iterations_max': int(st['it_max'].max()),
        'pdnn_not_converged': int(st['not_converged'].sum()),
        'fallbacks': int(st['fallbacks'].sum()),
        'batched_tick_time_ms_median': float(np.median(res['tick_time']) * 1e3),
        **res['hold'],
        **arrival_stats(res['settle'], res['arrival']),
    }


def arrival_stats(settle: list[float | None],
                  arrival: list[tuple[float, float] | None]) -> dict[str, Any]:
    """Where the settle time goes (median, p90, max over the runs that got there).

    ``position_time_s``: the first time within the settle box's radius
    (:func:`~rmpc_controller.core.metrics.position_arrivals`); ``heading_error_at_position_rad``:
    the |heading error| then; ``after_position_s``: the settle time after it (the final turn).
    """
    got = [a for a in arrival if a is not None]
    after = [s - a[0] for s, a in zip(settle, arrival) if s is not None and a is not None]
    return {'position_time_s': _stats([a[0] for a in got]),
            'heading_error_at_position_rad': _stats([a[1] for a in got]),
            'after_position_s': _stats(after)}


def plot(res: dict[str, Any], path: str, title: str) -> None:
    """Panels like the paper's Figs 6-9: trajectory, states, inputs, increments, solver."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    recs = res['records']
    t = np.array([r.t for r in recs])

    def col(value):   # robot 0's value per tick
        return np.array([value(r)[0] for r in recs])

    poses = res['poses'][:, 0]
    fig, ax = plt.subplots(2, 3, figsize=(15, 8.5))
    a = ax[0, 0]
    a.plot(poses[:, 0], poses[:, 1], 'b-')
    step = max(1, len(poses) // 25)
    a.quiver(poses[::step, 0], poses[::step, 1], np.cos(poses[::step, 2]),
             np.sin(poses[::step, 2]), angles='xy', scale=25, width=0.004, color='gray')
    a.plot(poses[0, 0], poses[0, 1], 'go', label='start')
    a.plot(0, 0, 'r*', ms=12, label='goal')
    a.set_xlabel('x [m]')
    a.set_ylabel('y [m]')
    a.set_title('trajectory')
    a.axis('equal')
    a.legend()
    a = ax[0, 1]
    a.plot(t, col(lambda r: r.x1), label='x1 = θ [rad]')
    a.plot(t, col(lambda r: r.xi1), label='ξ1 [m]')
    a.plot(t, col(lambda r: r.xi2), label='ξ2 [m]')
    a.set_title('chained states')
    a.legend()
    a = ax[0, 2]
    a.plot(t, res['omega_applied'][:, 0], label='ω [rad/s]')
    a.plot(t, res['v_applied'][:, 0], label='v [m/s]')
    a.set_title('inputs (applied)')
    a.legend()
    a = ax[1, 0]
    a.plot(t, col(lambda r: r.du1), label='Δu1')
    a.plot(t, col(lambda r: r.du2), label='Δu2')
    a.set_title('optimal input increments')
    a.legend()
    a = ax[1, 1]
    a.plot(t, col(lambda r: r.u1), label='u1 = u1* + λe^{-αt}')
    a.plot(t, col(lambda r: r.excitation), '--', label='λe^{-αt}')
    a.plot(t, col(lambda r: r.u2), label='u2')
    a.set_title('chained inputs')
    a.legend()
    a = ax[1, 2]
    a.semilogy(t, np.maximum(col(lambda r: r.sub1.iterations), 1), label='iterations, sub. 1')
    a.semilogy(t, np.maximum(col(lambda r: r.sub2.iterations), 1), label='iterations, sub. 2')
    a2 = a.twinx()
    a2.plot(t, 1e3 * np.array([r.sub1.solve_time + r.sub2.solve_time for r in recs]), 'k:',
            lw=0.8, label='solve time [ms]')
    a2.set_ylabel('solve time, both QPs [ms]')
    a.set_title('solver')
    a.legend(loc='upper right')
    for a in ax.flat[1:]:
        a.set_xlabel('t [s]')
        a.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    """Parse and check ``rmpc_sim``'s command line (argparse exits on an error)."""
    p = argparse.ArgumentParser(
        prog='rmpc_sim', description=__doc__.splitlines()[0],
        epilog="The controller's parameters are config/<robot>.yaml's rmpc_node section (the "
               "scenario's robot; random_starts.robot, rob1, for --random-starts), as rmpc_node "
               'and rmpc_demo run them.')
    p.add_argument('--scenario', default='fig6', help='fig6|fig7|fig8|fig9 (scenarios.yaml)')
    p.add_argument('--start', nargs=3, type=float, metavar=('X', 'Y', 'THETA'))
    p.add_argument('--excitation', choices=EXCITATIONS,
                   help="default: the robot file's (as shipped: error); 'error': the "
                        "error-driven excitation; 'clock': the paper's u1 = u1* + lambda "
                        "exp(-alpha t) with the robot file's lambda, alpha; 'paper': the clock "
                        "excitation with the scenario's lambda, alpha from the paper")
    p.add_argument('--lambda', dest='lam', type=float,
                   help='excitation gain lambda (acts on the clock excitation only)')
    p.add_argument('--alpha', type=float,
                   help='excitation decay alpha [1/s] (acts on the clock excitation only)')
    p.add_argument('--formulation', choices=('scaled', 'paper'), default='scaled',
                   help="'paper': the scheme exactly as written, with the scenario's paper "
                        'lambda, alpha (does not converge)')
    p.add_argument('--baseline', choices=('polar',),
                   help='run the polar-coordinate posture law (Aicardi et al. 1995; '
                        'core/baseline.py) instead of the RMPC, on the same starts, noise '
                        'and saturation')
    p.add_argument('--duration', type=float, default=60.0)
    p.add_argument('--solver', choices=('pdnn', 'osqp'), default='pdnn')
    p.add_argument('--robust', choices=('none', 'paper', 'tightened'), default='none')
    p.add_argument('--disturbance', choices=('none', 'uniform'),
                   help="'uniform': |d| <= D on x1, xi1, xi2 each tick (D: --noise, default "
                        "the controller's d1_max, d2_max); default none, uniform with --noise")
    p.add_argument('--noise', type=float, metavar='D',
                   help='bound D of the simulated disturbance (implies --disturbance uniform); '
                        "the controller's d1_max, d2_max (its robust bound) stay as configured")
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--random-starts', type=int, metavar='K',
                   help='K random starts (|x|, |y| <= --xy-max, any heading) in lockstep')
    p.add_argument('--xy-max', type=float, metavar='M',
                   help='half side of the square of --random-starts [m] (default: '
                        'random_starts.xy_max of scenarios.yaml)')
    p.add_argument('--runs', type=int, metavar='K',
                   help='K runs of the scenario in lockstep, each with its own disturbance '
                        'draws; prints the Monte-Carlo summary')
    p.add_argument('--set', action='append', default=[], metavar='KEY=VALUE',
                   help='override a controller parameter (repeatable), e.g. xi_max=3')
    p.add_argument('--config', help='path of scenarios.yaml')
    p.add_argument('--plot', metavar='FILE.png')
    p.add_argument('--json', action='store_true', help='print one JSON object')
    p.add_argument('--per-run', metavar='FILE.json',
                   help='with --random-starts: write every start, its settle time, its '
                        'minimum time (time_optimal_s) and its position arrival '
                        '(position_time_s, heading_error_at_position_rad) to FILE.json')
    a = p.parse_args(argv)
    if not math.isfinite(a.duration) or a.duration <= 0 or a.duration > 3600:
        p.error(f'--duration (={a.duration}) must be in (0, 3600] s')
    if a.random_starts is not None and not 1 <= a.random_starts <= 100000:
        p.error(f'--random-starts (={a.random_starts}) must be in [1, 100000]')
    if a.runs is not None and not 1 <= a.runs <= 100000:
        p.error(f'--runs (={a.runs}) must be in [1, 100000]')
    if a.per_run and a.random_starts is None:
        p.error('--per-run needs --random-starts')
    if a.runs is not None and a.random_starts is not None:
        p.error('--runs and --random-starts exclude each other')
    if a.xy_max is not None:
        if a.random_starts is None:
            p.error('--xy-max needs --random-starts')
        if not math.isfinite(a.xy_max) or not 0 < a.xy_max <= 1000:
            p.error(f'--xy-max (={a.xy_max}) must be in (0, 1000] m')
    if a.noise is not None:
        if not math.isfinite(a.noise) or not 0 <= a.noise <= 10:
            p.error(f'--noise (={a.noise}) must be in [0, 10]')
        if a.disturbance == 'none':
            p.error('--noise needs --disturbance uniform (implied when not given)')
        a.disturbance = 'uniform'
    if a.disturbance is None:
        a.disturbance = 'none'
    if a.baseline is not None and a.plot:
        p.error("--plot draws the RMPC's panels; not with --baseline")
    if a.excitation == 'paper' and a.random_starts is not None:
        p.error("--excitation paper needs a scenario (the paper's lambda, alpha are per "
                "experiment); --excitation clock for the robot file's")
    return a


def _overrides(items: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition('=')
        if not sep:
            raise ConfigError(f'--set {item!r} must be KEY=VALUE')
        val: Any = yaml_scalar(raw)
        out[key.strip()] = val
    return out


def yaml_scalar(raw: str) -> Any:
    """Parse one YAML scalar (numbers, true/false, strings)."""
    import yaml
    return yaml.safe_load(raw)


@dataclass(frozen=True)
class Setup:
    """What an ``rmpc_sim`` command line runs: controller, start poses, robot, excitation."""

    config: ControllerConfig
    starts: np.ndarray            # (K, 3) start poses [m, m, rad]
    robot: RobotConfig            # its v_max, omega_max saturate the command
    excitation: dict[str, float] | None   # clock excitation: 'lambda', 'alpha'; else None
    label: str                    # plot title
    many: bool                    # several runs: the Monte-Carlo summary
    baseline: str | None = None   # None: the RMPC; 'polar': the polar law
    xy_max: float | None = None   # half side of the square of random starts [m]


def setup(a: argparse.Namespace) -> Setup:
    """Build the run of parsed arguments (:func:`parse_args`); ConfigError if invalid.

    The controller's parameters: config/<robot>.yaml's rmpc_node section
    (:func:`~rmpc_controller.tools.scenarios.controller_params`); ``--formulation paper``:
    :func:`~rmpc_controller.core.config.paper_config` instead. Then the excitation of
    ``--excitation`` / ``--lambda`` / ``--alpha``, ``--solver``, ``--robust`` and ``--set``.
    """
    data = scen.load(a.config)
    paper_exc = xy = None
    if a.random_starts is not None:
        rs = data['random_starts']
        robot = rs['robot']
        rng = np.random.default_rng(a.seed)
        xy = rs['xy_max'] if a.xy_max is None else a.xy_max
        starts = np.c_[rng.uniform(-xy, xy, (a.random_starts, 2)),
                       rng.uniform(-math.pi, math.pi, a.random_starts)]
        label = f'{a.random_starts} random starts (|x|, |y| <= {xy:g} m)'
    else:
        if a.scenario not in data['scenarios']:
            raise ConfigError(f'--scenario (={a.scenario!r}) must be one of '
                              f"{sorted(data['scenarios'])}")
        sc = data['scenarios'][a.scenario]
        paper_exc = dict(sc.paper)
        robot = sc.robot
        starts = np.array([a.start if a.start else sc.start], float)
        if a.runs is not None:
            starts = np.repeat(starts, a.runs, axis=0)
        if not np.all(np.isfinite(starts)):
            raise ConfigError(f'--start (={starts[0].tolist()}) must be finite')
        label = f'{a.scenario} ({sc.robot.name}, {sc.road})'
    if a.formulation == 'paper':
        if paper_exc is None:
            raise ConfigError("--formulation paper needs a scenario (the paper's lambda, "
                              'alpha are per experiment)')
        opts = paper_config().to_dict()
        opts.update(excitation_lambda=paper_exc['lambda'], excitation_alpha=paper_exc['alpha'])
    else:
        opts = ControllerConfig.from_dict(scen.controller_params(robot.name)).to_dict()
        if a.excitation in ('error', 'clock'):
            opts['excitation'] = a.excitation
        elif a.excitation == 'paper':
            opts.update(excitation='clock', excitation_lambda=paper_exc['lambda'],
                        excitation_alpha=paper_exc['alpha'])
    if a.lam is not None:
        opts['excitation_lambda'] = a.lam
    if a.alpha is not None:
        opts['excitation_alpha'] = a.alpha
    opts.update(solver=a.solver, robust=a.robust)
    opts.update(_overrides(a.set))
    cfg = ControllerConfig.from_dict(opts)
    exc = ({'lambda': cfg.excitation_lambda, 'alpha': cfg.excitation_alpha}
           if cfg.excitation == 'clock' else None)
    many = a.random_starts is not None or a.runs is not None
    return Setup(cfg, starts, robot, exc, label, many, a.baseline, xy)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``rmpc_sim``."""
    a = parse_args(argv)
    try:
        run = setup(a)
    except (ConfigError, ValueError, FileNotFoundError) as e:
        print(f'rmpc_sim: error: {e}', file=sys.stderr)
        return 2
    exc, many, cfg = run.excitation, run.many, run.config
    if (a.lam is not None or a.alpha is not None) and exc is None and run.baseline is None:
        print('rmpc_sim: note: --lambda/--alpha act on the clock excitation only '
              '(--excitation clock|paper); this run uses excitation '
              f'{cfg.excitation!r}', file=sys.stderr)
    res = simulate(cfg, run.starts, duration=a.duration, v_max=run.robot.v_max,
                   omega_max=run.robot.omega_max, disturbance=a.disturbance, seed=a.seed,
                   keep_history=not many, noise=a.noise, baseline=run.baseline)
    out = summary_many(res) if many else summary_one(res)
    rmpc = run.baseline is None
    out.update({
        'controller': res['controller'],
        'scenario': None if a.random_starts is not None else a.scenario,
        'robot': run.robot.name,
        'formulation': a.formulation if rmpc else None,
        'excitation': cfg.excitation if rmpc else None,
        'lambda': exc['lambda'] if rmpc and exc else None,
        'alpha': exc['alpha'] if rmpc and exc else None,
        'solver': a.solver if rmpc else None, 'robust': a.robust if rmpc else None,
        'disturbance': a.disturbance, 'noise': res['noise'], 'seed': a.seed,
        'duration_s': a.duration})
    if a.random_starts is not None:
        out['xy_max'] = run.xy_max
        out.update(time_optimal(run, res['settle'], a.per_run, res['arrival']))
    if a.plot and not many:
        how = (f'λ={exc["lambda"]}, α={exc["alpha"]}' if exc else
               f'excitation {cfg.excitation}')
        plot(res, a.plot, f'{run.label}: {how}, {a.formulation} formulation, solver '
                          f'{a.solver}, robust {a.robust}')
    print_result(out, a.json)
    return 0


def _stats(values: list[float]) -> dict[str, float] | None:
    if not values:
        return None
    return {'median': float(np.median(values)), 'p90': float(np.percentile(values, 90)),
            'max': float(np.max(values))}


def time_optimal(run: Setup, settle: list[float | None], per_run: str | None,
                 arrival: list[tuple[float, float] | None]) -> dict[str, Any]:
    """Return the minimum times of the starts (``tools/time_optimal.py``) and the ratios.

    ``time_optimal_s`` and ``settle_over_time_optimal`` (over the settled starts): median, p90
    and max; None without OMPL (the bench extra), with a note. ``per_run``: a file for every
    start's settle time, minimum time and ratio, and its position arrival (``arrival``, of
    :func:`~rmpc_controller.core.metrics.position_arrivals`: ``position_time_s``,
    ``heading_error_at_position_rad``).
    """
    from rmpc_controller.tools.time_optimal import TimeOptimal
    try:
        yardstick = TimeOptimal(run.robot.v_max, run.robot.omega_max)
    except ImportError as e:
        print(f'rmpc_sim: note: {e}; time_optimal_s left out', file=sys.stderr)
        return {'time_optimal_s': None, 'settle_over_time_optimal': None}
    best = [yardstick.set_time(s) for s in run.starts]
    ratios = [t / b for t, b in zip(settle, best) if t is not None and b > 0]
    if per_run:
        rows = [{'start': [float(x) for x in s], 'settle_time_s': t, 'time_optimal_s': b,
                 'settle_over_time_optimal': None if t is None or b <= 0 else t / b,
                 'position_time_s': None if a is None else a[0],
                 'heading_error_at_position_rad': None if a is None else a[1]}
                for s, t, b, a in zip(run.starts, settle, best, arrival)]
        Path(per_run).write_text(json.dumps(rows, indent=1) + '\n')
    return {'time_optimal_s': _stats(best), 'settle_over_time_optimal': _stats(ratios)}


def print_result(out: dict[str, Any], as_json: bool) -> None:
    """Print a result: one JSON object, or one ``key: value`` line per entry."""
    if as_json:
        print(json.dumps(out))
    else:
        for key, val in out.items():
            print(f'{key}: {val}')


if __name__ == '__main__':
    sys.exit(main())
