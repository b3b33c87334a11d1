"""Load config/scenarios.yaml and the robots' parameter files config/<robot>.yaml.

scenarios.yaml holds the paper's experiments, the roads, the Monte-Carlo starts and, per robot,
what only the simulation needs (the plant's mass).  config/<robot>.yaml is the one source of
everything else: the wheel geometry and limits (its rmpc_can_bridge section) and the
controller's parameters (its rmpc_node section), for rmpc_node, rmpc_demo and rmpc_sim alike.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
import os
from pathlib import Path
import sys
from typing import Any

import yaml

from rmpc_controller.core.config import ConfigError, controller_schema
from rmpc_controller.core.robot import DriveLimits, RobotConfig, VelocityLimits, WheelGeometry
from rmpc_controller.sim.road import MotorSpec, RoadSpec

SCENARIO_KEYS = {'robot', 'road', 'start', 'paper', 'payload'}
RANDOM_STARTS_KEYS = {'robot', 'xy_max'}
#: keys of older scenarios.yaml files that are gone, with the reason
DROPPED = {'tuned': 'the controller parameters (excitation included) come from '
                    "config/<robot>.yaml's rmpc_node section",
           'controller': "the controller parameters come from config/<robot>.yaml's rmpc_node "
                         "section (rmpc_sim --set KEY=VALUE to try others)"}
EXCITATION_KEYS = {'lambda', 'alpha'}
MOTOR_KEYS = {'torque_constant', 'peak_current', 'gear_efficiency'}
#: the road a file without ``roads:`` knows (ideal)
DEFAULT_ROADS = {'flat_hard': RoadSpec('flat_hard')}


def config_dir() -> Path:
    """Directory of the package's YAML files (source tree, install share, or $RMPC_CONFIG_DIR)."""
    candidates = []
    if os.environ.get('RMPC_CONFIG_DIR'):
        candidates.append(Path(os.environ['RMPC_CONFIG_DIR']))
    candidates.append(Path(__file__).resolve().parents[2] / 'config')
    candidates.append(Path(sys.prefix) / 'share' / 'rmpc_controller' / 'config')
    try:
        from ament_index_python.packages import get_package_share_directory
        candidates.append(Path(get_package_share_directory('rmpc_controller')) / 'config')
    except Exception:   # noqa: BLE001 - ament index is optional here
        pass
    for c in candidates:
        if (c / 'scenarios.yaml').is_file():
            return c
    raise FileNotFoundError('config/scenarios.yaml not found in ' +
                            ', '.join(str(c) for c in candidates))


@dataclass(frozen=True)
class Scenario:
    """One experiment: robot, road, start pose and the paper's excitation (lambda, alpha)."""

    name: str
    robot: RobotConfig
    road: str
    start: tuple[float, float, float]
    paper: dict[str, float]
    payload: float = 0.0  # [kg] on top of robot.mass

    @property
    def mass(self) -> float:
        """Robot mass plus payload [kg]."""
        return self.robot.mass + self.payload


def _excitation(where: str, value: Any) -> dict[str, float]:
    if not isinstance(value, dict) or set(value) != EXCITATION_KEYS:
        raise ConfigError(f'{where} must be a mapping with exactly the keys '
                          f'{sorted(EXCITATION_KEYS)}, got {value!r}')
    return {k: float(v) for k, v in value.items()}


def _check_keys(where: str, keys, allowed: set[str]) -> None:
    for key in sorted(set(keys) & set(DROPPED)):
        raise ConfigError(f'{where}: {key!r} was dropped: {DROPPED[key]}')
    unknown = sorted(set(keys) - allowed)
    if unknown:
        raise ConfigError(f'{where}: unknown key(s) {unknown}; allowed: {sorted(allowed)}')


def robot_params(robot: str) -> dict[str, dict[str, Any]]:
    """Node name -> ROS parameters of config/<robot>.yaml (config/rob1.yaml if it is absent).

    The file's sections are keyed ``/**/<node>`` so that they apply under any namespace;
    the keys returned are the bare node names.
    """
    path = config_dir() / f'{robot}.yaml'
    if not path.is_file():
        path = config_dir() / 'rob1.yaml'
    data = yaml.safe_load(path.read_text()) or {}
    # sections keyed '/**/<node>' (any namespace) are returned under the node's name
    return {node.rsplit('/', 1)[-1]: dict((sec or {}).get('ros__parameters', {}))
            for node, sec in data.items()}


#: keys of a robot in scenarios.yaml (the rest of a robot is its parameter file)
ROBOT_KEYS = {'mass'}


def robot_config(name: str, sim: dict[str, Any] | None = None) -> RobotConfig:
    """Return robot ``name``: geometry and limits of config/<name>.yaml, ``sim`` (its mass).

    The wheel geometry and the limits are the rmpc_can_bridge section's (the defaults of
    :mod:`~rmpc_controller.core.robot` for keys it leaves out).  The controller's velocity
    box (rmpc_node's ``v_max``, ``omega_max``) may not exceed the bridge's, which would
    saturate the plan: that is a ConfigError naming the file.
    """
    path = config_dir() / f'{name}.yaml'
    if not path.is_file():
        raise ConfigError(f'robot {name}: no parameter file {path}')
    sim = dict(sim or {})
    _check_keys(f'robot {name}', sim, ROBOT_KEYS)
    params = robot_params(name)
    bridge = params.get('rmpc_can_bridge', {})
    parts = set(WheelGeometry.schema()) | set(DriveLimits.schema())
    robot = RobotConfig.from_dict({'name': name, **sim,
                                   **{k: v for k, v in bridge.items() if k in parts}})
    ctrl = params.get('rmpc_node', {})
    for key, limit in VelocityLimits.of(robot).to_dict().items():
        value = ctrl.get(key, VelocityLimits.schema()[key].default)
        if value > limit:
            raise ConfigError(f"{path}: rmpc_node's {key} (={value!r}) must be in "
                              f"(0, {limit!r}], the rmpc_can_bridge section's {key}")
    return robot


