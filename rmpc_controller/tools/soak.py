"""``rmpc_faults --soak MINUTES``: the process stack for a long run, a new goal every 20 s.

The stack of the fault matrix (``rmpc_demo --processes``: simulated drives, CAN bridge,
controller, recorder, each its own process, with ``config/<robot>.yaml``) runs for MINUTES.
Every ``goal_period`` seconds the soak sends a new random goal (seeded; within 1 m of the
scenario's goal, any heading) and checks that the controller reported the previous one
reached. Measured, as :func:`run_soak` returns it:

* ``nodes``: each process's resident memory (``VmRSS`` of ``/proc``, every 10 s) at the first
  goal and at the end, and its least-squares slope [MB per 10 min] after the first window
  (the first window holds the warm-up: the solver's first calls, the allocator's arenas);
* ``windows``: per 5-minute window, the controller's tick period p50 / p99 / max (the
  controller's own statistics of the window's 3000 ticks, read from the ``/diagnostics``
  message at ``tick_count`` k * 3000) and the SYNC period p50 / p99 / max on the bus (the CAN
  server's timestamps of every SYNC frame);
* ``faults``: every bridge fault, drive EMCY, controller error state (stale, error, stalled,
  odometry jump, clock reset) and crashed process;
* ``goals``: sent, reached, and the time each took (to the next 1 Hz diagnostics);
* ``bag``: per recorded topic, the messages a subscriber of this process received (raw, QoS
  depth 1000) against the messages in the bag, counted from the same message on (the first
  this process received after the first goal: from then on the recorder had subscribed to
  every topic; the publishers stop before the recorder does), with a sum of their hashes.

``passed``: every goal reached, no fault, every node's slope below 1 MB per 10 min, the last
window's tick and SYNC p99 within 20 % of the first's, no message missing from the bag.
"""

from __future__ import annotations

import hashlib
from itertools import zip_longest
import math
from pathlib import Path
import threading
import time
from typing import Any

import numpy as np

WINDOW_S = 300.0          # [s] a window of the statistics (the controller's TICK_WINDOW ticks)
RSS_EVERY = 10.0          # [s] between memory samples
SLOPE_LIMIT = 1.0         # [MB per 10 min]
P99_DRIFT = 0.2           # the last window's p99 within this fraction of the first's
GOAL_BOX = 1.0            # [m] goals within this of the scenario's goal, in x and y
BAD_STATES = ('stale', 'error', 'stalled', 'odometry jump', 'clock reset')
_MASK = (1 << 64) - 1


def _digest(data: bytes) -> int:
    return int.from_bytes(hashlib.blake2b(data, digest_size=8).digest(), 'little')


class _Tally:
    """Messages of one topic from an anchor on: count and a sum of their hashes."""

    def __init__(self) -> None:
        self.armed = False
        self.anchor: bytes | None = None
        self.count = 0
        self.hash_sum = 0

    def add(self, data: bytes) -> None:
        if not self.armed:
            return
        if self.anchor is None:
            self.anchor = bytes(data)
        self.count += 1
        self.hash_sum = (self.hash_sum + _digest(data)) & _MASK


def rss_mb(pid: int) -> float:
    """Resident memory of a process [MB] (``VmRSS``); nan once it is gone."""
    try:
        for line in Path(f'/proc/{pid}/status').read_text().splitlines():
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024.0
    except (OSError, ValueError):
        pass
    return math.nan


def slope_mb_per_10min(samples: list[tuple[float, float]], after: float) -> float | None:
    """Least-squares slope of (t [s], MB) samples with t >= after, in MB per 10 min."""
    pts = np.array([(t, m) for t, m in samples if t >= after and math.isfinite(m)])
    if len(pts) < 3:
        return None
    return float(np.polyfit(pts[:, 0], pts[:, 1], 1)[0] * 600.0)


def period_stats_ms(times: list[float]) -> dict[str, float | None]:
    """p50 / p99 / max [ms] of the periods between sorted frame times [s]."""
    t = np.sort(np.asarray(times, float))
    if len(t) < 2:
        return {'p50': None, 'p99': None, 'max': None}
    d = np.diff(t) * 1e3
    return {'p50': round(float(np.percentile(d, 50)), 3),
            'p99': round(float(np.percentile(d, 99)), 3), 'max': round(float(d.max()), 3)}


