"""Markdown tables of every parameter, generated from the schemas (README section).

``python -m rmpc_controller.tools.param_table`` prints them; a test checks that the README
holds exactly this text between its ``<!-- params -->`` markers.
"""

from __future__ import annotations

from rmpc_controller.core.config import controller_docs, controller_schema
from rmpc_controller.drive.config import BRIDGE_SCHEMA
from rmpc_controller.ros.params import NODE_PARAMS, READ_ONLY


def _fmt(value) -> str:
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        return f'{value:.6g}'
    return f'`{value}`' if isinstance(value, str) else str(value)


def tables() -> str:
    """Return the README's parameter tables."""
    out = ['### rmpc_node: control law (`rmpc_controller/core/config.py`)', '',
           '| name | default | allowed | meaning |', '|---|---|---|---|']
    docs = controller_docs()
    for name, (default, spec) in controller_schema().items():
        allowed = spec.describe() if spec is not None else 'true or false'
        doc = docs[name]
        ro = ' (read-only)' if name in READ_ONLY else ''
        out.append(f'| `{name}` | {_fmt(default)} | {allowed} | {doc}{ro} |')
    out += ['', '### rmpc_node: node (`rmpc_controller/ros/params.py`)', '',
            '| name | default | allowed | meaning |', '|---|---|---|---|']
    for name, (default, spec, doc) in NODE_PARAMS.items():
        allowed = spec.describe() if spec is not None else (
            'true or false' if isinstance(default, bool) else 'a non-empty string')
        ro = ' (read-only)' if name in READ_ONLY else ''
        out.append(f'| `{name}` | {_fmt(default)} | {allowed} | {doc}{ro} |')
    out += ['', '### rmpc_can_bridge (`rmpc_controller/drive/config.py`)', '',
            '| name | default | allowed | meaning |', '|---|---|---|---|']
    for name, p in BRIDGE_SCHEMA.items():
        if isinstance(p.default, list):
            default = '[' + ', '.join(_fmt(v) for v in p.default) + ']'
        else:
            default = _fmt(p.default)
        out.append(f'| `{name}` | {default} | {p.describe()} | {p.doc} |')
    return '\n'.join(out) + '\n'


def main() -> int:
    """Print the tables."""
    print(tables(), end='')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
