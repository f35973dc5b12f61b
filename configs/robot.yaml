# `cogrun train --config configs/robot.yaml`: a CogRun life on a ROS 2 robot over DDS, in
# wall-clock time. With the stand-in (`cogrun robot serve --robot vehicle --world stones --seed 0
# --one-forest`) it runs here on the loopback interface; pointed at a robot (ros2.dds_config:
# its network interface; ros2.domain_id: its ROS_DOMAIN_ID; the topic names below), it drives
# that robot. Each trip starts when the robot side says `start <n>` on /cogrun/trip (the
# stand-in puts its robot home and says it; on a robot, the operator drives it home and
# publishes it, or set ros2.start: prompt and press Enter), and ends at the goal, after
# env.max_steps learning steps (20 Hz: 120 s), or on `stop`. The method is the evaluated
# CogRun preset (`--preset cogrun`): dual buffers, cognitive sampling, blending, stall rule.
env:
  name: ros2
  robot: vehicle
  max_steps: 2400
coordinator:
  trigger: set
  stall: true
replay:
  buffers: dual
  sampler: cognitive
  learn_rational: true
  split_rule: fixed
  rational_rule: all
agent:
  blend: true
loop:
  trips: 10
  learner: process  # the updates on their own core: the fast loop never waits for them
  warmup_steps: 256
ros2:
  domain_id: 0
  goal: null  # from /goal_pose (the stand-in publishes its trip's goal there)
  start: topic
  odom: /odom
  scan: /scan
  cmd_vel: /cmd_vel
  goal_topic: /goal_pose
  dds_config: ""  # "": loopback only; a robot's network: a Cyclone DDS XML file
  bag: true
seed: 0
