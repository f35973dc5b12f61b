"""A kinematic robot side for the robot env's tests, on a thread: it integrates the twist it
is sent, publishes odometry at 200 Hz and a scan at 20 Hz, answers ``home n`` with
``start n``, and can misbehave on demand (silence, NaN, stamps off, an operator stop)."""

from __future__ import annotations

import math
import threading
import time

import numpy as np

from cogrun.envs.ros2 import dds
from cogrun.envs.ros2.convert import action_of, laser_scan, odometry, string
from cogrun.envs.ros2.link import MESSAGES, Topics


class FakeRobot:
    """The robot side of ``topics`` (module docstring); ``ranges``: the scan it publishes
    (192 rays from −π, 8 m: nothing seen by default)."""

    def __init__(self, topics: Topics, ranges: np.ndarray | None = None) -> None:
        self.topics = topics
        self._domain, dp = dds.participant(topics.domain_id)
        self._dp = dp

        def end(kind, field):
            return kind(dp, getattr(topics, field), MESSAGES[field], topics.profile(field))

        self._odom, self._scan = end(dds.writer, "odom"), end(dds.writer, "scan")
        self._trip, self._goal = end(dds.writer, "trip"), end(dds.writer, "goal")
        self._cmd, self._home = end(dds.reader, "cmd_vel"), end(dds.reader, "home")
        self.ranges = np.full(192, 8.0) if ranges is None else ranges
        self.s = np.zeros(12)
        self.cmd = np.zeros(3)
        self.commands: list[np.ndarray] = []  # every twist received, in order
        self.homes: list[int] = []
        self.odom_on = self.scan_on = True
        self.nan_odom = 0  # the next n odometry messages carry a NaN
        self.far_odom = 0  # the next n odometry messages are stamped 10 s ahead
        self.stamp_offset = 0.0
        self._halt = False
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        k, t0 = 0, time.perf_counter()
        while not self._halt:
            for m in self._cmd.take(N=64):
                if hasattr(m, "linear"):
                    self.cmd = action_of(m)
                    self.commands.append(self.cmd)
            for m in self._home.take(N=8):
                if hasattr(m, "data"):
                    n = int(m.data.split()[1])
                    self.homes.append(n)
                    self.s = np.zeros(12)
                    self._trip.write(string(f"start {n}"))
            yaw = self.s[5]
            c, sn = math.cos(yaw), math.sin(yaw)
            vx, vy, wz = self.cmd
            self.s[6], self.s[7], self.s[11] = c * vx - sn * vy, sn * vx + c * vy, wz
            self.s[0] += self.s[6] / 200
            self.s[1] += self.s[7] / 200
            self.s[5] += wz / 200
            now = time.time() + self.stamp_offset
            if self.odom_on:
                far = 10.0 if self.far_odom > 0 else 0.0
                self.far_odom = max(self.far_odom - 1, 0)
                msg = odometry(self.s, now + far, "odom", "base_link")
                if self.nan_odom > 0:
                    msg.twist.twist.linear.x = math.nan
                    self.nan_odom -= 1
                self._odom.write(msg)
            if self.scan_on and k % 10 == 0:
                self._scan.write(laser_scan(self.ranges, now, "base_scan", -math.pi, 8.0))
            k += 1
            time.sleep(max(0.0, t0 + k / 200 - time.perf_counter()))

    def say(self, text: str) -> None:
        """A trip command (``"stop"``) on the trip topic."""
        self._trip.write(string(text))

    def publish_goal(self, x: float, y: float) -> None:
        from cogrun.envs.ros2.convert import stamp
        from cogrun.envs.ros2.messages import idl_type

        pose = idl_type("geometry_msgs/msg/Pose")(
            position=idl_type("geometry_msgs/msg/Point")(x=x, y=y, z=0.0),
            orientation=idl_type("geometry_msgs/msg/Quaternion")(x=0.0, y=0.0, z=0.0, w=1.0))
        header = idl_type("std_msgs/msg/Header")(stamp=stamp(time.time()), frame_id="odom")
        self._goal.write(idl_type("geometry_msgs/msg/PoseStamped")(header=header, pose=pose))

    def halt(self) -> None:
        """The robot side is gone: nothing more is published."""
        self._halt = True
        self._thread.join(timeout=2.0)
