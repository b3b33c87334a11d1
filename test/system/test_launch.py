"""launch/rmpc.launch.py, read with ast (the launch packages are not on the package index).

What can be checked without ``launch``/``launch_ros``: the file is valid Python; it declares
the robot's arguments and Nav2 bringup's (namespace, params_file, use_sim_time, log_level)
and uses every one; each executable it starts is a console script
of setup.py, named as its section of the robot files; the parameter file it names exists for
every robot it accepts and is installed by setup.py; the values it gives on top of the file
are parameters of that node, of the node's type, defaulting to the robot files' values; the
robot files' sections are valid for their nodes; the README's robot section says the same.
``test/system/test_colcon_build.py`` checks that ``colcon build`` installs the launch file, the
parameter files and the executables.
"""

import ast
from fnmatch import fnmatch
from pathlib import Path
import re

import pytest
import yaml

from rmpc_controller.core.config import ControllerConfig
from rmpc_controller.drive.config import BridgeConfig
from rmpc_controller.ros.params import NodeParams
from rmpc_controller.ros.recorder_node import RecorderConfig

REPO = Path(__file__).resolve().parents[2]
LAUNCH = REPO / 'launch' / 'rmpc.launch.py'
PKG = 'rmpc_controller'
#: the launch arguments: the robot's, and those of Nav2's bringup
ARGUMENTS = {'robot', 'can_interface', 'can_channel', 'record', 'use_stamped_cmd_vel',
             'namespace', 'params_file', 'use_sim_time', 'log_level'}
#: parameters every node has (rclpy declares them), given on top of the file
COMMON = {'use_sim_time'}
#: executable -> the configurations of its parameters
NODE_CONFIGS = {
    'rmpc_can_bridge': (BridgeConfig,),
    'rmpc_node': (ControllerConfig, NodeParams),
    'rmpc_record': (RecorderConfig,),
}


def call_name(node):
    func = node.func
    return func.id if isinstance(func, ast.Name) else getattr(func, 'attr', None)


def keyword(call, name):
    return next((kw.value for kw in call.keywords if kw.arg == name), None)


class LaunchFile:
    """The parts of launch/rmpc.launch.py the tests look at."""

    def __init__(self, path=LAUNCH):
        self.text = path.read_text()
        self.tree = ast.parse(self.text, filename=str(path))
        self.constants = {}
        for node in self.tree.body:
            if isinstance(node, ast.Assign) and len(node.targets) == 1:
                try:
                    self.constants[node.targets[0].id] = ast.literal_eval(node.value)
                except ValueError:
                    pass
        funcs = [n for n in self.tree.body if isinstance(n, ast.FunctionDef)
                 and n.name == 'generate_launch_description']
        assert len(funcs) == 1, 'no top-level generate_launch_description()'
        self.function = funcs[0]
        # local names of generate_launch_description(): name -> expression
        self.local = {n.targets[0].id: n.value for n in self.function.body
                      if isinstance(n, ast.Assign) and isinstance(n.targets[0], ast.Name)}
        self.calls = [n for n in ast.walk(self.tree) if isinstance(n, ast.Call)]

    def resolve(self, node):
        """Follow local names to their expression."""
        while isinstance(node, ast.Name) and node.id in self.local:
            node = self.local[node.id]
        return node

    def value(self, node):
        """Value of a constant, a module constant or a local name bound to one."""
        node = self.resolve(node)
        if isinstance(node, ast.Name):
            return self.constants[node.id]
        return ast.literal_eval(node)

    def configuration(self, node):
        """Name of the argument a LaunchConfiguration(...) (or a name bound to one) reads."""
        node = self.resolve(node)
        if isinstance(node, ast.Call) and call_name(node) == 'LaunchConfiguration':
            return self.value(node.args[0])
        return None

    def arguments(self):
        """Return {declared argument name: its DeclareLaunchArgument call}."""
        return {self.value(c.args[0]): c for c in self.calls
                if call_name(c) == 'DeclareLaunchArgument'}

    def nodes(self):
        """Return {executable: its Node call}."""
        return {self.value(keyword(c, 'executable')): c for c in self.calls
                if call_name(c) == 'Node'}

    def parameters(self, node_call):
        """(parameter files, {name: value expression}) of a Node call."""
        files, overrides = [], {}
        for item in self.resolve(keyword(node_call, 'parameters')).elts:
            item = self.resolve(item)
            if isinstance(item, ast.Dict):
                overrides.update({self.value(k): v for k, v in zip(item.keys, item.values)})
            else:
                files.append(item)
        return files, overrides

    def file_template(self, node):
        """'config/{robot}.yaml' from [PathJoinSubstitution([FindPackageShare(PKG), ...]), ...].

        The template is relative to the package's share directory; ``{name}`` stands for the
        launch argument ``name``.
        """
        parts = []
        for item in self.resolve(node).elts:
            item = self.resolve(item)
            if isinstance(item, ast.Call) and call_name(item) == 'PathJoinSubstitution':
                first, *rest = item.args[0].elts
                assert call_name(first) == 'FindPackageShare', ast.dump(first)
                assert self.value(first.args[0]) == PKG
                parts.append('/'.join(self.piece(e) for e in rest))
            else:
                parts.append(self.piece(item))
        return ''.join(parts)

    def piece(self, node):
        arg = self.configuration(node)
        return '{' + arg + '}' if arg else self.value(node)