def bag_tallies(bag: Path, anchors: dict[str, bytes | None]) -> dict[str, dict[str, int]]:
    """Per topic of ``anchors``: messages in the bag from the anchor's first occurrence on."""
    from rmpc_controller.io.bagio import open_any
    out = {t: {'count': 0, 'hash_sum': 0, 'anchor_found': False} for t in anchors}
    reader = open_any(bag)
    try:
        for conn, _, data in reader.messages():
            t = out.get(conn.topic)
            if t is None:
                continue
            if not t['anchor_found']:
                if anchors[conn.topic] is None or bytes(data) != anchors[conn.topic]:
                    continue
                t['anchor_found'] = True
            t['count'] += 1
            t['hash_sum'] = (t['hash_sum'] + _digest(bytes(data))) & _MASK
    finally:
        reader.close()
    return out


class _Monitor:
    """What the soak watches while it runs: memory, windows, faults (its own thread)."""

    def __init__(self, stack, sniff, t0: float) -> None:
        self.stack, self.sniff, self.t0 = stack, sniff, t0
        self.rss: dict[str, list[tuple[float, float]]] = {}
        self.faults: list[dict[str, Any]] = []
        self._seen_faults: set[str] = set()
        self.tick_windows: list[dict[str, Any]] = []
        self.sync_windows: list[dict[str, Any]] = []
        self._sync_from = time.time()
        self._stop = threading.Event()
        self._th = threading.Thread(target=self._run, daemon=True, name='soak monitor')

    def pids(self) -> dict[str, int]:
        procs = {k: p.pid for k, p in self.stack.procs.items()}
        procs['can_server'] = self.stack.server.proc.pid
        return procs

    def start(self) -> None:
        self._th.start()

    def _run(self) -> None:
        next_rss = 0.0
        next_sync = WINDOW_S
        while not self._stop.wait(0.2):
            now = time.time() - self.t0
            if now >= next_rss:
                for name, pid in self.pids().items():
                    self.rss.setdefault(name, []).append((now, rss_mb(pid)))
                next_rss += RSS_EVERY
            if now >= next_sync:
                self._close_sync_window(now)
                next_sync += WINDOW_S
            self._tick_window()
            self._check_faults(now)

    def _close_sync_window(self, now: float, partial: bool = False) -> None:
        times, self.sniff.periodic['sync'] = self.sniff.periodic['sync'], []
        for n in self.sniff.rpdo:   # not needed here; kept from growing
            self.sniff.rpdo[n] = []
        self.sync_windows.append({'end_s': round(now, 1), **period_stats_ms(times),
                                  **({'partial': True} if partial else {})})
        self.stack.watch.truths.clear()
        self.stack.watch.cmds.clear()

    def _tick_window(self) -> None:
        c = self.stack.watch.ctrl
        n = int(c.get('tick_count', '0') or 0)
        done = len(self.tick_windows)
        if n and n % 3000 == 0 and n // 3000 == done + 1:
            self.tick_windows.append({'ticks': n, 'end_s': round(time.time() - self.t0, 1),
                                      **{k: float(c.get(f'tick_period_ms_{k}', 'nan'))
                                         for k in ('p50', 'p99', 'max')}})

    def _note(self, key: str, now: float, what: str) -> None:
        if key not in self._seen_faults:
            self._seen_faults.add(key)
            self.faults.append({'at_s': round(now, 1), 'what': what})

    def _check_faults(self, now: float) -> None:
        stack = self.stack
        for f in stack.bridge.faults:
            self._note(f'bridge {f}', now, f'bridge fault: {f}')
        if stack.ctrl.state in BAD_STATES:
            self._note(f'ctrl {stack.ctrl.state} {int(now)}', now,
                       f'controller state: {stack.ctrl.state}')
        for t, node, code in list(self.sniff.emcy):
            self._note(f'emcy {t}', t - self.t0, f'EMCY 0x{code:04X} from node {node}')

    def stop(self) -> None:
        self._stop.set()
        self._th.join(2.0)
        now = time.time() - self.t0
        if len(self.sniff.periodic['sync']) > 1:
            self._close_sync_window(now, partial=True)


def _subscribe_raw(stack, topics: list[str]) -> dict[str, _Tally]:
    """Raw subscriptions of the watcher node to the recorded topics."""
    from rclpy.qos import QoSProfile

    from rmpc_controller.ros.recorder_node import message_class
    node = stack.node
    deadline = time.monotonic() + 10.0
    tallies: dict[str, _Tally] = {}
    while len(tallies) < len(topics) and time.monotonic() < deadline:
        types = dict(node.get_topic_names_and_types())
        for topic in topics:
            if topic in tallies or not types.get(topic):
                continue
            tally = tallies[topic] = _Tally()
            node.create_subscription(message_class(types[topic][0]), topic, tally.add,
                                     QoSProfile(depth=1000), raw=True)
        time.sleep(0.2)
    return tallies


