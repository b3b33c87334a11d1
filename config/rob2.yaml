# ROS 2 parameters of Rob2: ros2 launch rmpc_controller rmpc.launch.py robot:=rob2, or
# ros2 run rmpc_controller <node> --ros-args --params-file config/rob2.yaml.
# Each node reads its own section (rmpc_can_bridge, rmpc_node, rmpc_record), keyed
# '/**/<node>' so that it applies under any namespace (ros2 run ... -r __ns:=/rob1, or the
# launch file's namespace argument), as Nav2's parameter files are. The launch file
# gives can_interface, can_channel and use_stamped_cmd_vel on top of this file; its defaults
# are the values here.
/**/rmpc_can_bridge:
  ros__parameters:
    # bus: socketcan on can0 (Kvaser USB via SocketCAN); or can_interface: kvaser, can_channel: '0'
    can_interface: socketcan
    can_channel: can0
    can_bitrate: 500000
    left_node_id: 1
    right_node_id: 2
    master_node_id: 127
    eds_path: ''                  # empty: the built-in object dictionary
    expected_vendor_id: 154       # 0x9A, Elmo Motion Control
    expected_product_code: 0      # 0: not checked
    # geometry and encoders
    wheel_radius: 0.195
    wheel_separation: 0.45
    gear_ratio: 85.33
    encoder_lines: 2048           # counts per motor turn = 4 x lines
    left_sign: 1
    right_sign: -1
    # limits
    v_max: 0.5
    omega_max: 0.5
    a_max: 5.0                    # wheel acceleration [m/s^2]
    quick_stop_deceleration: 10.0
    # timing [s]
    sync_period: 0.01
    tpdo_timeout: 0.004
    max_missed_tpdo: 10
    # heartbeats at 20 Hz: the 0.35 s timeouts need 6 lost in a row (docs/faults.md)
    master_heartbeat_period: 0.05
    drive_heartbeat_period: 0.05
    drive_heartbeat_timeout: 0.35
    consumer_heartbeat_time: 0.35
    cmd_vel_timeout: 0.5
    sdo_timeout: 0.3
    boot_timeout: 2.0
    max_fault_reset_attempts: 3
    fault_reset_timeout: 0.3
    stop_timeout: 2.0
    zero_speed_threshold: 0.005
    auto_enable: true
    # ROS side
    use_stamped_cmd_vel: false
    odom_frame_id: odom
    base_frame_id: base_link
    left_wheel_joint: left_wheel_joint
    right_wheel_joint: right_wheel_joint
    pose_covariance_diagonal: [0.001, 0.001, 1000000.0, 1000000.0, 1000000.0, 0.01]
    twist_covariance_diagonal: [0.001, 0.001, 1000000.0, 1000000.0, 1000000.0, 0.01]
    diagnostics_period: 1.0
    # SCHED_FIFO priority of the CAN loop (SYNC, heartbeats, receive), as ros2_control's
    # thread_priority; needs an rtprio limit (docs/faults.md: real-time priority), else it warns
    thread_priority: 50

# The controller. Control parameters are the same on both robots (Sec. VI of the paper);
# defaults and ranges: rmpc_controller/core/config.py and docs/parameters.md.
/**/rmpc_node:
  ros__parameters:
    period: 0.1
    # SCHED_FIFO priority of the MPC tick; 0: the normal scheduler (at FIFO, rmpc_node's exit
    # on SIGTERM hung once in Fast DDS's shutdown on the test machine)
    thread_priority: 0
    # the MPC starts from the pose predicted for when its command reaches the wheels: the
    # odometry's age and the tick's own time are measured; input_delay is the rest, from
    # cmd_vel to the wheels following (the bridge's next SYNC, the drive's response)
    latency_compensation: true
    input_delay: 0.03
    # error-driven excitation: both subsystems track the minimum-time (Reeds-Shepp) path to
    # the goal, re-planned every tick; near the goal a turn on the spot, then along the axis
    # (docs/design.md, Differences 9)
    excitation: error
    reference: shortest_path
    path_hysteresis: 0.05
    align_radius: 0.1
    align_exit_radius: 0.5
    align_lateral: 0.045
    align_exit_lateral: 0.05
    # holding the goal: the lateral error in both QPs, a push beyond align_max_lateral
    # answered by the line of sight (docs/design.md, "Holding the goal")
    align_max_lateral: 0.2
    hold_lateral: 0.05
    hold_q_lateral: 15.0
    hold_q_xi1: 3.0
    # under a disturbance (the running mean of the one-tick prediction miss above
    # hold_policy_engage since the goal was held), within hold_policy_radius, the plan of the
    # optimal hold policy for noise hold_policy_noise is the reference instead (docs/design.md,
    # "Holding the goal under a disturbance"); solved once per velocity box, then cached
    hold_policy: true
    hold_policy_noise: 0.04
    hold_policy_position_weight: 2.0
    hold_policy_radius: 0.35
    hold_policy_engage: 0.01
    hold_policy_q: 30.0
    # reference: line_of_sight (the heading tracks the line of sight; with align_radius 0.02,
    # align_exit_radius 0.04, q_x1 0.1) and its parameters, also those of the way back
    los_rate_fraction: 0.5
    reverse_hysteresis: 0.3
    backoff_distance: 0.45
    backoff_lateral: 0.12
    backoff_angle: 0.4
    # the paper's clock excitation (excitation: clock) and its options
    excitation_lambda: 0.75
    excitation_alpha: 0.3
    excitation_sign: auto
    heading_mode: reference
    scaling: exp
    rearm_distance: 0.1
    rearm_excitation: 0.4
    rearm_prediction_error: 0.0
    rearm_scale: 1.0
    rho_min: 0.005
    velocity_constraint: true
    n1: 15
    nu1: 5
    n2: 15
    nu2: 8
    q_x1: 1.0
    r_u1: 0.1
    q_xi1: 0.1
    q_xi2: 1.0                    # the paper's Q = R = 0.1: --set q_xi2=0.1 --set r_u2=0.1
    r_u2: 0.01
    # the robot's velocity box, as in the bridge's section (rmpc_demo and rmpc_sim refuse a
    # larger one than the bridge's)
    v_max: 0.5
    omega_max: 0.5              # the bound of u1 = omega
    u2_max: 7.57
    du1_max: 0.833
    du2_max: 2.0
    x1_max: 10.0
    xi_max: 14.142135623731
    d1_max: 0.05
    d2_max: 0.05
    robust: none
    solver: pdnn
    fallback: osqp
    pdnn_theta: 0.1
    pdnn_tol: 1.0e-9
    pdnn_max_iter: 20000
    pdnn_polish: true
    xy_goal_tolerance: 0.05
    yaw_goal_tolerance: 0.05
    trans_stopped_velocity: 0.05
    rot_stopped_velocity: 0.1
    odom_timeout: 0.5
    use_stamped_cmd_vel: false
    base_frame_id: base_link
    odom_frame_id: odom
    qos_depth: 10
    debug_topics: true

# The recorder (ros2 launch ... record:=true): the topics of the robot.
/**/rmpc_record:
  ros__parameters:
    # relative names: under a namespace they are the robot's own (/rob1/odom, ...)
    topics: [goal_pose, odom, cmd_vel, rmpc_node/debug, rmpc_node/predicted_path,
             joint_states, /diagnostics, /tf]
    output: ''                    # empty: rmpc_<date>_<time>/ in the working directory
    flush_period: 0.5
    discovery_period: 0.2
    qos_depth: 100