def setup_py():
    """(console script names, [(install directory, [glob patterns])]) of setup.py (ast)."""
    tree = ast.parse((REPO / 'setup.py').read_text())
    names = {}
    for node in tree.body:
        if isinstance(node, ast.Assign) and isinstance(node.targets[0], ast.Name):
            try:
                names[node.targets[0].id] = ast.literal_eval(node.value)
            except ValueError:
                pass

    def evaluate(node):
        if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Add):
            return evaluate(node.left) + evaluate(node.right)
        if isinstance(node, ast.Name):
            return names[node.id]
        if isinstance(node, ast.Call) and call_name(node) in ('sorted', 'glob'):
            inner = evaluate(node.args[0])
            return inner if isinstance(inner, list) else [inner]
        if isinstance(node, ast.List):
            return [evaluate(e) for e in node.elts]
        return ast.literal_eval(node)

    setup_call = next(n for n in ast.walk(tree) if isinstance(n, ast.Call)
                      and call_name(n) == 'setup')
    data_files = [(evaluate(t.elts[0]), evaluate(t.elts[1]))
                  for t in keyword(setup_call, 'data_files').elts]
    scripts = [entry.split('=')[0].strip() for entry in names['console_scripts']]
    return scripts, data_files


def installed_to(relative_path):
    """Directories under the prefix that setup.py installs the repo file to."""
    _, data_files = setup_py()
    return [dest for dest, patterns in data_files
            if any(fnmatch(relative_path, p) for p in patterns)]


def robot_file(robot):
    """Sections of config/<robot>.yaml by node name; every key must be '/**/<node>'."""
    data = yaml.safe_load((REPO / 'config' / f'{robot}.yaml').read_text())
    assert all(k.startswith('/**/') for k in data), f'{robot}.yaml: keys {list(data)}'
    return {k[len('/**/'):]: v for k, v in data.items()}


@pytest.fixture(scope='module')
def launch():
    return LaunchFile()


def test_launch_file_is_valid_python_and_installed():
    compile(LAUNCH.read_text(), str(LAUNCH), 'exec')
    assert installed_to('launch/rmpc.launch.py') == [f'share/{PKG}/launch']


def test_declares_the_robots_and_nav2s_arguments_and_uses_every_one(launch):
    declared = launch.arguments()
    assert set(declared) == ARGUMENTS
    used = {launch.configuration(c) for c in launch.calls
            if call_name(c) == 'LaunchConfiguration'}
    assert used == set(declared), f'declared, not used: {set(declared) - used}; ' \
        f'used, not declared: {used - set(declared)}'
    for name, call in declared.items():
        assert keyword(call, 'description') is not None, name
        assert keyword(call, 'default_value') is not None, name
    assert launch.value(keyword(declared['robot'], 'choices')) == launch.constants['ROBOTS']
    for flag in ('record', 'use_stamped_cmd_vel', 'use_sim_time'):
        assert launch.value(keyword(declared[flag], 'choices')) == ['true', 'false']


