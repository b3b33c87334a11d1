"""What one run of the stack is, decided before ROS starts: :class:`RunPlan`, :func:`make_plan`.

The scenario (scenarios.yaml), the robot and its parameter file, the frames (the start pose is
the origin of ``odom``), the road, the output paths, the CAN channel and the DDS domain, and
every node's parameter overrides.  Both stacks (:mod:`.threads`, :mod:`.processes`) are built
from one.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from pathlib import Path
import time
from typing import Any, Sequence
import uuid

import numpy as np

from rmpc_controller.core.chained import pose_error
from rmpc_controller.core.config import ConfigError
from rmpc_controller.core.robot import RobotConfig, WheelGeometry
from rmpc_controller.drive.config import BridgeConfig
from rmpc_controller.tools import scenarios as scen
from rmpc_controller.tools.stack.launch import random_domain_id

__all__ = ['RunPlan', 'make_plan']


@dataclass(frozen=True, kw_only=True)
class RunPlan:
    """Everything a run needs that is decided before ROS starts (scenario, frames, params)."""

    scenario: str
    sc: scen.Scenario
    robot: RobotConfig
    mass: float                  # robot + payload [kg]
    start_w: np.ndarray          # (3,) start pose, world frame
    goal_w: np.ndarray           # (3,) goal pose, world frame
    goal_odom: np.ndarray        # (3,) the goal in odom (the frame of the start pose)
    road: Any                    # sim.plant.Road (collects wheel acceleration, slip)
    peak_acc: float              # motor peak wheel acceleration [m/s^2]
    out: Path
    bag: Path
    channel: str                 # python-can virtual channel of this run
    domain_id: int
    sim_params: dict[str, Any]
    bridge_params: dict[str, Any]
    ctrl_params: dict[str, Any]
    drive_kwargs: dict[str, Any]
    seed: int
    excitation: dict[str, Any]   # 'excitation' of the controller; 'lambda', 'alpha' if clock
    namespace: str = ''          # of every node, topic and service of the robot ('' or '/rob1')


def make_plan(scenario: str, robot: str | None, start: Sequence[float] | None,
              goal: Sequence[float], out: str | Path | None, seed: int,
              config: str | Path | None, domain_id: int | None,
              excitation: str | None = None, namespace: str = '') -> RunPlan:
    """Check the arguments against scenarios.yaml and work out frames, paths and parameters."""
    from rmpc_controller.sim.plant import Road, motor_acceleration

    data = scen.load(config)
    if scenario not in data['scenarios']:
        raise ConfigError(f'--scenario (={scenario!r}) must be one of '
                          f"{sorted(data['scenarios'])}")
    sc = data['scenarios'][scenario]
    rob = data['robots'][robot] if robot else sc.robot
    if robot and robot not in data['robots']:
        raise ConfigError(f'--robot (={robot!r}) must be one of {sorted(data["robots"])}')
    mass = rob.mass + sc.payload
    start_w = np.array(start if start is not None else sc.start, float)
    goal_w = np.array(goal, float)
    if start_w.shape != (3,) or goal_w.shape != (3,) or not (
            np.all(np.isfinite(start_w)) and np.all(np.isfinite(goal_w))):
        raise ConfigError(f'start (={start_w.tolist()}) and goal (={goal_w.tolist()}) must be '
                          'three finite numbers each')
    road_spec = data['roads'][sc.road]
    road = Road(road_spec, uphill=math.radians(road_spec.uphill_deg) - start_w[2], seed=seed,
                wheel_radius=rob.wheel_radius)
    out = Path(out) if out else Path('runs') / f'{scenario}_{time.strftime("%Y%m%d_%H%M%S")}'
    out.mkdir(parents=True, exist_ok=True)
    bag = out / 'bag'
    if bag.exists():
        raise FileExistsError(f'{bag} exists already; choose another --out')
    geometry = WheelGeometry.of(rob)
    peak_acc = motor_acceleration(data['motor'], mass, rob.gear_ratio, rob.wheel_radius)
    params = scen.robot_params(rob.name)
    channel = f'rmpc-demo-{uuid.uuid4().hex[:8]}'
    bridge = dict(params['rmpc_can_bridge'])
    bridge.update(can_interface='virtual', can_channel=channel)
    ids = BridgeConfig.from_dict(bridge)
    ctrl = dict(params['rmpc_node'])
    if excitation not in (None, 'clock', 'paper'):
        raise ConfigError(f"excitation (={excitation!r}) must be None, 'clock' or 'paper'")
    if excitation is not None:
        ctrl['excitation'] = 'clock'
    if excitation == 'paper':
        ctrl.update(excitation_lambda=sc.paper['lambda'], excitation_alpha=sc.paper['alpha'])
    exc = {'excitation': ctrl.get('excitation', 'error')}
    if exc['excitation'] == 'clock':
        exc.update({'lambda': ctrl.get('excitation_lambda'),
                    'alpha': ctrl.get('excitation_alpha')})
    sim = dict(geometry.to_dict(), left_node_id=ids.left_node_id,
               right_node_id=ids.right_node_id)
    if domain_id is None:
        domain_id = random_domain_id()
    return RunPlan(scenario=scenario, sc=sc, robot=rob, mass=mass, start_w=start_w,
                 goal_w=goal_w, goal_odom=pose_error(goal_w, start_w), road=road,
                 peak_acc=peak_acc, out=out, bag=bag, channel=channel, domain_id=domain_id,
                 sim_params=sim, bridge_params=bridge, ctrl_params=ctrl,
                 drive_kwargs={'rated_acceleration': peak_acc * geometry.counts_per_metre},
                 seed=seed, excitation=exc, namespace=namespace)
