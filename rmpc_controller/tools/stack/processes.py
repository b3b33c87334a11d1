"""``rmpc_demo --processes``: the run's nodes as separate OS processes, as on the robot.

The simulated drives (``rmpc_drive_sim``), the CAN bridge (``rmpc_can_bridge``), the controller
(``rmpc_node``) and the recorder (``rmpc_record``) are started from their console scripts with
``config/<robot>.yaml`` and a parameter file of the run's overrides (the bus: python-can-remote's
server on 127.0.0.1, :class:`~.launch.CanServer`; the scenario's road
for the simulator). The demo process only publishes the goal and watches: ``/diagnostics``
(controller and bridge state, counters, faults), ``odom``, ``cmd_vel`` and the simulator's
``~/ground_truth``. :class:`ProcStack` is a :class:`~.interface.Stack` as
:class:`~.threads.ThreadStack` is, read from those topics, so the run, its end and the summary
are the same code.
"""

from __future__ import annotations

import math
from pathlib import Path
import signal
import threading
import time
from typing import Any

import numpy as np

from rmpc_controller.core.chained import pose_error
from rmpc_controller.ros.names import frame_prefix
from rmpc_controller.runtime.processes import fifo_calling_thread, fifo_process
from rmpc_controller.tools import scenarios as scen
from rmpc_controller.tools.stack.launch import CanServer, NodeProcess, write_params

#: processes in start order: the controller first, which compiles its solver (seconds of CPU)
#: before the CAN loops start; then the recorder, the drives and the bridge
ORDER = ('ctrl', 'record', 'sim', 'bridge')
#: stop order: the controller first (its zero Twist goes out), the recorder last
STOP_ORDER = ('ctrl', 'bridge', 'sim', 'record')
SCRIPTS = {'sim': 'rmpc_drive_sim', 'record': 'rmpc_record', 'bridge': 'rmpc_can_bridge',
           'ctrl': 'rmpc_node'}
NODE_NAMES = {'sim': 'rmpc_drive_sim', 'record': 'rmpc_record', 'bridge': 'rmpc_can_bridge',
              'ctrl': 'rmpc_node'}


#: SCHED_FIFO priority of the simulated drives and of the CAN server (they stand in for
#: hardware: drives with their own processors and the cable); above the bridge's
SIM_PRIORITY = 70
#: SCHED_FIFO priority of the watcher when it relays odometry (between controller and bridge)
RELAY_PRIORITY = 45
#: longest wait for the nodes to come up [s] (the controller compiles its PDNN kernel first)
STARTUP = 90.0


def _values(status) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


