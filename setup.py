"""ament_python build script for rmpc_controller.

Dependencies: requirements.txt (development pins), requirements-robot.txt (the robot, beside
apt's ROS 2), package.xml (rosdep keys).
"""

from glob import glob

from setuptools import find_packages, setup

package_name = 'rmpc_controller'

# Console scripts: installed to lib/<package> so `ros2 run rmpc_controller <name>` finds them.
# Add new entries here as 'name = module:function'.
console_scripts = [
    'rmpc_sim = rmpc_controller.tools.sim_cli:main',
    'rmpc_disturbance_bound = rmpc_controller.tools.disturbance_bound:main',
    'rmpc_bench = rmpc_controller.tools.bench:main',
    'rmpc_node = rmpc_controller.ros.controller_node:main',
    'rmpc_unicycle_sim = rmpc_controller.ros.unicycle_sim_node:main',
    'rmpc_can_bridge = rmpc_controller.ros.can_bridge_node:main',
    'rmpc_drive_sim = rmpc_controller.ros.drive_sim_node:main',
    'rmpc_record = rmpc_controller.ros.recorder_node:main',
    'rmpc_plot = rmpc_controller.tools.plot:main',
    'rmpc_demo = rmpc_controller.tools.demo:main',
    'rmpc_faults = rmpc_controller.tools.faults:main',
    'rmpc_compile = rmpc_controller.tools.compile_kernel:main',
]

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', sorted(glob('config/*.yaml'))),
        # ros2 launch rmpc_controller rmpc.launch.py (test/system/test_launch.py)
        ('share/' + package_name + '/launch', sorted(glob('launch/*.launch.py'))),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='rmpc_controller maintainers',
    maintainer_email='maintainer@example.com',
    description='Robust MPC with a primal-dual neural network for a differential-drive base.',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': console_scripts,
    },
)