def test_starts_the_bridge_the_controller_and_on_record_the_recorder(launch):
    nodes = launch.nodes()
    assert set(nodes) == set(NODE_CONFIGS)
    scripts, _ = setup_py()
    for executable, call in nodes.items():
        assert executable in scripts, f'{executable} is not a console script of setup.py'
        assert launch.value(keyword(call, 'package')) == PKG
        # the node's own name, the section it reads in config/<robot>.yaml
        assert launch.value(keyword(call, 'name')) == executable
        condition = keyword(call, 'condition')
        if executable == 'rmpc_record':
            assert call_name(condition) == 'IfCondition'
            assert launch.configuration(condition.args[0]) == 'record'
        else:
            assert condition is None, executable


def test_every_parameter_file_exists_for_every_robot_and_is_installed(launch):
    robots = launch.constants['ROBOTS']
    assert robots == ['rob1', 'rob2']
    declared = launch.arguments()
    for executable, call in launch.nodes().items():
        files, _ = launch.parameters(call)
        assert len(files) == 1, executable
        # the file is the params_file argument, whose default is the robot's file
        assert launch.configuration(files[0]) == 'params_file', executable
        assert launch.configuration(keyword(call, 'namespace')) == 'namespace', executable
        template = launch.file_template(keyword(declared['params_file'], 'default_value'))
        assert template == 'config/{robot}.yaml', template
        for robot in robots:
            path = template.format(robot=robot)
            assert (REPO / path).is_file(), path
            assert installed_to(path) == [f'share/{PKG}/config'], path


def test_values_given_on_top_are_the_nodes_parameters_and_the_files_defaults(launch):
    declared = launch.arguments()
    for executable, call in launch.nodes().items():
        schema = {}
        for config in NODE_CONFIGS[executable]:
            schema.update(config.schema())
        _, overrides = launch.parameters(call)
        for name, expr in overrides.items():
            if name in COMMON:
                continue
            assert name in schema, f'{executable} has no parameter {name}'
            expr = launch.resolve(expr)
            # ParameterValue(LaunchConfiguration(<same name>), value_type=<the parameter's>)
            assert call_name(expr) == 'ParameterValue', (executable, name)
            assert launch.configuration(expr.args[0]) == name, (executable, name)
            value_type = keyword(expr, 'value_type').id
            assert value_type == type(schema[name].default).__name__, (executable, name)
            default = launch.value(keyword(declared[name], 'default_value'))
            for robot in launch.constants['ROBOTS']:
                in_file = robot_file(robot)[executable]['ros__parameters'][name]
                assert yaml.safe_load(default) == in_file, (robot, executable, name)
    bridge = set(launch.parameters(launch.nodes()['rmpc_can_bridge'])[1])
    controller = set(launch.parameters(launch.nodes()['rmpc_node'])[1])
    assert bridge == {'can_interface', 'can_channel', 'use_stamped_cmd_vel', *COMMON}
    assert controller == {'use_stamped_cmd_vel', *COMMON}


@pytest.mark.parametrize('robot', ['rob1', 'rob2'])
def test_robot_file_has_a_valid_section_for_every_node_started(robot):
    data = robot_file(robot)
    assert set(data) == set(NODE_CONFIGS)
    for executable, configs in NODE_CONFIGS.items():
        values = dict(data[executable]['ros__parameters'])
        for config in configs:
            config.from_dict({k: v for k, v in values.items() if k in config.schema()})
            for name in config.schema():
                values.pop(name, None)
        assert not values, f'{robot}.yaml: {executable} has no parameter(s) {sorted(values)}'


def test_readme_robot_section_matches_the_launch_file(launch):
    text = (REPO / 'README.md').read_text()
    m = re.search(r'^## Running on a robot\n(.*?)^## ', text, re.S | re.M)
    assert m, 'README.md lacks the "## Running on a robot" section'
    section = m.group(1)
    assert 'ros2 launch rmpc_controller rmpc.launch.py' in section
    declared = launch.arguments()
    for name, call in declared.items():
        assert f'{name}:=' in section, f'README robot section lacks the argument {name}'
        if name == 'params_file':   # a substitution: config/<robot>.yaml of the share dir
            continue
        default = launch.value(keyword(call, 'default_value'))
        assert f'{name}:={default}' in section or f'default {default}' in section, name
    for robot in launch.constants['ROBOTS']:
        assert f'config/{robot}.yaml' in section, robot
    for step in ('--system-site-packages', 'requirements-robot.txt', 'python -m colcon build',
                 'source /opt/ros/jazzy/setup.bash', 'scripts/robot_env_test.sh'):
        assert step in section, step
