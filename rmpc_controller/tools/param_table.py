"""Markdown tables of every parameter, generated from the schemas (docs/parameters.md).

``python -m rmpc_controller.tools.param_table`` prints them; a test checks that docs/parameters.md
holds exactly this text between its ``<!-- params -->`` markers.
"""

from __future__ import annotations

from typing import Collection, Mapping

from rmpc_controller.core.config import controller_schema
from rmpc_controller.core.schema import Param
from rmpc_controller.drive.config import BRIDGE_SCHEMA
from rmpc_controller.ros.can_bridge_node import DYNAMIC_PARAMETERS
from rmpc_controller.ros.params import NODE_PARAMS, READ_ONLY
from rmpc_controller.ros.recorder_node import RecorderConfig
from rmpc_controller.ros.unicycle_sim_node import READ_ONLY as UNICYCLE_READ_ONLY
from rmpc_controller.ros.unicycle_sim_node import UnicycleSimConfig
from rmpc_controller.sim.config import DriveSimConfig


def _fmt(value) -> str:
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        return f'{value:.6g}'
    if isinstance(value, tuple):
        return '[' + ', '.join(_fmt(v) for v in value) + ']'
    return f'`{value}`' if isinstance(value, str) else str(value)


def _table(title: str, schema: Mapping[str, Param],
           read_only: Collection[str] = ()) -> list[str]:
    out = [f'### {title}', '', '| name | default | allowed | meaning |', '|---|---|---|---|']
    for name, p in schema.items():
        ro = ' (read-only)' if name in read_only else ''
        out.append(f'| `{name}` | {_fmt(p.default)} | {p.describe()} | {p.doc}{ro} |')
    return out + ['']


def tables() -> str:
    """Return the parameter tables of docs/parameters.md."""
    dynamic = ', '.join(f'`{n}`' for n in BRIDGE_SCHEMA if n in DYNAMIC_PARAMETERS)
    out = _table('rmpc_node: control law (`rmpc_controller/core/config.py`; the velocity box '
                 '`core/robot.py`)',
                 controller_schema(), READ_ONLY)
    out += _table('rmpc_node: node (`rmpc_controller/ros/params.py`)', NODE_PARAMS, READ_ONLY)
    out += _table('rmpc_can_bridge (`rmpc_controller/drive/config.py`; the wheels and limits '
                  '`core/robot.py`)', BRIDGE_SCHEMA)
    out += [f'Read-only except {dynamic}.', '']
    out += _table('rmpc_drive_sim (`rmpc_controller/sim/config.py`, all read-only)',
                  DriveSimConfig.schema())
    out += _table('rmpc_record (`rmpc_controller/io/record_config.py`, all read-only)',
                  RecorderConfig.schema())
    out += _table('rmpc_unicycle_sim (`rmpc_controller/sim/config.py`)',
                  UnicycleSimConfig.schema(), UNICYCLE_READ_ONLY)
    return '\n'.join(out[:-1]) + '\n'


def main() -> int:
    """Print the tables."""
    print(tables(), end='')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
