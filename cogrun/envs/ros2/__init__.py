"""CogRun on a ROS 2 robot, over DDS and without ROS: the robot env and what it stands on. Part
of the envs layer (layer 5 of 8: safety → replay → modules → navigation → **envs** → runtime →
experiments → cli).

* :class:`Ros2Robot` (:mod:`.robot`): ForestNav's twist-mode env computed from a robot's
  odometry and laser scan, keeping the env contract, in wall-clock time; its fast loop is a
  thread (:mod:`.fast`: :class:`~.fast.WallClockLoop`, what it measures in
  :class:`~.fast.LoopStats`); :class:`RobotLost` when the robot side goes silent.
* The link (:mod:`.link`): the topics, frames, QoS and domain (:class:`Topics`) and the
  silences acted on (:class:`Timeouts`); CogRun's DDS endpoints, bad messages dropped and
  counted (:mod:`.endpoints`); the conversions between messages and vectors (:mod:`.convert`).
* The wire (:mod:`.messages`, :mod:`.dds`): the standard ROS 2 messages as Cyclone DDS types
  with ROS 2's topic and type names, type hash and CDR bytes; a domain confined to the
  loopback interface unless a user hands their robot's network configuration.
* :class:`BagRecorder` (:mod:`.bag`): the topics as a rosbag2 bag (MCAP), off the fast thread.
* :class:`RobotStandIn` (:mod:`.standin`, ``cogrun robot serve``): a ROS 2 robot played by
  ForestNav's physics on the wall clock, with a real robot's imperfections on demand
  (:mod:`.faults`).

``cyclonedds`` and ``rosbags`` come with the ``ros2`` extra (``pip install 'cogrun[ros2]'``);
the package imports without them, and what needs them says so.
"""

from cogrun.envs.ros2.bag import BagRecorder
from cogrun.envs.ros2.link import Timeouts, Topics
from cogrun.envs.ros2.robot import RobotLost, Ros2Robot
from cogrun.envs.ros2.standin import RobotStandIn

__all__ = ["BagRecorder", "RobotLost", "RobotStandIn", "Ros2Robot", "Timeouts", "Topics"]
