"""The package's layers: no module imports up the stack, and core stays free of ROS and CAN.

Layers, bottom to top (README, Layout): ``runtime`` (child processes and real-time
scheduling, standard library only) and ``core`` (numpy only) <- ``drive`` (CAN, CiA 402)
<- ``sim`` (simulated drives and plant, built on the drive's protocol tables) <- ``ros`` (the
nodes) <- ``tools`` (command-line tools, the demo); ``io`` (bags, rosbags only) stands on
``core`` alone and only ``ros`` and ``tools`` import it. Every import of every module
(module level or inside a function, absolute or relative, and
``importlib.import_module('rmpc_controller...')``) is read with ast and must point to its
own package or one listed for it in :data:`MAY_IMPORT`.
"""

import ast
from pathlib import Path
import subprocess
import sys

import pytest

REPO = Path(__file__).resolve().parents[2]
PKG = REPO / 'rmpc_controller'

#: package -> the packages of rmpc_controller its modules may import (besides itself)
MAY_IMPORT = {
    'runtime': set(),
    'core': set(),
    'io': {'core'},
    'drive': {'core', 'runtime'},
    'sim': {'core', 'drive', 'runtime'},
    'ros': {'core', 'io', 'drive', 'sim', 'runtime'},
    'tools': {'core', 'io', 'drive', 'sim', 'ros', 'runtime'},
}
#: packages whose modules may import rclpy and ROS interface packages
ROS_PACKAGES = {'ros', 'tools'}
#: package -> third-party modules that importing any of its modules must not load
NOT_LOADED = {
    'runtime': ('rclpy', 'can', 'canopen', 'matplotlib', 'rosbags', 'numpy'),
    'core': ('rclpy', 'can', 'canopen', 'matplotlib', 'rosbags'),
    'io': ('rclpy', 'can', 'canopen', 'matplotlib'),
    'drive': ('rclpy', 'matplotlib', 'rosbags'),
    'sim': ('rclpy', 'matplotlib', 'rosbags'),
}

FILES = sorted(PKG.rglob('*.py'))


def module_name(path: Path) -> str:
    parts = path.relative_to(REPO).with_suffix('').parts
    return '.'.join(parts[:-1] if parts[-1] == '__init__' else parts)


def imports(path: Path) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import in ``path``, relative ones resolved."""
    name = module_name(path)
    package = name if path.name == '__init__.py' else name.rpartition('.')[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split('.')
                base = base[:len(base) - (node.level - 1)]
                mod = '.'.join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ''
            # `from rmpc_controller import core` imports the package core
            out += [(node.lineno, f'{mod}.{a.name}' if mod == 'rmpc_controller' else mod)
                    for a in node.names]
        elif (isinstance(node, ast.Call) and node.args
              and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)
              and getattr(node.func, 'attr', getattr(node.func, 'id', None))
              in ('import_module', '__import__')):
            out.append((node.lineno, node.args[0].value))
    return out


def layer(module: str) -> str | None:
    """Return the layer (sub-package of rmpc_controller) of a module, None outside it."""
    parts = module.split('.')
    if parts[0] != 'rmpc_controller':
        return None
    return parts[1] if len(parts) > 1 else ''


def is_ros(module: str) -> bool:
    top = module.split('.')[0]
    return top in ('rclpy', 'rcl_interfaces', 'builtin_interfaces', 'rosidl_runtime_py') \
        or top.endswith(('_msgs', '_srvs'))


def test_every_module_is_in_a_layer():
    assert len(FILES) > 30
    for path in FILES:
        own = layer(module_name(path))
        assert own in MAY_IMPORT or module_name(path) == 'rmpc_controller', \
            f'{path.relative_to(REPO)} is in no layer; add its package to MAY_IMPORT'


def violations(path: Path) -> list[str]:
    """Return the imports of ``path`` that run up the stack or reach ROS outside ros/, tools/."""
    own = layer(module_name(path))
    allowed = MAY_IMPORT.get(own, set()) | {own}
    found = imports(path)
    bad = [f'line {line}: {mod}' for line, mod in found
           if layer(mod) is not None and layer(mod) not in allowed]
    bad += [f'line {line}: {mod} (ROS only in {sorted(ROS_PACKAGES)})'
            for line, mod in found if is_ros(mod) and own not in ROS_PACKAGES]
    return bad


@pytest.mark.parametrize('path', FILES, ids=lambda p: str(p.relative_to(PKG)))
def test_no_import_runs_up_the_stack(path):
    bad = violations(path)
    assert not bad, f'{path.relative_to(REPO)} imports up the stack: {bad}'


@pytest.mark.parametrize('package, source, bad', [
    ('ros', 'from . import conversions', False),
    ('ros', 'from ..io.bagio import open_any', False),
    ('ros', 'from .. import tools', True),
    ('ros', 'from ..tools import plot', True),
    ('ros', 'def f():\n    from rmpc_controller.tools.plot import plot_run', True),
    ('ros', "importlib.import_module('rmpc_controller.tools.demo')", True),
    ('sim', 'from rmpc_controller.drive.cia402 import State', False),
    ('drive', 'from rmpc_controller.sim.plant import Road', True),
    ('io', 'from rmpc_controller.drive import od', True),
    ('core', 'if True:\n    import rmpc_controller.io.bagio', True),
    ('core', 'from rclpy.node import Node', True),
    ('drive', 'from std_msgs.msg import Header', True),
])
def test_the_rule_sees_relative_function_level_and_dynamic_imports(monkeypatch, package,
                                                                   source, bad):
    monkeypatch.setattr(Path, 'read_text', lambda self: source)
    assert bool(violations(PKG / package / 'fake.py')) is bad


def _modules(package: str) -> list[str]:
    return sorted(module_name(p) for p in (PKG / package).glob('*.py'))


CHECK = """
import importlib, sys
importlib.import_module(sys.argv[1])
forbidden = sys.argv[2].split(',')
loaded = sorted(m for m in forbidden if m in sys.modules)
if loaded:
    sys.exit('importing %s loaded: %s' % (sys.argv[1], ', '.join(loaded)))
"""


@pytest.mark.processes
@pytest.mark.parametrize('module, forbidden', [
    (m, forbidden) for package, forbidden in NOT_LOADED.items() for m in _modules(package)])
def test_module_loads_no_forbidden_third_party_module(module, forbidden):
    proc = subprocess.run([sys.executable, '-c', CHECK, module, ','.join(forbidden)],
                          cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
