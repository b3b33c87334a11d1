"""Start one robot: the CAN bridge, the controller and, with ``record:=true``, the recorder.

    ros2 launch rmpc_controller rmpc.launch.py robot:=rob1|rob2 [namespace:=]
        [params_file:=<share>/config/<robot>.yaml] [use_sim_time:=false] [log_level:=info]
        [can_interface:=socketcan] [can_channel:=can0] [use_stamped_cmd_vel:=false]
        [record:=false]

Each node reads its section of ``params_file`` (default ``config/<robot>.yaml``, installed to
``share/rmpc_controller/config``; its sections are keyed ``/**/<node>`` so that they apply
under any ``namespace``, as Nav2's bringup does); the arguments below are given on top of the
file and so replace its values of the same name. Their defaults are the values in both robot
files (``test/system/test_launch.py`` keeps them equal). Under ``namespace:=rob1`` every topic and
service is the robot's own (``/rob1/odom``, ...) and the frames are ``rob1/odom`` and
``rob1/base_link``. ``rmpc_record`` writes its bag to ``rmpc_<date>_<time>/`` in the
directory ``ros2 launch`` was started from.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue
from launch_ros.substitutions import FindPackageShare

PACKAGE = 'rmpc_controller'
#: the robots with a parameter file config/<robot>.yaml
ROBOTS = ['rob1', 'rob2']


def generate_launch_description():
    robot = LaunchConfiguration('robot')
    can_interface = LaunchConfiguration('can_interface')
    can_channel = LaunchConfiguration('can_channel')
    use_stamped_cmd_vel = LaunchConfiguration('use_stamped_cmd_vel')
    record = LaunchConfiguration('record')
    namespace = LaunchConfiguration('namespace')
    params_file = LaunchConfiguration('params_file')
    use_sim_time = LaunchConfiguration('use_sim_time')
    log_level = LaunchConfiguration('log_level')

    # share/rmpc_controller/config/<robot>.yaml
    robot_file = [PathJoinSubstitution([FindPackageShare(PACKAGE), 'config', robot]), '.yaml']
    # Typed, so that e.g. can_channel:=0 (a Kvaser channel) stays the string '0'.
    stamped = ParameterValue(use_stamped_cmd_vel, value_type=bool)
    sim_time = ParameterValue(use_sim_time, value_type=bool)
    ros_arguments = ['--log-level', log_level]

    return LaunchDescription([
        DeclareLaunchArgument(
            'robot', default_value='rob1', choices=ROBOTS,
            description='robot whose parameter file config/<robot>.yaml all nodes read'),
        DeclareLaunchArgument(
            'namespace', default_value='',
            description='namespace of every node, topic and service (rob1: /rob1/odom, ...) '
                        'and prefix of the frames (rob1/odom, rob1/base_link)'),
        DeclareLaunchArgument(
            'params_file', default_value=robot_file,
            description='parameter file of all nodes (sections keyed /**/<node>)'),
        DeclareLaunchArgument(
            'use_sim_time', default_value='false', choices=['true', 'false'],
            description="use /clock (a simulator or a bag) as every node's time"),
        DeclareLaunchArgument(
            'log_level', default_value='info',
            choices=['debug', 'info', 'warn', 'error', 'fatal'],
            description='log level of every node'),
        DeclareLaunchArgument(
            'can_interface', default_value='socketcan',
            description='python-can interface of the bridge (socketcan, kvaser, ...)'),
        DeclareLaunchArgument(
            'can_channel', default_value='can0',
            description="python-can channel of the bridge (can0; with kvaser e.g. '0')"),
        DeclareLaunchArgument(
            'use_stamped_cmd_vel', default_value='false', choices=['true', 'false'],
            description='geometry_msgs/TwistStamped instead of Twist on cmd_vel '
                        '(controller and bridge)'),
        DeclareLaunchArgument(
            'record', default_value='false', choices=['true', 'false'],
            description='also start rmpc_record (rosbag2, mcap, in rmpc_<date>_<time>/)'),
        Node(
            package=PACKAGE, executable='rmpc_can_bridge', name='rmpc_can_bridge',
            namespace=namespace, output='screen', ros_arguments=ros_arguments,
            parameters=[params_file, {
                'can_interface': ParameterValue(can_interface, value_type=str),
                'can_channel': ParameterValue(can_channel, value_type=str),
                'use_stamped_cmd_vel': stamped,
                'use_sim_time': sim_time,
            }]),
        Node(
            package=PACKAGE, executable='rmpc_node', name='rmpc_node', namespace=namespace,
            output='screen', ros_arguments=ros_arguments,
            parameters=[params_file, {'use_stamped_cmd_vel': stamped,
                                      'use_sim_time': sim_time}]),
        Node(
            package=PACKAGE, executable='rmpc_record', name='rmpc_record', namespace=namespace,
            output='screen', ros_arguments=ros_arguments,
            parameters=[params_file, {'use_sim_time': sim_time}],
            condition=IfCondition(record)),
    ])
