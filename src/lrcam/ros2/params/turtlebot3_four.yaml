# lrcam for four TurtleBot3s in the namespaces tb3_0 ... tb3_3 on ROS 2 (docs/ros.md has the
# recipe). One file for the three lrcam nodes, in the ROS 2 params format:
#   lrcam ros2 --ros-args --params-file turtlebot3_four.yaml         (the team node, node "lrcam")
#   lrcam ros2-goals --ros-args --params-file turtlebot3_four.yaml   (default controllers)
#   lrcam ros2-sim --ros-args --params-file turtlebot3_four.yaml     (instead of real robots)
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
    odom_timeout: 0.5
    # LR-CAM's options, each at its default (docs/lrcam.md, "Options"); auto: as the checkpoint
    # or the other options say.
    checkpoint: auto        # the policy shipped in the package
    shield: auto            # as the checkpoint was trained (the shipped default: on)
    top_k: auto             # the checkpoint's
    horizon: auto           # the checkpoint's
    gate: 0.3
    gate_parked: false
    shield_rule: stop
    static_obstacles: auto  # on behind the stop rule
    circle_turns: auto      # 2 behind the shield, else never
    # Jazzy and later TurtleBot3 bring-ups take geometry_msgs/msg/TwistStamped on cmd_vel.
    cmd_stamped: false
lrcam_goals:
  ros__parameters:
    # In the shared frame: each robot crosses to the far side.
    goals:
      tb3_0: [1.0, 0.0]
      tb3_1: [-1.0, 0.0]
      tb3_2: [0.0, 1.0]
      tb3_3: [0.0, -1.0]
    cmd_stamped: false
lrcam_sim:
  ros__parameters:
    # The simulated robots start where their odometry frames are (as after switching on).
    poses:
      tb3_0: [-1.0, 0.0, 0.0]
      tb3_1: [1.0, 0.0, 3.1416]
      tb3_2: [0.0, -1.0, 1.5708]
      tb3_3: [0.0, 1.0, -1.5708]