def controller_params(robot: str) -> dict[str, Any]:
    """Return the controller parameters of rmpc_node in config/<robot>.yaml (:func:`robot_params`).

    Only the keys of :class:`~rmpc_controller.core.config.ControllerConfig`; the node's own
    (frames, timeouts, goal tolerances, QoS) are left out.
    """
    schema = controller_schema()
    section = robot_params(robot).get('rmpc_node', {})
    return {k: v for k, v in section.items() if k in schema}


def load(path: str | Path | None = None) -> dict[str, Any]:
    """Parse and validate scenarios.yaml; unknown keys are errors."""
    path = Path(path) if path else config_dir() / 'scenarios.yaml'
    data = yaml.safe_load(path.read_text())
    _check_keys(str(path), data, {'robots', 'scenarios', 'random_starts', 'roads', 'motor'})
    robots = {name: robot_config(name, vals) for name, vals in data['robots'].items()}
    roads = _roads(data['roads']) if 'roads' in data else dict(DEFAULT_ROADS)
    motor = _motor(data.get('motor') or {})
    scenarios = {}
    for name, sc in data['scenarios'].items():
        _check_keys(f'scenario {name}', sc, SCENARIO_KEYS)
        if sc['robot'] not in robots:
            raise ConfigError(f"scenario {name}: robot (={sc['robot']!r}) must be one of "
                              f'{sorted(robots)}')
        start = tuple(float(v) for v in sc['start'])
        if len(start) != 3:
            raise ConfigError(f'scenario {name}: start must be [x, y, theta], got {start}')
        road = str(sc.get('road', 'flat_hard'))
        if road not in roads:
            raise ConfigError(f'scenario {name}: road (={road!r}) must be one of '
                              f'{sorted(roads)}')
        payload = sc.get('payload', 0.0)
        if isinstance(payload, bool) or not isinstance(payload, (int, float)) or \
                not 0.0 <= payload <= 1000.0:
            raise ConfigError(f'scenario {name}: payload (={payload!r}) must be a number in '
                              '[0, 1000] kg')
        scenarios[name] = Scenario(name, robots[sc['robot']], road,
                                   start, _excitation(f'{name}.paper', sc['paper']),
                                   float(payload))
    rs = dict(data['random_starts'])
    _check_keys('random_starts', rs, RANDOM_STARTS_KEYS)
    if rs.get('robot') not in robots:
        raise ConfigError(f"random_starts: robot (={rs.get('robot')!r}) must be one of "
                          f'{sorted(robots)}')
    rs['robot'] = robots[rs['robot']]
    xy = rs.get('xy_max')
    if isinstance(xy, bool) or not isinstance(xy, (int, float)) or not math.isfinite(xy) or \
            not 0.0 < xy <= 1000.0:
        raise ConfigError(f'random_starts: xy_max (={xy!r}) must be a number in (0, 1000] m')
    rs['xy_max'] = float(xy)
    return {'robots': robots, 'scenarios': scenarios, 'random_starts': rs, 'roads': roads,
            'motor': motor}


def _roads(value: Any) -> dict[str, RoadSpec]:
    if not isinstance(value, dict):
        raise ConfigError(f'roads must be a mapping of road name -> parameters, got {value!r}')
    out = {}
    for name, vals in value.items():
        vals = vals or {}
        if not isinstance(vals, dict):
            raise ConfigError(f'road {name}: must be a mapping, got {vals!r}')
        unknown = sorted(set(vals) - RoadSpec.keys())
        if unknown:
            raise ConfigError(f'road {name}: unknown key(s) {unknown}; allowed: '
                              f'{sorted(RoadSpec.keys())}')
        try:
            out[str(name)] = RoadSpec(name=str(name), **vals)
        except (TypeError, ValueError) as e:
            raise ConfigError(str(e)) from None
    return out


def _motor(value: Any) -> MotorSpec:
    if not isinstance(value, dict):
        raise ConfigError(f'motor must be a mapping, got {value!r}')
    unknown = sorted(set(value) - MOTOR_KEYS)
    if unknown:
        raise ConfigError(f'motor: unknown key(s) {unknown}; allowed: {sorted(MOTOR_KEYS)}')
    limits = {'torque_constant': (1e-4, 10.0), 'peak_current': (0.01, 1000.0),
              'gear_efficiency': (0.01, 1.0)}
    for key, val in value.items():
        lo, hi = limits[key]
        if isinstance(val, bool) or not isinstance(val, (int, float)) or \
                not math.isfinite(val) or not lo <= val <= hi:
            raise ConfigError(f'motor: {key} (={val!r}) must be a number in [{lo:g}, {hi:g}]')
    return MotorSpec(**{k: float(v) for k, v in value.items()})
