# lrcam for four TurtleBot3s in the namespaces tb3_0 ... tb3_3 on ROS 2 (docs/ros.md has the
# recipe). One file for the three lrcam nodes, in the ROS 2 params format. This file ships in the
# package: `lrcam ros2 --where params` prints its path (copy it to edit it). In one line:
#   ros2 launch $(lrcam ros2 --where launch) params_file:=$(lrcam ros2 --where params) goals:=true
# or node by node (P=$(lrcam ros2 --where params)):
#   lrcam ros2 --ros-args --params-file $P          (the team node, node "lrcam")
#   lrcam ros2-goals --ros-args --params-file $P    (default controllers)
#   lrcam ros2-sim --ros-args --params-file $P      (instead of real robots)
/**:
  ros__parameters:
    robots: [tb3_0, tb3_1, tb3_2, tb3_3]
    # Where each robot's odometry frame lies in the shared frame: TurtleBot3 wheel odometry
    # starts at (0, 0, 0) where the robot was switched on, so measure these poses [m, m, rad].
    origins:
      tb3_0: [-1.0, 0.0, 0.0]
      tb3_1: [1.0, 0.0, 3.1416]
      tb3_2: [0.0, -1.0, 1.5708]
      tb3_3: [0.0, 1.0, -1.5708]
lrcam:
  ros__parameters:
    policy: lrcam
    rate: 10.0
    odom_timeout: 0.5       # older odometry stops the robot [s]
    # Delays (docs/ros.md, "Delays"): each pose is driven from its odometry's stamp along the
    # commands sent, to when the new command acts. header: the stamps (synchronised clocks).
    stamp_source: receipt
    extrapolate: true
    cmd_delay: 0.0          # seconds from sending a command to its acting on the robot
    # LR-CAM's options, each at its default (docs/lrcam.md, "Options"); auto: as the checkpoint
    # or the other options say.
    checkpoint: auto        # the policy shipped in the package
    shield: auto            # as the checkpoint was trained (the shipped default: on)
    top_k: auto             # the checkpoint's
    horizon: auto           # the checkpoint's
    gate: 0.3
    gate_parked: false
    gate_sight: false       # on: a robot behind a wall (of the map) does not open the gate
    shield_rule: stop
    static_obstacles: auto  # on behind the stop rule
    circle_turns: auto      # 2 behind the shield, else never
    standoff_s: auto        # 12 with static obstacles, else never
    predict: true           # with delays or rate limits: decide on the predicted present
    unseen_margin: true     # with delays: a robot it does not command kept the margin away
    # auto: as the ROS 2 distribution expects. Jazzy and later bring-ups (ros2_control's
    # diff_drive_controller) take geometry_msgs/msg/TwistStamped on cmd_vel, Humble's Twist;
    # Jazzy's Nav2 publishes Twist (TwistStamped from Kilted on, or with enable_stamped_cmd_vel).
    cmd_stamped: auto
    default_stamped: auto
    # rclpy: a node of the ROS 2 graph (parameter services, ~/toggle, ~/state, ~/markers,
    # /diagnostics); cyclone: the DDS wire only, no ROS install; auto: rclpy where it imports.
    backend: auto
    # The operator's switches, settable at run time (ros2 param set /lrcam enabled false, or
    # ros2 service call /lrcam/toggle std_srvs/srv/SetBool "{data: false}").
    enabled: true
    disabled: ""            # robots whose defaults pass unfiltered, e.g. "tb3_2,tb3_3"
    summary_period: 10.0    # a one-line summary in the log every 10 s (0: never)
    markers: true           # ~/markers for RViz / Foxglove, in frame_id
    frame_id: map
lrcam_goals:
  ros__parameters:
    # In the shared frame: each robot crosses to the far side.
    goals:
      tb3_0: [1.0, 0.0]
      tb3_1: [-1.0, 0.0]
      tb3_2: [0.0, 1.0]
      tb3_3: [0.0, -1.0]
    cmd_stamped: auto       # as the team node's default_stamped
lrcam_sim:
  ros__parameters:
    cmd_stamped: auto       # as the team node's cmd_stamped
    # The simulated robots start where their odometry frames are (as after switching on).
    poses:
      tb3_0: [-1.0, 0.0, 0.0]
      tb3_1: [1.0, 0.0, 3.1416]
      tb3_2: [0.0, -1.0, 1.5708]
      tb3_3: [0.0, 1.0, -1.5708]
