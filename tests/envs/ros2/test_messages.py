"""The ROS 2 wire layer: names as ROS 2 spells them, CDR bytes equal to rosbags' serializer
(an independent implementation of ROS 2's encoding), and a round trip over a loopback-only DDS
domain that a third party (the built-in publication reader, as a ROS 2 tool sees the graph)
sees with ROS 2's topic name, type name and type hash."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time

import numpy as np
import pytest

from cogrun.envs.ros2 import dds
from cogrun.envs.ros2.messages import (
    dds_topic,
    dds_type_name,
    from_idl,
    message,
    serialize,
    to_idl,
    type_hash,
)

TYPES = ["geometry_msgs/msg/Twist", "sensor_msgs/msg/LaserScan", "nav_msgs/msg/Odometry",
         "geometry_msgs/msg/PoseStamped"]


def _random(msgtype: str, rng: np.random.Generator):
    """A message of ``msgtype`` with random values in every field (``rosbags``' classes)."""
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    _, fields = store.fielddefs[msgtype]
    values = {}
    for name, (kind, spec) in fields:
        if kind == 2:
            values[name] = _random(spec, rng)
        elif kind == 1:
            base = spec[0]
            values[name] = f"frame_{rng.integers(100)}" if base == "string" else \
                int(rng.integers(0, 1000)) if "int" in base else float(rng.normal())
        else:
            (_, inner), size = spec
            n = size or int(rng.integers(0, 40))
            dtype = np.float32 if inner[0] == "float32" else np.float64
            values[name] = rng.normal(size=n).astype(dtype)
    return message(msgtype)(**values)


def test_topic_and_type_names_are_ros2s():
    assert dds_topic("/cmd_vel") == dds_topic("cmd_vel") == "rt/cmd_vel"
    assert dds_topic("/robot/scan") == "rt/robot/scan"
    assert dds_type_name("sensor_msgs/msg/LaserScan") == "sensor_msgs::msg::dds_::LaserScan_"
    for bad in ("", "rt/cmd_vel"):
        with pytest.raises(ValueError, match="a ROS 2 topic name"):
            dds_topic(bad)
    with pytest.raises(ValueError, match="a ROS 2 message type"):
        dds_type_name("Twist")
    assert re.fullmatch(r"RIHS01_[0-9a-f]{64}", type_hash("nav_msgs/msg/Odometry"))


@pytest.mark.parametrize("msgtype", TYPES)
def test_the_cdr_bytes_are_rosbags_and_a_round_trip_keeps_every_field(msgtype):
    rng = np.random.default_rng(abs(hash(msgtype)) % 2**32)
    for _ in range(5):
        msg = _random(msgtype, rng)
        wire = to_idl(msg, msgtype)
        assert type(wire).__idl_typename__ == dds_type_name(msgtype)
        assert wire.serialize() == serialize(msg, msgtype)  # byte for byte
        back = from_idl(type(wire).deserialize(wire.serialize()), msgtype)
        assert serialize(back, msgtype) == serialize(msg, msgtype)


def test_a_round_trip_over_a_loopback_domain_is_seen_as_ros2_sees_it():
    from cyclonedds.builtin import BuiltinDataReader, BuiltinTopicDcpsPublication
    from cyclonedds.core import Policy

    domain, dp = dds.participant(100 + os.getpid() % 100)  # (never the default domain)
    scans = dds.writer(dp, "/scan", "sensor_msgs/msg/LaserScan", dds.SENSOR_DATA)
    heard = dds.reader(dp, "/scan", "sensor_msgs/msg/LaserScan", dds.SENSOR_DATA)
    graph = BuiltinDataReader(dp, BuiltinTopicDcpsPublication)
    rng = np.random.default_rng(0)
    sent = [_random("sensor_msgs/msg/LaserScan", rng) for _ in range(3)]
    got, deadline = [], time.monotonic() + 10.0
    while len(got) < 3 and time.monotonic() < deadline:
        if not got:
            for msg in sent:
                scans.write(to_idl(msg, "sensor_msgs/msg/LaserScan"))
        got += [s for s in heard.take(N=10) if hasattr(s, "ranges")]
        time.sleep(0.05)
    assert [serialize(from_idl(s, "sensor_msgs/msg/LaserScan"), "sensor_msgs/msg/LaserScan")
            for s in got[:3]] == [serialize(m, "sensor_msgs/msg/LaserScan") for m in sent]
    seen = {}
    for _ in range(100):
        seen.update({s.topic_name: s for s in graph.take(N=20) if hasattr(s, "topic_name")})
        if "rt/scan" in seen:
            break
        time.sleep(0.05)
    pub = seen["rt/scan"]
    assert pub.type_name == "sensor_msgs::msg::dds_::LaserScan_"
    userdata = pub.qos[Policy.Userdata].data
    assert userdata == f"typehash={type_hash('sensor_msgs/msg/LaserScan')};".encode()
    assert pub.qos[Policy.Reliability] == Policy.Reliability.BestEffort
    assert pub.qos[Policy.History] == Policy.History.KeepLast(5)
    del scans, heard, graph, dp, domain


def test_the_package_imports_without_the_extra_and_says_what_to_install():
    probe = ("import sys; sys.modules['rosbags'] = sys.modules['cyclonedds'] = None\n"
             "import cogrun.envs, cogrun.envs.ros2.dds as d\n"
             "from cogrun.envs.ros2.messages import typestore\n"
             "try:\n    typestore()\nexcept ImportError as e:\n    print(e)\n")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert "pip install 'cogrun[ros2]'" in out.stdout