def _random_goal(rng: np.random.Generator, centre: np.ndarray) -> np.ndarray:
    return np.array([centre[0] + rng.uniform(-GOAL_BOX, GOAL_BOX),
                     centre[1] + rng.uniform(-GOAL_BOX, GOAL_BOX), rng.uniform(-math.pi, math.pi)])


def _drive(stack, rng, centre, minutes: float, goal_period: float, t0: float) -> list[dict]:
    goals = []
    end = t0 + minutes * 60.0
    base = stack.ctrl.counters.get('goals_reached', 0)
    while time.time() < end:
        goal = _random_goal(rng, centre)
        t_goal = time.time()
        stack.send_goal(goal)
        want = base + len(goals) + 1
        took = None
        while time.time() < t_goal + goal_period + (1.2 if took is None else 0.0):
            if took is None and stack.ctrl.counters.get('goals_reached', 0) >= want:
                took = time.time() - t_goal
            if took is not None and time.time() >= t_goal + goal_period:
                break
            time.sleep(0.1)
        goals.append({'at_s': round(t_goal - t0, 1), 'goal': [round(float(g), 3) for g in goal],
                      'reached': took is not None,
                      'time_s': None if took is None else round(took, 1)})
        # a goal reached after its check (or never) does not count for the next one
        base = stack.ctrl.counters.get('goals_reached', 0) - len(goals)
    return goals


def _memory(mon: _Monitor, t_first: float) -> dict[str, dict[str, Any]]:
    out = {}
    for name, samples in mon.rss.items():
        live = [(t, m) for t, m in samples if math.isfinite(m)]
        if not live:
            continue
        start = next((m for t, m in live if t >= t_first), live[0][1])
        out[name] = {'rss_mb_start': round(start, 1), 'rss_mb_end': round(live[-1][1], 1),
                     'slope_mb_per_10min': _round(slope_mb_per_10min(live, t_first + WINDOW_S)),
                     'slope_whole_run_mb_per_10min': _round(slope_mb_per_10min(live, t_first))}
    return out


def _round(v: float | None, n: int = 3) -> float | None:
    return None if v is None else round(v, n)


def _drift(windows: list[dict[str, Any]]) -> float | None:
    if len(windows) < 2 or not windows[0].get('p99') or windows[-1].get('p99') is None:
        return None
    return round(windows[-1]['p99'] / windows[0]['p99'] - 1.0, 3)


def run_soak(minutes: float, out: Path, seed: int = 0, goal_period: float = 20.0,
             robot: str | None = None) -> dict[str, Any]:
    """Run the soak (see the module docstring); return its result."""
    from rmpc_controller.io.record_config import DEFAULT_TOPICS
    from rmpc_controller.tools.stack.plan import make_plan
    from rmpc_controller.tools.stack.probes import Sniffer
    from rmpc_controller.tools.stack.processes import SCRIPTS, ProcStack, tracebacks
    plan = make_plan('fig6', robot, None, (0.0, 0.0, 0.0), out, seed, None, None)
    stack = ProcStack(plan)
    sniff = mon = None
    tallies: dict[str, _Tally] = {}
    goals: list[dict[str, Any]] = []
    notes: list[str] = []
    try:
        stack.build(plan)
        sniff = Sniffer(stack.server, (int(plan.bridge_params['left_node_id']),
                                       int(plan.bridge_params['right_node_id'])),
                        int(plan.bridge_params.get('master_node_id', 127)))
        topics = [stack.topic(t) for t in DEFAULT_TOPICS]
        tallies = _subscribe_raw(stack, topics)
        t0 = time.time()
        mon = _Monitor(stack, sniff, t0)
        mon.start()
        time.sleep(1.0)
        for tally in tallies.values():
            tally.armed = True
        goals = _drive(stack, np.random.default_rng(seed), plan.goal_odom, minutes,
                       goal_period, t0)
    except Exception as e:  # noqa: BLE001 - reported, the stack still stopped
        notes.append(f'{type(e).__name__}: {e}')
    finally:
        if mon is not None:
            mon.stop()
        stack.close()
        if sniff is not None:
            sniff.close()
    crashed = {SCRIPTS[k]: c for k, c in stack.exit_codes.items() if c != 0}
    crashed.update({k: 'traceback' for k in tracebacks(stack)})
    bag = _bag_report(plan.bag, tallies, notes)
    memory = _memory(mon, 1.0) if mon else {}
    windows = [{'end_s': s.get('end_s'),
                'tick_period_ms': {k: t.get(k) for k in ('p50', 'p99', 'max')} if t else None,
                'sync_period_ms': {k: (s or {}).get(k) for k in ('p50', 'p99', 'max')}}
               for t, s in zip_longest(mon.tick_windows if mon else [],
                                       mon.sync_windows if mon else [])]
    faults = (mon.faults if mon else []) + [{'what': f'{k} exited {v}'}
                                            for k, v in crashed.items()]
    tick_drift = _drift(mon.tick_windows if mon else [])
    sync_drift = _drift([w for w in (mon.sync_windows if mon else []) if not w.get('partial')])
    checks = {
        'every_goal_reached': bool(goals) and all(g['reached'] for g in goals),
        'no_fault': not faults,
        'memory_slope_below_1mb_per_10min': bool(memory) and all(
            m['slope_mb_per_10min'] is not None and m['slope_mb_per_10min'] < SLOPE_LIMIT
            for m in memory.values()),
        'tick_p99_drift_within_20pct': tick_drift is not None and abs(tick_drift) <= P99_DRIFT,
        'sync_p99_drift_within_20pct': sync_drift is not None and abs(sync_drift) <= P99_DRIFT,
        'no_message_lost_from_bag': bool(bag) and all(b['lost'] == 0 for b in bag.values()),
    }
    reached = [g['time_s'] for g in goals if g['reached']]
    return {'minutes': minutes, 'goal_period_s': goal_period, 'seed': seed,
            'robot': plan.robot.name, 'out': str(out),
            'goals': {'sent': len(goals), 'reached': len(reached),
                      'time_s_p50': _round(float(np.median(reached)), 1) if reached else None,
                      'time_s_max': max(reached) if reached else None,
                      'missed': [g for g in goals if not g['reached']]},
            'nodes': memory, 'windows': windows, 'tick_p99_drift': tick_drift,
            'sync_p99_drift': sync_drift, 'faults': faults, 'bag': bag, 'notes': notes,
            'checks': checks, 'passed': all(checks.values()) and not notes}


