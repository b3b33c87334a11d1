"""The fault matrix's ``/clock`` rows: simulated time going backwards under ``use_sim_time``.

The process stack runs on the wall clock, so these rows run ``rmpc_node`` with the robot's
parameter file (``config/<robot>.yaml``) against the unicycle simulator on ``/clock``, in
lockstep (:class:`~rmpc_controller.ros.lockstep.Lockstep`: one process, real DDS), from fig6's
start to the origin:

* ``clock_backwards_bag_loop``: ``/clock`` jumps back 10 s, as a bag replayed in a loop does
  (the clock idles IDLE_BEFORE s before the goal, so that it stays positive); the robot stays
  where it is;
* ``clock_reset_simulator_restart``: ``/clock`` goes back to 0 and the simulated robot back
  to its start pose, as a restarted simulator does.

Pass: the controller commands a stop (a zero Twist, within one wall-clock tick of the jump),
drops the goal (``clock reset``), never crashes, and reaches a goal sent afterwards on the
new clock. The fields are the fault matrix's; times are wall-clock seconds; the unicycle has
no inertia, so its standstill is when it got the zero command; there is no CAN bus and no
bag (``bag_readable`` is None).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

#: (name, seconds /clock goes back (None: to 0), the simulator back to its start)
CLOCK_ROWS = (('clock_backwards_bag_loop', 10.0, False),
              ('clock_reset_simulator_restart', None, True))
DRIVE_BEFORE = 3.0   # [s] of simulated time driving before the jump
IDLE_BEFORE = 10.0   # [s] of simulated time before the goal


def _zero(cmd) -> bool:
    return cmd.linear.x == 0.0 and cmd.angular.z == 0.0


def _wait_zero_command(ls, n_before: int, t0: float, limit: float = 2.0) -> float | None:
    """Return the wall time [s] from ``t0`` to the next zero Twist (None: none in ``limit``).

    ``t0`` is ``time.monotonic``; the Twist is one of the probe's after index ``n_before``.
    """
    while time.monotonic() - t0 < limit:
        if any(_zero(c) for c in ls.cmds[n_before:]):
            return time.monotonic() - t0
        ls.spin(1)
    return None


def run_clock_row(name: str, duration: float = 60.0, robot: str = 'rob1') -> dict[str, Any]:
    """Run one ``/clock`` row; return the fault matrix's fields for it."""
    from rmpc_controller.ros.lockstep import Lockstep
    from rmpc_controller.tools import scenarios as scen
    back, restart = next((b, r) for n, b, r in CLOCK_ROWS if n == name)
    start = tuple(scen.load()['scenarios']['fig6'].start)
    notes: list[str] = []
    res: dict[str, Any] = {'name': name, 'time_to_zero_command_s': None,
                           'time_to_standstill_s': None, 'limit_s': None,
                           'recovered': False, 'goal_reached': False, 'bag_readable': None,
                           'passed': False, 'reaction': '', 'crashed': {}, 'notes': notes,
                           'sync_period_ms': {}, 'late_cycles': None}
    ls = Lockstep(start=start, params_file=scen.config_dir() / f'{robot}.yaml')
    try:
        period = ls.ctrl.cfg.period
        res['limit_s'] = period
        ls.run(IDLE_BEFORE)
        ls.send_goal(0.0, 0.0, 0.0)
        ls.run(DRIVE_BEFORE)
        moving = bool(ls.cmds) and not _zero(ls.cmds[-1])
        if not moving:
            notes.append('the robot was not driving when the clock jumped')
        n = len(ls.cmds)
        if restart:
            ls.sim.pose = np.array(start, float)
        t_fault = time.monotonic()
        ls.rewind(ls.t if back is None else back)
        tz = _wait_zero_command(ls, n, t_fault)
        res['time_to_zero_command_s'] = res['time_to_standstill_s'] = tz
        ls.spin(20)
        ctrl = ls.ctrl
        res['reaction'] = f'{ctrl.state}; clock_jumps {ctrl.counters["clock_jumps"]}'
        if ctrl.state != 'clock reset' or ctrl.goal is not None:
            notes.append(f'after the jump: state {ctrl.state!r}, goal {ctrl.goal}')
        ls.send_goal(0.0, 0.0, 0.0)
        reached = ls.run(duration, until=lambda: ctrl.state == 'goal reached')
        res['recovered'] = res['goal_reached'] = bool(reached)
        err = ls.sim.pose
        res['true_final'] = [round(math.hypot(err[0], err[1]), 3), round(abs(err[2]), 3)]
        res['counters'] = {k: ctrl.counters[k] for k in ('clock_jumps', 'odometry_jumps',
                                                           'callback_errors', 'rejected_odom_old')}
        res['tick_period_ms'] = {}   # lockstep ticks as fast as the machine allows
        if ctrl.counters['callback_errors']:
            res['crashed'] = {'rmpc_node': f"{ctrl.counters['callback_errors']} callback errors"}
    except Exception as e:  # noqa: BLE001 - a row that cannot run fails, the others go on
        notes.append(f'{type(e).__name__}: {e}')
    finally:
        ls.close()
    tz = res['time_to_zero_command_s']
    res['passed'] = (not notes and not res['crashed'] and res['goal_reached']
                     and tz is not None and tz <= res['limit_s'])
    return res
