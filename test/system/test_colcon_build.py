"""`colcon build` of the package into a temporary workspace, as on a ROS 2 machine.

Build, install and log bases are all under pytest's tmp_path; the test also checks
that the build wrote nothing into the source tree. colcon runs as ``python -m colcon`` with
the test's interpreter, as the README's robot steps run it with the venv's python (there
colcon is apt's, outside the venv).
"""

import ast
import configparser
import importlib.util
import os
from pathlib import Path
import subprocess
import sys

import pytest

REPO = Path(__file__).resolve().parents[2]
PKG = 'rmpc_controller'
SKIP_DIRS = {'.git', '.venv', '__pycache__', '.pytest_cache', '.ruff_cache'}
pytestmark = [pytest.mark.build, pytest.mark.processes, pytest.mark.slow]


def snapshot(root):
    """Return {relative path: (size, mtime_ns)} of the files under root."""
    files = {}
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames[:] = [d for d in dirnames if d not in SKIP_DIRS]
        for name in filenames:
            path = Path(dirpath, name)
            st = path.lstat()
            files[str(path.relative_to(root))] = (st.st_size, st.st_mtime_ns)
    return files


@pytest.fixture(scope='module')
def workspace(tmp_path_factory):
    """Run colcon build once for the module; return the install prefix of the package."""
    ws = tmp_path_factory.mktemp('colcon_ws')
    assert importlib.util.find_spec('colcon') is not None, f'{sys.executable} has no colcon'
    env = dict(os.environ)
    env['COLCON_HOME'] = str(ws / 'colcon_home')  # ignore any user defaults.yaml
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    before = snapshot(REPO)
    proc = subprocess.run(
        [
            sys.executable,
            '-m',
            'colcon',
            '--log-base',
            str(ws / 'log'),
            'build',
            '--base-paths',
            str(REPO),
            '--build-base',
            str(ws / 'build'),
            '--install-base',
            str(ws / 'install'),
            '--event-handlers',
            'console_direct-',
            'console_cohesion+',
        ],
        cwd=ws,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    after = snapshot(REPO)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert f'Finished <<< {PKG}' in proc.stdout, proc.stdout
    changed = sorted(set(before.items()) ^ set(after.items()))
    assert not changed, f'colcon build wrote into the source tree: {changed}'
    return ws / 'install' / PKG


def site_packages(prefix):
    found = sorted(prefix.glob('lib/python3*/site-packages'))
    assert len(found) == 1, found
    return found[0]


def console_scripts(prefix):
    """Console script names from the installed egg-info's entry_points.txt."""
    entry_points = sorted(site_packages(prefix).glob(f'{PKG}-*.egg-info/entry_points.txt'))
    assert len(entry_points) == 1, entry_points
    parser = configparser.ConfigParser()
    parser.read(entry_points[0])
    return sorted(parser['console_scripts'])


def test_share_files_installed(workspace):
    share = workspace / 'share'
    assert (share / 'ament_index' / 'resource_index' / 'packages' / PKG).is_file()
    assert (share / PKG / 'package.xml').read_text() == (REPO / 'package.xml').read_text()
    for config in sorted((REPO / 'config').glob('*.yaml')):
        assert (share / PKG / 'config' / config.name).is_file(), config.name


def test_console_scripts_installed_for_ros2_run(workspace):
    names = console_scripts(workspace)
    assert 'rmpc_sim' in names
    for name in names:
        script = workspace / 'lib' / PKG / name
        assert script.is_file(), script
        assert os.access(script, os.X_OK), script


def test_python_package_importable_from_install(workspace, tmp_path):
    env = dict(os.environ, PYTHONPATH=str(site_packages(workspace)))
    proc = subprocess.run(
        [sys.executable, '-c', 'import rmpc_controller.core.chained as m; print(m.__file__)'],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert Path(proc.stdout.strip()).is_relative_to(workspace), proc.stdout


def test_installed_rmpc_sim_runs(workspace, tmp_path):
    env = dict(os.environ, PYTHONPATH=str(site_packages(workspace)), MPLBACKEND='Agg')
    proc = subprocess.run(
        [str(workspace / 'lib' / PKG / 'rmpc_sim'), '--help'],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr


def launch_file_names():
    """Return the executables and robots that launch/rmpc.launch.py names (read with ast)."""
    tree = ast.parse((REPO / 'launch' / 'rmpc.launch.py').read_text())
    executables = sorted(
        kw.value.value for node in ast.walk(tree) if isinstance(node, ast.Call)
        for kw in node.keywords if kw.arg == 'executable')
    robots = next(ast.literal_eval(node.value) for node in tree.body
                  if isinstance(node, ast.Assign) and node.targets[0].id == 'ROBOTS')
    return executables, robots


def test_launch_file_and_what_it_starts_installed(workspace):
    share = workspace / 'share' / PKG
    installed = share / 'launch' / 'rmpc.launch.py'
    assert installed.read_text() == (REPO / 'launch' / 'rmpc.launch.py').read_text()
    executables, robots = launch_file_names()
    assert executables and robots
    for name in executables:
        script = workspace / 'lib' / PKG / name
        assert script.is_file() and os.access(script, os.X_OK), script
    for robot in robots:
        assert (share / 'config' / f'{robot}.yaml').is_file(), robot


def test_executables_run_with_the_building_interpreter(workspace):
    """The #! line is the python colcon ran with (on the robot: the venv's, for ros2 run)."""
    for name in console_scripts(workspace):
        first = (workspace / 'lib' / PKG / name).read_text().splitlines()[0]
        assert first == f'#!{sys.executable}', (name, first)
