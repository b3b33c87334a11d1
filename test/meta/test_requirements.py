"""The robot's requirements file accepts apt's versions, and the development pins lie inside it.

requirements.txt pins the development set; requirements-robot.txt holds ranges for the venv
beside apt's ROS 2 Jazzy (README, "Running on a robot"); scripts/ubuntu-24.04-apt.txt lists
the apt versions that scripts/robot_env_test.sh installs as the stand-in system packages.
"""

from pathlib import Path

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
import pytest

REPO = Path(__file__).resolve().parents[2]
#: Ubuntu 24.04's versions of the Python packages apt's ROS 2 Jazzy is built with
UBUNTU_2404 = {'numpy': '1.26.4', 'scipy': '1.11.4', 'matplotlib': '3.6.3', 'pyyaml': '6.0.1'}
#: requirements.txt's pins that are not run-time packages of the robot
NOT_RUNTIME = {'pip', 'setuptools', 'wheel', 'colcon-common-extensions', 'catkin-pkg',
               'pytest', 'pytest-xdist', 'execnet', 'ruff'}


def read(name):
    """Return {canonical name: Requirement} of a requirements file (-r lines skipped)."""
    out = {}
    for line in (REPO / name).read_text().splitlines():
        line = line.split('#')[0].strip()
        if line and not line.startswith('-'):
            req = Requirement(line)
            out[canonicalize_name(req.name)] = req
    return out


def pin(req):
    (spec,) = req.specifier
    assert spec.operator == '==', req
    return spec.version


def test_robot_file_accepts_ubuntu_2404s_versions():
    robot = read('requirements-robot.txt')
    for name, version in UBUNTU_2404.items():
        assert name in robot, f'requirements-robot.txt does not name {name}'
        assert robot[name].specifier.contains(version), (name, version, robot[name])


def test_stand_in_installs_ubuntu_2404s_versions_inside_the_robot_ranges():
    apt = read('scripts/ubuntu-24.04-apt.txt')
    robot = read('requirements-robot.txt')
    for name, version in UBUNTU_2404.items():
        assert pin(apt[name]) == version, name
    for name, req in apt.items():
        if name in robot:
            assert robot[name].specifier.contains(pin(req)), (name, req, robot[name])


def test_robot_file_has_every_runtime_package_and_no_ros_package():
    dev = read('requirements.txt')
    robot = read('requirements-robot.txt')
    runtime = {n for n in dev if n not in NOT_RUNTIME and not n.startswith('ros-')}
    assert set(robot) == runtime
    assert not any(n.startswith('ros-') or n == 'rclpy' for n in robot)


@pytest.mark.parametrize('name', sorted(read('requirements-robot.txt')))
def test_development_pin_lies_inside_the_robot_range(name):
    dev, robot = read('requirements.txt'), read('requirements-robot.txt')
    assert robot[name].specifier.contains(pin(dev[name])), (dev[name], robot[name])
    assert robot[name].specifier.contains(UBUNTU_2404.get(name, pin(dev[name])))


def test_robot_test_file_pins_the_development_test_tools():
    dev, tools = read('requirements.txt'), read('requirements-robot-test.txt')
    assert set(tools) == {'pytest', 'pytest-xdist', 'execnet', 'ruff'}
    for name, req in tools.items():
        assert pin(req) == pin(dev[name]), name
    assert '-r requirements-robot.txt' in (REPO / 'requirements-robot-test.txt').read_text()
