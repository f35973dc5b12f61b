"""The DDS endpoints of one side of a robot link (:class:`~cogrun.envs.ros2.link.Topics`): a
participant, a reader or a writer for each topic, and what came in, checked.

:class:`RobotEndpoints` is CogRun's side: it reads odometry, scans, goals and trip commands and
writes twists and home requests; the robot side (the stand-in, or a ROS 2 robot) has the
opposite ends. Each ``take_*`` returns only the valid messages that came since the last call:
an invalid sample (a writer going away), a message with a NaN or inf, or one stamped far from
its stream (``stamp_tolerance`` s from the stamp its topic should carry now, and for a scan
from the odometry's) is dropped and counted in ``dropped`` (by topic), never returned. Every
message that goes in or out can be handed to a recorder (``record(topic, stamp_ns, msg)``,
:class:`~cogrun.envs.ros2.bag.BagRecorder`).

Examples:
    >>> ends = RobotEndpoints(Topics(domain_id=201))
    >>> ends.take_odometry(), ends.take_trip(), dict(ends.dropped)
    ([], [], {})
    >>> ends.close()
"""

from __future__ import annotations

import collections
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from cogrun.envs.ros2 import dds
from cogrun.envs.ros2.convert import (
    BadMessage,
    goal_of,
    seconds,
    state_of,
    string,
    twist,
)
from cogrun.envs.ros2.link import MESSAGES, Topics

__all__ = ["RobotEndpoints"]

Recorder = Callable[[str, int, Any], Any]
_REANCHOR = 20  # stamps off in a row after which a stream's clock is taken as it is


class RobotEndpoints:
    """CogRun's ends of a robot link (module docstring).

    Args:
        topics: the topics, frames and domain.
        config: a Cyclone DDS configuration (XML); default: loopback only
            (:func:`~cogrun.envs.ros2.dds.loopback_config`).
        stamp_tolerance: how far (s) a message's stamp may stray from its stream's newest.
        recorder: called with ``(topic, stamp_ns, message)`` for every message in and out.
    """

    def __init__(self, topics: Topics, config: str | None = None, stamp_tolerance: float = 0.5,
                 recorder: Recorder | None = None) -> None:
        from cyclonedds.core import InstanceState, ReadCondition, SampleState, ViewState, WaitSet

        self.topics, self.stamp_tolerance, self.recorder = topics, float(stamp_tolerance), recorder
        self._domain, self.participant = dds.participant(topics.domain_id, config)
        dp = self.participant

        def end(kind: Callable, field: str) -> Any:
            return kind(dp, getattr(topics, field), MESSAGES[field], topics.profile(field))

        self._odom, self._scan = end(dds.reader, "odom"), end(dds.reader, "scan")
        self._goal, self._trip = end(dds.reader, "goal"), end(dds.reader, "trip")
        self._cmd, self._home = end(dds.writer, "cmd_vel"), end(dds.writer, "home")
        self._odom_ready = ReadCondition(
            self._odom, SampleState.Any | ViewState.Any | InstanceState.Any)
        self._waitset = WaitSet(dp)
        self._waitset.attach(self._odom_ready)
        self.dropped: collections.Counter[str] = collections.Counter()
        self._newest: dict[str, tuple[float, float]] = {}  # stream: (stamp, when, monotonic)
        self._misses: collections.Counter[str] = collections.Counter()

    # ------------------------------------------------------------------ in
    def wait_odometry(self, timeout: float) -> bool:
        """Waits up to ``timeout`` s for odometry to come; True if some is there."""
        return self._waitset.wait(max(0, int(timeout * 1e9))) > 0

    def _fresh(self, topic: str, stamp: float) -> bool:
        """A stamp against the one its stream should carry now: the newest accepted stamp
        plus the time this side's clock has run since (so a sender that paused, and resumes
        on its own clock, is on time); for a scan, against the odometry's too. Far from it
        (``stamp_tolerance``) is dropped; after ``_REANCHOR`` drops in a row the stream's
        clock is taken as it now is (a sender whose clock was stepped)."""
        now = time.monotonic()
        expected = self._expected(topic, now)
        ok = expected is None or abs(stamp - expected) <= self.stamp_tolerance
        if ok and topic == "scan":
            odom = self._expected("odom", now)
            ok = odom is None or abs(stamp - odom) <= self.stamp_tolerance
        if not ok:
            self._misses[topic] += 1
            if self._misses[topic] < _REANCHOR:
                return False
        self._misses[topic] = 0
        self._newest[topic] = (stamp, now)
        return True

    def _expected(self, topic: str, now: float) -> float | None:
        newest = self._newest.get(topic)
        return None if newest is None else newest[0] + (now - newest[1])

    def _take(self, reader: Any, field: str) -> list[Any]:
        out = []
        for sample in reader.take(N=64):
            if not hasattr(sample, "header") and not hasattr(sample, "data"):
                continue  # an InvalidSample: an instance-state change, not data
            if self.recorder is not None:
                self.recorder(getattr(self.topics, field), time.time_ns(), sample)
            out.append(sample)
        return out

    def take_odometry(self) -> list[tuple[np.ndarray, float]]:
        """The valid odometry since the last call, oldest first: ``(state, stamp)``."""
        out = []
        for msg in self._take(self._odom, "odom"):
            try:
                s = state_of(msg)
            except BadMessage:
                self.dropped["odom"] += 1
                continue
            t = seconds(msg.header.stamp)
            if not self._fresh("odom", t):
                self.dropped["odom"] += 1
                continue
            out.append((s, t))
        return out

    def take_scans(self) -> list[Any]:
        """The valid scans since the last call (the messages; binned by their reader),
        oldest first. A scan with a NaN is dropped by :func:`~.convert.fan_ranges` there."""
        out = []
        for msg in self._take(self._scan, "scan"):
            t = seconds(msg.header.stamp)
            if not np.isfinite(t) or not self._fresh("scan", t):
                self.dropped["scan"] += 1
                continue
            out.append(msg)
        return out

    def take_goal(self) -> np.ndarray | None:
        """The newest valid goal pose since the last call, ``(x, y)``, or ``None``."""
        goal = None
        for msg in self._take(self._goal, "goal"):
            try:
                goal = goal_of(msg)
            except BadMessage:
                self.dropped["goal"] += 1
        return goal

    def take_trip(self) -> list[str]:
        """The trip commands since the last call (``"start <n>"``, ``"stop"``)."""
        return [msg.data.strip() for msg in self._take(self._trip, "trip")]

    # ------------------------------------------------------------------ out
    def publish_twist(self, action: np.ndarray) -> None:
        """A twist-mode action on ``cmd_vel``."""
        msg = twist(action)
        self._cmd.write(msg)
        if self.recorder is not None:
            self.recorder(self.topics.cmd_vel, time.time_ns(), msg)

    def stop(self) -> None:
        """A zero twist on ``cmd_vel``."""
        self.publish_twist(np.zeros(3))

    def publish_home(self, trip: int) -> None:
        """Asks the robot side to bring the robot home for trip ``trip``."""
        msg = string(f"home {trip}")
        self._home.write(msg)
        if self.recorder is not None:
            self.recorder(self.topics.home, time.time_ns(), msg)

    def close(self) -> None:
        """Deletes the endpoints and the participant (a stop first: the robot never keeps
        driving on a command from a side that is gone)."""
        if self.participant is None:
            return
        self.stop()
        self._waitset.detach(self._odom_ready)
        self._waitset = self._odom_ready = None
        self._odom = self._scan = self._goal = self._trip = self._cmd = self._home = None
        self.participant = self._domain = None