class _Watch:
    """The latest of each watched topic, from the demo's own node (thread-safe enough)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.truth: np.ndarray | None = None
        self.truth_vw = (0.0, 0.0)
        self.odom: np.ndarray | None = None
        self.ctrl: dict[str, str] = {}
        self.ctrl_level = 0
        self.bridge: dict[str, str] = {}
        self.bridge_level = 0
        self.bridge_message = ''
        self.drives: dict[str, dict[str, str]] = {}
        self.sim: dict[str, str] = {}
        self.cmds: list[tuple[float, float, float]] = []  # (time.time, v, omega) cmd_vel
        self.truths: list[tuple[float, float, float]] = []  # (stamp [s], v, omega) true
        #: every change of a /diagnostics status: (time.time, name, level, message)
        self.diag_changes: list[tuple[float, str, int, str]] = []
        self._diag_last: dict[str, tuple[int, str]] = {}


class _CtrlView:
    def __init__(self, w: _Watch, odom_frame_id: str, base_frame_id: str) -> None:
        self.w = w
        self.odom_frame_id = odom_frame_id   # with the frame prefix, as the controller's
        self.base_frame_id = base_frame_id

    @property
    def counters(self) -> dict[str, int]:
        out = {}
        for k, v in self.w.ctrl.items():
            try:
                out[k] = int(v)
            except ValueError:
                pass
        out.setdefault('goals_reached', 0)
        return out

    @property
    def state(self) -> str:
        return self.w.ctrl.get('state', 'unknown')

    @property
    def odom_pose(self) -> np.ndarray | None:
        return self.w.odom

    def tick_time_percentiles(self) -> tuple[float, float]:
        c = self.w.ctrl
        return (float(c.get('tick_time_ms_p50', 'nan')) * 1e-3,
                float(c.get('tick_time_ms_p99', 'nan')) * 1e-3)

    def tick_period_stats(self) -> tuple[float, float, float]:
        c = self.w.ctrl
        return tuple(float(c.get(f'tick_period_ms_{k}', 'nan')) * 1e-3
                     for k in ('p50', 'p99', 'max'))


class _BridgeView:
    def __init__(self, w: _Watch) -> None:
        self.w = w

    @property
    def enabled(self) -> bool:
        return self.w.bridge.get('enabled') == 'True'

    @property
    def faults(self) -> list[str]:
        return [v for k, v in sorted(self.w.bridge.items()) if k.startswith('fault_')]

    def odometry_pose(self) -> np.ndarray:
        return np.array(self.w.odom if self.w.odom is not None else np.full(3, np.nan))

    def status(self) -> dict[str, Any]:
        counters = {}
        for k in ('cycles', 'sync_tx', 'rpdo_tx', 'missed_tpdo', 'bus_errors', 'error_frames',
                  'rx_frames', 'rejected_commands', 'late_cycles'):
            if k in self.w.bridge:
                counters[k] = int(self.w.bridge[k])
        drives = {}
        for name, d in self.w.drives.items():
            drives[name] = {k: _num(d.get(k, '')) for k in ('tpdo1_rx', 'heartbeats_rx',
                                                           'emcy_rx', 'last_emcy', 'state')}
        sync = {k: float(self.w.bridge.get(f'sync_period_ms_{k}', 'nan'))
                for k in ('p50', 'p99', 'max')}
        return {'counters': counters, 'faults': self.faults, 'drives': drives,
                'enabled': self.enabled, 'sync_period_ms': sync}


class _SimView:
    def __init__(self, w: _Watch) -> None:
        self.w = w

    def true_pose(self) -> np.ndarray:
        return np.array(self.w.truth if self.w.truth is not None else np.full(3, np.nan))

    def emcy_sent(self) -> dict[str, list[int]]:
        out = {}
        for side in ('left', 'right'):
            text = self.w.sim.get(f'emcy_sent_{side}', '')
            out[side] = [int(c, 16) for c in text.split()]
        return out


def _call(cli, req, timeout: float):
    fut = cli.call_async(req)
    deadline = time.monotonic() + timeout
    while not fut.done() and time.monotonic() < deadline:
        time.sleep(0.01)
    return fut.result() if fut.done() else None


def _level(st) -> int:
    lv = st.level
    return lv[0] if isinstance(lv, (bytes, bytearray)) else int(lv)


def _num(v: str) -> Any:
    try:
        return int(v)
    except ValueError:
        return v


class _RoadView:
    """The simulator's road statistics, from its diagnostics (as sim.road.Road has them)."""

    def __init__(self, w: _Watch) -> None:
        self.w = w

    def _f(self, key: str) -> float:
        return float(self.w.sim.get(key, 'nan'))

    @property
    def max_wheel_acceleration(self) -> float:
        return self._f('max_wheel_acceleration')

    @property
    def sliding_time(self) -> float:
        return self._f('sliding_time_s')

    @property
    def max_slip_speed(self) -> float:
        return self._f('max_slip_speed')


