"""ROS 2 over DDS, without ROS: the wire layer of the robot env that is to talk to a ROS 2 robot
(the env itself is not built yet). Part of the envs layer (layer 5 of 8: safety → replay → modules →
navigation → **envs** → runtime → experiments → cli). :mod:`.messages` holds the standard ROS 2
messages as Cyclone DDS types with ROS 2's topic and type names and CDR bytes; :mod:`.dds` the
domain, confined to the loopback interface unless a user says otherwise; :mod:`.bag` records
the topics to a rosbag2 bag (MCAP) off the control loop's thread; :mod:`.standin` plays a ROS 2
robot with ForestNav on the wall clock (``cogrun robot serve``; imperfections: :mod:`.faults`).
``cyclonedds`` and ``rosbags`` come with the ``ros2`` extra (``pip install 'cogrun[ros2]'``); the
package imports without them.
"""
