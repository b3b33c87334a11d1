"""The code's shape, read with ast: short functions, short argument lists, no private reach.

- no function body over 80 lines (docstring excluded) in ``core/`` and ``drive/``;
- no function with more than 12 parameters in ``core/solver/``;
- no module imports another module's private names (``from m import _x``, ``m._x``);
- the wheel geometry and the limits have their defaults in ``core/robot.py`` only;
- each seam with two implementations has a Protocol both implement.
"""

import ast
import inspect
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
PKG = REPO / 'rmpc_controller'
FILES = sorted(PKG.rglob('*.py'))
MAX_BODY = 80
MAX_PARAMS = 12


def _functions(path: Path):
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            yield node


def _body_lines(fn: ast.FunctionDef) -> int:
    body = fn.body
    first = body[0]
    if len(body) > 1 and isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) \
            and isinstance(first.value.value, str):
        first = body[1]
    return fn.end_lineno - first.lineno + 1


def _n_params(fn: ast.FunctionDef) -> int:
    a = fn.args
    return len(a.posonlyargs) + len(a.args) + len(a.kwonlyargs) + bool(a.vararg) + bool(a.kwarg)


def _rel(path: Path) -> str:
    return str(path.relative_to(PKG))


def test_no_function_body_is_longer_than_80_lines_in_core_and_drive():
    long = [f'{_rel(p)}:{fn.lineno} {fn.name} ({_body_lines(fn)} lines)'
            for p in FILES if _rel(p).split('/')[0] in ('core', 'drive')
            for fn in _functions(p) if _body_lines(fn) > MAX_BODY]
    assert not long, long


def test_no_function_of_the_solver_takes_more_than_12_parameters():
    solver = [p for p in FILES if _rel(p).startswith('core/solver/')]
    assert len(solver) >= 8
    many = [f'{_rel(p)}:{fn.lineno} {fn.name} ({_n_params(fn)})'
            for p in solver for fn in _functions(p) if _n_params(fn) > MAX_PARAMS]
    assert not many, many


def _private(name: str) -> bool:
    return name.startswith('_') and not name.startswith('__')


def private_reach(path: Path) -> list[str]:
    """``from <rmpc module> import _x`` and ``<imported rmpc module>._x`` in ``path``."""
    tree = ast.parse(path.read_text(), str(path))
    modules, out = set(), []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            modules |= {a.asname or a.name.split('.')[0] for a in node.names
                        if a.name.startswith('rmpc_controller')}
        elif isinstance(node, ast.ImportFrom) and (
                node.level or (node.module or '').startswith('rmpc_controller')):
            out += [f'{node.lineno}: from {node.module} import {a.name}'
                    for a in node.names if _private(a.name)]
            modules |= {a.asname or a.name for a in node.names}
    out += [f'{node.lineno}: {node.value.id}.{node.attr}' for node in ast.walk(tree)
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
            and node.value.id in modules and _private(node.attr)]
    return out


def test_no_module_imports_another_modules_private_names():
    found = {_rel(p): v for p in FILES if (v := private_reach(p))}
    assert not found, found


def test_the_private_reach_check_finds_both_forms(tmp_path):
    probe = tmp_path / 'probe.py'
    probe.write_text('from rmpc_controller.core import rmpc\n'
                     'from rmpc_controller.tools.demo import _x\n'
                     'y = rmpc._shift\nz = rmpc.RMPC\n')
    assert [r.split(': ')[1] for r in private_reach(probe)] == [
        'from rmpc_controller.tools.demo import _x', 'rmpc._shift']


def _robot_names() -> set[str]:
    from rmpc_controller.core.robot import DriveLimits, WheelGeometry
    return set(WheelGeometry.schema()) | set(DriveLimits.schema())


def geometry_defaults(path: Path, names: set[str]) -> list[str]:
    """Places in ``path`` that write a default of a robot field by hand.

    A dataclass field of that name, a function parameter of that name with a literal
    default, a command-line option of that name with a literal default.
    """
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) \
                and node.target.id in names and node.value is not None:
            out.append(f'{node.lineno}: field {node.target.id}')
        elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            a = node.args
            pos = a.posonlyargs + a.args
            pairs = list(zip(pos[len(pos) - len(a.defaults):], a.defaults)) + \
                list(zip(a.kwonlyargs, a.kw_defaults))
            out += [f'{node.lineno}: {node.name}({arg.arg}={d.value!r})' for arg, d in pairs
                    if arg.arg in names and isinstance(d, ast.Constant) and d.value is not None]
        elif isinstance(node, ast.Call) and getattr(node.func, 'attr', '') == 'add_argument' \
                and node.args and isinstance(node.args[0], ast.Constant) \
                and str(node.args[0].value).lstrip('-').replace('-', '_') in names:
            out += [f'{node.lineno}: option {node.args[0].value}' for k in node.keywords
                    if k.arg == 'default' and isinstance(k.value, ast.Constant)]
    return out


def test_no_geometry_default_is_written_twice():
    names = _robot_names()
    assert {'wheel_radius', 'wheel_separation', 'gear_ratio', 'encoder_lines', 'v_max',
            'omega_max', 'a_max'} <= names
    found = {_rel(p): v for p in FILES if _rel(p) != 'core/robot.py'
             and (v := geometry_defaults(p, names))}
    assert not found, found
    assert geometry_defaults(PKG / 'core' / 'robot.py', names)   # the check sees them there


def _members(protocol) -> set[str]:
    own = set(vars(protocol)) | set(getattr(protocol, '__annotations__', {}))
    return {m for m in own if not m.startswith('_')}


def _has(cls, name: str) -> bool:
    if hasattr(cls, name):
        return True
    # an attribute set in __init__ (self.name = ...)
    src = inspect.getsource(cls)
    return f'self.{name} =' in src or f'self.{name}:' in src


def _seams():
    from rmpc_controller.drive.base import DiffDriveBase, WheelBase
    from rmpc_controller.drive.can_process import CanProcess
    from rmpc_controller.sim.plant import SimulatedBase, SimulatedRobot
    from rmpc_controller.sim.sim_process import SimProcess
    from rmpc_controller.tools.stack.interface import Stack
    from rmpc_controller.tools.stack.processes import ProcStack
    from rmpc_controller.tools.stack.threads import ThreadStack
    return [(WheelBase, (DiffDriveBase, CanProcess)),
            (SimulatedRobot, (SimulatedBase, SimProcess)),
            (Stack, (ThreadStack, ProcStack))]


@pytest.mark.parametrize('index', range(3))
def test_each_seam_has_a_protocol_that_both_sides_implement(index):
    protocol, classes = _seams()[index]
    members = _members(protocol)
    assert len(members) >= 4, protocol
    for cls in classes:
        missing = sorted(m for m in members if not _has(cls, m))
        assert not missing, f'{cls.__name__} lacks {missing} of {protocol.__name__}'
        for name in members:
            want = getattr(protocol, name, None)
            have = getattr(cls, name, None)
            if inspect.isfunction(want) and inspect.isfunction(have):
                need = [p for p in inspect.signature(want).parameters.values()
                        if p.default is inspect.Parameter.empty]
                params = inspect.signature(have).parameters
                assert all(p.name in params for p in need), (cls.__name__, name)