class ProcStack:
    """The run's nodes as processes (see the module docstring); a :class:`~.interface.Stack`."""

    def __init__(self, plan) -> None:
        import rclpy
        self.plan = plan
        self.logs = plan.out / 'logs'
        self.server = CanServer(self.logs / 'can_server.log', channel=plan.channel,
                                seed=plan.seed)
        fifo_process(self.server.proc.pid, SIM_PRIORITY)
        self.procs: dict[str, NodeProcess] = {}
        self.remaps: dict[str, dict[str, str]] = {}  # node key -> topic remaps
        self.extra_bags: list[Path] = []
        self.startup_faults: list[str] = []
        self.startup_fault_resets = 0
        self._relay = False
        self.relay_paused = False
        #: with the relay on: odometry message -> the messages to relay instead (a fault row's
        #: teleport or wrong stamps); None relays each as it is
        self.relay_mutate = None
        self.last_relay = float('nan')   # time.time() of the last relayed odometry
        self.exit_codes: dict[str, int] = {}
        self.watch = _Watch()
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=plan.domain_id)
        self._stop = threading.Event()
        ctrl = plan.ctrl_params
        prefix = frame_prefix(ctrl.get('tf_frame_prefix_enable', True),
                              ctrl.get('tf_frame_prefix', ''), plan.namespace)
        self.ctrl = _CtrlView(self.watch, prefix + ctrl.get('odom_frame_id', 'odom'),
                              prefix + ctrl.get('base_frame_id', 'base_link'))
        self.bridge = _BridgeView(self.watch)
        self.sim = _SimView(self.watch)
        self.road = _RoadView(self.watch)

    # -- processes -------------------------------------------------------------------------
    def _param_files(self) -> dict[str, list[Path]]:
        plan, bus = self.plan, self.server.bus_params()
        robot_yaml = scen.config_dir() / f'{plan.robot.name}.yaml'
        d = self.logs.parent / 'params'
        road = plan.road
        spec = road.spec
        sim = dict(plan.sim_params, **bus, road_name=spec.name,
                   road_friction=spec.friction or 0.0, road_creep=spec.creep,
                   road_rolling_resistance=spec.rolling_resistance,
                   road_slope_deg=spec.slope_deg, road_uphill=road.uphill,
                   road_bump_height=spec.bump_height, road_bump_spacing=spec.bump_spacing,
                   road_bump_length=spec.bump_length, road_tyre_contact=spec.tyre_contact,
                   road_radius_noise=spec.radius_noise, road_seed=plan.seed,
                   rated_acceleration=plan.drive_kwargs['rated_acceleration'])
        sim['thread_priority'] = SIM_PRIORITY
        bridge = dict(plan.bridge_params, **bus)
        record = {'output': str(plan.bag), 'flush_period': 0.5}
        return {
            'sim': [write_params(d / 'rmpc_drive_sim.yaml', 'rmpc_drive_sim', sim)],
            'record': [write_params(d / 'rmpc_record.yaml', 'rmpc_record', record)],
            'bridge': [robot_yaml, write_params(d / 'rmpc_can_bridge.yaml', 'rmpc_can_bridge',
                                                bridge)],
            'ctrl': [robot_yaml, write_params(d / 'rmpc_node.yaml', 'rmpc_node',
                                              plan.ctrl_params)],
        }

    def start(self, key: str, files: list[Path] | None = None) -> NodeProcess:
        """(Re)start one node's process (with the remaps in :attr:`remaps`)."""
        files = files or self._files[key]
        n = sum(1 for k in self.exit_codes if k == key)
        log = self.logs / (f'{SCRIPTS[key]}.log' if key not in self.procs else
                           f'{SCRIPTS[key]}.{n + 1}.log')
        remaps = dict(self.remaps.get(key) or {})
        if self.plan.namespace:   # as ros2 run ... --ros-args -r __ns:=/rob1
            remaps['__ns'] = self.plan.namespace
        p = NodeProcess(SCRIPTS[key], files, log, self.plan.domain_id, remaps=remaps)
        self.procs[key] = p
        return p

    def restart_files(self, key: str) -> list[Path]:
        """Parameter files for a restart (the recorder gets a new bag beside the old one)."""
        files = list(self._files[key])
        if key == 'record':
            n = len([k for k in self.exit_codes if k == key]) + 1
            bag = self.plan.out / f'bag_{n}'
            files = [write_params(self.logs.parent / 'params' / f'rmpc_record.{n}.yaml',
                                  'rmpc_record', {'output': str(bag), 'flush_period': 0.5})]
            self.extra_bags.append(bag)
        return files

    def wait_connected(self, key: str, timeout: float = STARTUP) -> None:
        """Wait until a (re)started node is back in the graph and working."""
        node = self.node
        if key == 'bridge':
            self.watch.bridge = {}
            self.wait(lambda: self.bridge.enabled, timeout, 'the bridge enabled again')
        elif key == 'ctrl':
            self.watch.ctrl = {}
            self.wait(lambda: 'state' in self.watch.ctrl, timeout, 'controller diagnostics')
        elif key == 'record':
            self.wait(lambda: node.count_subscribers(self.topic('goal_pose')) >= 2, timeout,
                       'the recorder subscribed')
            time.sleep(1.0)

    def relay_odometry(self) -> None:
        """Route the bridge's odometry through this process (``relay_paused`` stops it)."""
        self.remaps['bridge'] = {'odom': 'odom_bridge'}
        self.relay_paused = False
        self._relay = True

    def build(self, plan) -> None:
        """Start the processes and the watcher; wait until the graph is connected."""
        self._files = self._param_files()
        self._make_watcher()
        node = self.node
        for key in ORDER:
            self.start(key)
            if key == 'ctrl':
                self.wait(lambda: 'state' in self.watch.ctrl, STARTUP,
                           'controller diagnostics (its solver compiled)')
            if key == 'sim':
                time.sleep(0.5)   # drives up before the bridge looks for them
        self._enable_at_startup()
        self.wait(lambda: node.count_subscribers(self.topic('goal_pose')) >= 2, 20.0,
                   'goal_pose subscribed by the controller and the recorder')
        self.wait(lambda: node.count_subscribers(self.topic('rmpc_node/debug')) >= 1, 20.0,
                   'the recorder subscribed to the controller')
        self.wait(lambda: 'state' in self.watch.ctrl, STARTUP, 'controller diagnostics')
        self.wait(lambda: self.watch.truth is not None and self.watch.odom is not None, 10.0,
                   'ground truth and odometry')
        time.sleep(1.0)   # let the recorder's subscriptions match their publishers

    def _enable_at_startup(self, attempts: int = 2) -> None:
        """Wait for the drives enabled; after a fault at start-up reset it (at most twice).

        Each reset is counted (``startup_fault_resets`` in the summary) and its fault kept in
        ``startup_faults``: a heartbeat lost while a busy machine starts the stack is
        reported, not hidden.
        """
        for i in range(attempts + 1):
            self.wait(lambda: self.bridge.enabled or self.bridge.faults, STARTUP,
                       'drives enabled (bridge diagnostics)')
            if self.bridge.enabled and not self.bridge.faults:
                return
            if i == attempts:
                raise RuntimeError('drives not enabled at start-up: ' +
                                   '; '.join(self.bridge.faults))
            self.startup_faults.extend(self.bridge.faults)
            self.startup_fault_resets += 1
            time.sleep(0.5)
            self.trigger('rmpc_can_bridge/reset_faults')
            self.watch.bridge = {}
            self.wait(lambda: self.watch.bridge and not self.bridge.faults, 10.0,
                       'the start-up fault cleared')
            self.trigger('rmpc_can_bridge/enable')

    def wait(self, pred, timeout: float, what: str) -> None:
        """Wait until ``pred()`` holds (TimeoutError at ``timeout``; RuntimeError: a node died)."""
        deadline = time.monotonic() + timeout
        while not pred():
            for key, p in self.procs.items():
                if not p.alive() and key not in self.exit_codes:
                    raise RuntimeError(f'{SCRIPTS[key]} exited with {p.proc.returncode} while '
                                       f'waiting for {what}:\n{p.output()[-2000:]}')
            if time.monotonic() > deadline:
                raise TimeoutError(f'rmpc_demo --processes: timed out waiting for {what}')
            time.sleep(0.05)

    # -- the watcher node ------------------------------------------------------------------
    def _make_watcher(self) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseStamped, Twist
        from nav_msgs.msg import Odometry
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        from rmpc_controller.ros.conversions import quaternion_to_yaw
        self.node = node = rclpy.create_node('rmpc_demo', context=self.context,
                                             namespace=self.plan.namespace)
        w = self.watch

        def pose(msg) -> np.ndarray:
            p = msg.pose.pose
            return np.array([p.position.x, p.position.y, quaternion_to_yaw(p.orientation)])

        def on_truth(msg) -> None:
            w.truth = pose(msg)
            st = msg.header.stamp
            w.truths.append((st.sec + st.nanosec * 1e-9, msg.twist.twist.linear.x,
                             msg.twist.twist.angular.z))

        def on_odom(msg) -> None:
            w.odom = pose(msg)

        def on_cmd(msg) -> None:
            w.cmds.append((time.time(), msg.linear.x, msg.angular.z))

        def on_diag(msg) -> None:
            now = time.time()
            for st in msg.status:
                name = st.name
                owner = name.split(': ', 1)[0]   # the node's fully qualified name
                if owner.rsplit('/', 1)[0] != self.plan.namespace:
                    continue   # another robot's
                seen = (_level(st), st.message)
                if w._diag_last.get(name) != seen:
                    w._diag_last[name] = seen
                    w.diag_changes.append((now, name, *seen))
                if name.endswith('RMPC controller'):
                    w.ctrl, w.ctrl_level = _values(st), _level(st)
                elif name.endswith(': bridge'):
                    w.bridge, w.bridge_message = _values(st), st.message
                elif name.endswith(' drive') and owner.endswith('/rmpc_can_bridge'):
                    w.drives[name.rsplit(': ', 1)[1].split()[0]] = _values(st)
                elif owner.endswith('/rmpc_drive_sim'):
                    w.sim = _values(st)

        node.create_subscription(Odometry, 'rmpc_drive_sim/ground_truth', on_truth, 50)
        node.create_subscription(Odometry, 'odom', on_odom, 50)
        if self._relay:
            relay_pub = node.create_publisher(Odometry, 'odom', 10)

            def on_bridge_odom(msg) -> None:
                if not self.relay_paused:
                    mutate = self.relay_mutate
                    for m in (mutate(msg) if mutate is not None else (msg,)):
                        relay_pub.publish(m)
                    self.last_relay = time.time()
            node.create_subscription(Odometry, 'odom_bridge', on_bridge_odom, 50)
        node.create_subscription(Twist, 'cmd_vel', on_cmd, 50)
        node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 50)
        self.goal_pub = node.create_publisher(PoseStamped, 'goal_pose', 10)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(node)

        def spin() -> None:
            if self._relay:   # the relayed odometry must not be late because this is busy
                fifo_calling_thread(RELAY_PRIORITY, 'odometry relay')
            while not self._stop.is_set():
                self.executor.spin_once(timeout_sec=0.02)
        self._thread = threading.Thread(target=spin, name='rmpc_demo-watch', daemon=True)
        self._thread.start()

    # -- the run ---------------------------------------------------------------------------
    def send_goal(self, goal_odom: np.ndarray) -> float:
        """Publish the goal (odom frame); return the time it was sent (``time.monotonic``)."""
        from rmpc_controller.ros.conversions import pose_stamped_msg
        self.goal_pub.publish(pose_stamped_msg(self.node.get_clock().now().to_msg(),
                                               self.ctrl.odom_frame_id, goal_odom))
        return time.monotonic()

    def set_parameters(self, node: str, values: dict[str, Any],
                       timeout: float = 5.0) -> tuple[bool, str]:
        """Set parameters of ``node`` (e.g. ``rmpc_node``) over its parameter service."""
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter
        cli = self.node.create_client(SetParameters, f'{node}/set_parameters')
        try:
            if not cli.wait_for_service(timeout_sec=timeout):
                return False, f'{node}/set_parameters not available'
            req = SetParameters.Request()
            req.parameters = [Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
            res = _call(cli, req, timeout)
            if res is None:
                return False, 'no answer'
            bad = [r.reason for r in res.results if not r.successful]
            return (not bad), '; '.join(bad)
        finally:
            self.node.destroy_client(cli)

    def trigger(self, service: str, timeout: float = 5.0) -> tuple[bool, str]:
        """Call a std_srvs/Trigger service; return (success, message)."""
        from std_srvs.srv import Trigger
        cli = self.node.create_client(Trigger, service)
        try:
            if not cli.wait_for_service(timeout_sec=timeout):
                return False, f'{service} not available'
            res = _call(cli, Trigger.Request(), timeout)
            return (False, 'no answer') if res is None else (res.success, res.message)
        finally:
            self.node.destroy_client(cli)

    def topic(self, name: str) -> str:
        """Return a topic's full name in the robot's namespace (``/rob1/goal_pose``)."""
        return self.node.resolve_topic_name(name)

    def publisher(self, msg_type, topic: str):
        """Return a publisher of the watcher node (for injecting messages)."""
        return self.node.create_publisher(msg_type, topic, 10)

    def final_state(self, goal_odom: np.ndarray) -> dict[str, Any]:
        time.sleep(1.2)   # one more /diagnostics period of every node
        p50, p99 = self.ctrl.tick_time_percentiles()
        status = self.bridge.status()
        return {
            'tick_p50': p50, 'tick_p99': p99, 'bridge_status': status,
            'counters': self.ctrl.counters, 'drives': status['drives'],
            'sim_emcy': {name: [f'0x{c:04X}' for c in codes]
                         for name, codes in self.sim.emcy_sent().items()},
            'true_final': pose_error(self.sim.true_pose(), goal_odom),
            'odom_final': pose_error(self.bridge.odometry_pose(), goal_odom),
            'road': self.road,
        }

    def stop(self, key: str, sig: int = signal.SIGINT, timeout: float = 10.0) -> int:
        """Stop one process with ``sig``; return (and keep) its exit code."""
        p = self.procs[key]
        code = p.stop(sig, timeout)
        self.exit_codes[key] = code
        return code

    def close(self) -> None:
        """SIGINT every process (controller first), then the server and the watcher."""
        import rclpy
        try:
            for key in STOP_ORDER:
                if key in self.procs and self.procs[key].alive():
                    self.stop(key)
        finally:
            self.server.close()
            self._stop.set()
            if hasattr(self, '_thread'):
                self._thread.join(2.0)
                self.executor.shutdown(timeout_sec=1.0)
                self.node.destroy_node()
            rclpy.try_shutdown(context=self.context)


def tracebacks(stack: ProcStack) -> dict[str, str]:
    """Return the processes whose log holds a traceback: name -> the log's tail."""
    out = {}
    for key, p in stack.procs.items():
        text = p.output()
        if 'Traceback' in text:
            out[SCRIPTS[key]] = text[-3000:]
    return out


def process_report(stack: ProcStack) -> dict[str, Any]:
    """Return the summary's ``processes``: exit codes, tracebacks, logs, start-up resets."""
    return {'exit_codes': {stack.procs[k].script: c for k, c in stack.exit_codes.items()},
            'tracebacks': tracebacks(stack), 'logs': str(stack.logs),
            'startup_fault_resets': stack.startup_fault_resets,
            'startup_faults': stack.startup_faults}


def distance(pose: np.ndarray, goal: np.ndarray) -> float:
    e = pose_error(pose, goal)
    return math.hypot(e[0], e[1])
