"""The bag recorder against an independent reader (``rosbags.rosbag2.Reader`` and its CDR
deserializer): the topics, types, QoS, counts, timestamps and bytes of what was recorded, an
MCAP file, a full queue that drops instead of blocking, and the errors a user can make."""

from __future__ import annotations

import dataclasses
import importlib
import sys
import threading
import time

import numpy as np
import pytest
import yaml

pytest.importorskip("rosbags")
pytest.importorskip("cyclonedds")

from rosbags.rosbag2 import Reader, Writer
from rosbags.typesys import Stores, get_typestore

import cogrun.envs.ros2 as ros2
from cogrun.envs.ros2 import messages
from cogrun.envs.ros2.bag import BagRecorder, link_topics
from cogrun.envs.ros2.convert import laser_scan, odometry, twist
from cogrun.envs.ros2.messages import from_idl

ODOM, TWIST, SCAN = "nav_msgs/msg/Odometry", "geometry_msgs/msg/Twist", \
    "sensor_msgs/msg/LaserScan"
TOPICS = {"/odom": ODOM, "/cmd_vel": TWIST, "/scan": SCAN}
T0 = 1_700_000_000_000_000_000  # ns since the epoch


def _life(n: int = 200) -> list[tuple[str, int, object]]:
    """``n`` odometry and twists at 200 Hz and a scan each 10th step, as a robot's life."""
    rng = np.random.default_rng(1)
    out = []
    for i in range(n):
        t_ns = T0 + i * 5_000_000
        s = rng.normal(size=12)
        out.append(("/odom", t_ns, odometry(s, t_ns * 1e-9, "odom", "base_link")))
        out.append(("/cmd_vel", t_ns + 1000, twist(rng.normal(size=3))))
        if i % 10 == 0:
            ranges = rng.uniform(0.2, 5.0, 90)
            out.append(("/scan", t_ns + 2000, laser_scan(ranges, t_ns * 1e-9, "base_scan",
                                                         -np.pi, range_max=4.0)))
    return out