def _bag_report(bag: Path, tallies: dict[str, _Tally], notes: list[str]) -> dict[str, Any]:
    if not tallies:
        return {}
    try:
        in_bag = bag_tallies(bag, {t: v.anchor for t, v in tallies.items()})
    except Exception as e:  # noqa: BLE001 - an unreadable bag is the finding
        notes.append(f'bag {bag}: {e!r}')
        return {}
    out = {}
    for topic, tally in tallies.items():
        b = in_bag[topic]
        out[topic] = {'received': tally.count, 'in_bag': b['count'],
                      'lost': max(tally.count - b['count'], 0) if b['anchor_found'] or
                      tally.anchor is None else tally.count,
                      'same_messages': b['hash_sum'] == tally.hash_sum
                      and b['count'] == tally.count}
    return out


def table(doc: dict[str, Any]) -> str:
    """Return docs/faults.md's tables of a soak result (``rmpc_faults --soak-table FILE``)."""
    g = doc['goals']
    lines = [f"{doc['minutes']:g} min, robot {doc['robot']}, seed {doc['seed']}, a goal every "
             f"{doc['goal_period_s']:g} s: {g['reached']} of {g['sent']} goals reached "
             f"(time p50 {g['time_s_p50']} s, max {g['time_s_max']} s), "
             f"{len(doc['faults'])} faults; passed: {'yes' if doc['passed'] else 'NO'}.", '',
             '| process | RSS at the first goal [MB] | at the end [MB] | slope after the first '
             'window [MB / 10 min] |', '|---|---|---|---|']
    for name, m in doc['nodes'].items():
        lines.append(f"| {name} | {m['rss_mb_start']} | {m['rss_mb_end']} | "
                     f"{m['slope_mb_per_10min']} |")
    lines += ['', '| window end [s] | tick period p50 / p99 / max [ms] | SYNC period on the bus '
              'p50 / p99 / max [ms] |', '|---|---|---|']
    for w in doc['windows']:
        t, s = w['tick_period_ms'] or {}, w['sync_period_ms'] or {}
        tick = ' / '.join(str(t.get(k)) for k in ('p50', 'p99', 'max')) if t else '–'
        end = f"{w['end_s']} (the rest)" if not t else w['end_s']
        lines.append(f"| {end} | {tick} | {s.get('p50')} / {s.get('p99')} / {s.get('max')} |")
    lines += ['', '| topic | received by a subscriber | in the bag | lost |', '|---|---|---|---|']
    for topic, b in doc['bag'].items():
        lines.append(f"| {topic} | {b['received']} | {b['in_bag']} | {b['lost']} |")
    return '\n'.join(lines) + '\n'