def _same(a, b) -> bool:
    """Field by field equality of two ``rosbags`` messages (numpy arrays compared whole; a
    float equal as float32 at least: a struct holds a float32 field as a Python float, not
    yet rounded to what the wire carries)."""
    if dataclasses.is_dataclass(a):
        return type(a).__name__ == type(b).__name__ and all(
            _same(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a))
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and np.array_equal(a, b)
    if isinstance(a, float):
        return a == b or np.float32(a) == np.float32(b)
    return a == b


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A life recorded (odometry as structs, the rest as CDR bytes) and read back."""
    folder = tmp_path_factory.mktemp("bags") / "life"
    life = _life()
    with BagRecorder(folder, TOPICS) as bag:
        for topic, t_ns, msg in life:
            data = msg if topic == "/odom" else msg.serialize()
            assert bag.record(topic, t_ns, data)
    with Reader(folder) as reader:
        connections = {c.topic: c for c in reader.connections}
        read = [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages()]
    return folder, life, bag, connections, read


def test_the_bag_holds_each_topic_with_its_type_and_qos(recorded):
    _, life, bag, connections, read = recorded
    assert {t: c.msgtype for t, c in connections.items()} == TOPICS
    for topic, count in (("/odom", 200), ("/cmd_vel", 200), ("/scan", 20)):
        assert connections[topic].msgcount == count
        assert sum(1 for t, _, _ in read if t == topic) == count
    assert (bag.written, bag.dropped) == (len(life), 0) == (420, 0)
    for topic, (reliability, depth) in (("/odom", ("best_effort", 5)),
                                        ("/scan", ("best_effort", 5)),
                                        ("/cmd_vel", ("reliable", 10))):
        (qos,) = connections[topic].ext.offered_qos_profiles
        assert (qos.reliability.name.lower(), qos.history.name.lower(), qos.depth) == \
            (reliability, "keep_last", depth)
        assert qos.durability.name == "VOLATILE"


def test_every_message_comes_back_in_order_byte_for_byte(recorded):
    _, life, _, _, read = recorded
    stamps = [t for _, t, _ in read]
    assert stamps == sorted(stamps) == sorted(t for _, t, _ in life)
    store = get_typestore(Stores.ROS2_JAZZY)
    for topic, msgtype in TOPICS.items():
        sent = [(t, msg) for name, t, msg in life if name == topic]
        got = [(t, raw) for name, t, raw in read if name == topic]
        assert [t for t, _ in got] == [t for t, _ in sent]
        for (_, msg), (_, raw) in zip(sent, got, strict=True):
            assert raw == msg.serialize()
            assert _same(store.deserialize_cdr(raw, msgtype), from_idl(msg, msgtype))


def test_the_bag_is_mcap(recorded):
    folder = recorded[0]
    assert sorted(p.name for p in folder.iterdir()) == ["life.mcap", "metadata.yaml"]
    info = yaml.safe_load((folder / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["storage_identifier"] == "mcap" and info["message_count"] == 420
    data = (folder / "life.mcap").read_bytes()
    assert data.startswith(b"\x89MCAP0\r\n") and data.endswith(b"\x89MCAP0\r\n")


def test_a_full_queue_drops_and_never_blocks(tmp_path, monkeypatch):
    entered, release = threading.Event(), threading.Event()
    write = Writer.write

    def slow(self, *args):  # a disk that stalls on the first write
        entered.set()
        release.wait(10)
        write(self, *args)

    monkeypatch.setattr(Writer, "write", slow)
    msg = twist(np.array([0.5, 0.0, 0.1]))
    bag = BagRecorder(tmp_path / "stalled", {"/cmd_vel": TWIST}, queue_size=2)
    assert bag.record("/cmd_vel", T0, msg)
    assert entered.wait(5)  # the thread holds the first message, stalled
    start = time.perf_counter()
    taken = [bag.record("/cmd_vel", T0 + i, msg) for i in range(1, 11)]
    assert time.perf_counter() - start < 0.5
    assert taken == [True, True] + [False] * 8
    assert (bag.written, bag.dropped) == (0, 8)
    release.set()
    bag.close()
    assert (bag.written, bag.dropped) == (3, 8)
    with Reader(tmp_path / "stalled") as reader:
        assert [t for _, t, _ in reader.messages()] == [T0, T0 + 1, T0 + 2]


def test_close_is_idempotent_and_ends_recording(tmp_path):
    bag = BagRecorder(tmp_path / "bag", {"/cmd_vel": TWIST})
    bag.record("/cmd_vel", T0, twist(np.zeros(3)))
    bag.close()
    bag.close()
    assert bag.closed and bag.written == 1
    with pytest.raises(RuntimeError, match="is closed"):
        bag.record("/cmd_vel", T0, twist(np.zeros(3)))


def test_an_unknown_topic_is_refused_by_name(tmp_path):
    with BagRecorder(tmp_path / "bag", TOPICS) as bag, \
            pytest.raises(ValueError, match=r"'/odm'.*\['/cmd_vel', '/odom', '/scan'\]"):
        bag.record("/odm", T0, b"")


def test_bad_topics_types_and_stamps_are_refused(tmp_path):
    with pytest.raises(ValueError, match="unknown ROS 2 message type 'nav_msgs/msg/Odom'"):
        BagRecorder(tmp_path / "a", {"/odom": "nav_msgs/msg/Odom"})
    with pytest.raises(ValueError, match="absolute"):
        BagRecorder(tmp_path / "b", {"odom": ODOM})
    with BagRecorder(tmp_path / "c", TOPICS) as bag, pytest.raises(ValueError, match="ns"):
        bag.record("/cmd_vel", 1.5, twist(np.zeros(3)))


def test_an_existing_folder_is_refused_unless_empty(tmp_path):
    full = tmp_path / "full"
    full.mkdir()
    (full / "old.mcap").write_bytes(b"")
    with pytest.raises(FileExistsError, match=str(full)):
        BagRecorder(full, TOPICS)
    assert [p.name for p in full.iterdir()] == ["old.mcap"]
    empty = tmp_path / "empty"
    empty.mkdir()
    with BagRecorder(empty, TOPICS):
        pass
    assert (empty / "metadata.yaml").exists()


def test_the_link_topics_are_recorded_with_their_types():
    topics = link_topics()
    assert topics["/odom"] == ODOM and topics["/cmd_vel"] == TWIST
    assert topics["/cogrun/trip"] == "std_msgs/msg/String" and len(topics) == 6


def test_the_module_imports_without_rosbags(monkeypatch):
    for name in [m for m in sys.modules if m == "rosbags" or m.startswith("rosbags.")]:
        monkeypatch.setitem(sys.modules, name, None)
    monkeypatch.setattr(ros2, "bag", sys.modules["cogrun.envs.ros2.bag"])  # put back after
    monkeypatch.delitem(sys.modules, "cogrun.envs.ros2.bag")
    messages.typestore.cache_clear()
    try:
        bag = importlib.import_module("cogrun.envs.ros2.bag")
        with pytest.raises(ImportError, match=r"pip install 'cogrun\[ros2\]'"):
            bag.BagRecorder("unused", TOPICS)
    finally:
        messages.typestore.cache_clear()
