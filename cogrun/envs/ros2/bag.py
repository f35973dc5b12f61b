"""A robot life's topics recorded as a rosbag2 bag in MCAP storage (``rosbags``' writer), which
``ros2 bag info``, ``ros2 bag play`` and Foxglove open.

:class:`BagRecorder` takes each message (its CDR bytes, or a ``cyclonedds`` struct of
:func:`.messages.idl_type`) from the caller and writes it on a thread of its own: a 200 Hz
control loop never waits on the disk. The queue between them is bounded; a message that finds
it full is counted as dropped (``dropped``), not waited for. Each topic is recorded with the
QoS CogRun uses on it (:meth:`.link.Topics.profile`, ROS 2's default profile for a topic the
link does not name), so ``ros2 bag play`` offers it as CogRun's robot does. :func:`link_topics`
gives the topics of a link with their types.

What a killed process loses: :meth:`BagRecorder.close` (or leaving its ``with`` block, or the
interpreter's normal exit, through a finalizer) writes all that was queued and ends the bag. A
process killed before that loses more than its queue: ``rosbags`` holds the open MCAP chunk in
memory and writes it to the file only once it passes 1 MiB (a few seconds of 200 Hz odometry
and 20 Hz scans), and the ``.mcap`` is left without its summary and the folder without
``metadata.yaml``, which ``rosbags``' reader and ``ros2 bag`` need; the chunks already in
the file are left for an MCAP recovery tool (the ``mcap`` CLI's ``mcap recover``).

Examples:
    >>> import tempfile
    >>> from pathlib import Path
    >>> import numpy as np
    >>> from cogrun.envs.ros2.convert import twist
    >>> tmp = tempfile.TemporaryDirectory()
    >>> folder = Path(tmp.name) / "life"
    >>> with BagRecorder(folder, {"/cmd_vel": "geometry_msgs/msg/Twist"}) as bag:
    ...     bag.record("/cmd_vel", 1_000_000_000, twist(np.array([0.5, 0.0, 0.1])))
    True
    >>> bag.written, bag.dropped, sorted(p.name for p in folder.iterdir())
    (1, 0, ['life.mcap', 'metadata.yaml'])
    >>> tmp.cleanup()
"""

from __future__ import annotations

import queue
import threading
import weakref
from pathlib import Path
from typing import Any

from cogrun.envs.ros2.dds import DEFAULT
from cogrun.envs.ros2.link import MESSAGES, Topics
from cogrun.envs.ros2.messages import typestore

__all__ = ["BagRecorder", "link_topics", "offered_qos"]

_END = object()  # the writer thread's last item


def link_topics(link: Topics | None = None) -> dict[str, str]:
    """The topics of ``link`` (default: :class:`.link.Topics`'s) with their ROS 2 types."""
    link = link or Topics()
    return {getattr(link, name): msgtype for name, msgtype in MESSAGES.items()}


def _profile(topic: str, link: Topics) -> tuple[str, int]:
    """The profile CogRun uses on ``topic``: the link's for one of its topics, else ROS 2's
    default."""
    for name in MESSAGES:
        if getattr(link, name) == topic:
            return link.profile(name)
    return DEFAULT


def offered_qos(profile: tuple[str, int]) -> Any:
    """``rosbags``' ``Qos`` of a ROS 2 profile ``(reliability, depth)``: keep last ``depth``,
    volatile, the rest ROS 2's defaults (``system_default``, durations 0: unspecified), as
    ROS 2's own default and sensor-data profiles are."""
    typestore()  # the ros2 extra's ImportError, if rosbags is missing
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )

    kind, depth = profile
    reliability = {"reliable": QosReliability.RELIABLE,
                   "best_effort": QosReliability.BEST_EFFORT}[kind]
    never = QosTime(0, 0)
    return Qos(QosHistory.KEEP_LAST, depth, reliability, QosDurability.VOLATILE, never, never,
               QosLiveliness.SYSTEM_DEFAULT, never, False)


def _open(folder: Path) -> Any:
    """An open ``rosbags`` MCAP writer of a new bag at ``folder`` (an empty folder is taken,
    a non-empty one or a file refused)."""
    typestore()
    from rosbags.rosbag2 import StoragePlugin, Writer

    if folder.exists():
        if not folder.is_dir() or any(folder.iterdir()):
            raise FileExistsError(f"the bag folder {str(folder)!r} exists and is not empty; "
                                  f"a bag is written to a new folder")
        folder.rmdir()  # rosbags creates the bag folder itself
    writer = Writer(folder, version=Writer.VERSION_LATEST, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    return writer


class _Worker:
    """The thread that writes a bag: the queue it drains, its counts, the ``rosbags`` writer.
    It holds no reference to its :class:`BagRecorder`, so a recorder dropped unclosed is
    closed by its finalizer."""

    def __init__(self, writer: Any, size: int) -> None:
        self.writer = writer
        self.queue: queue.Queue = queue.Queue(maxsize=size)
        self.lock = threading.Lock()  # record against close, and the drop count
        self.closed = False
        self.written = 0
        self.dropped = 0
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self.run, name=f"bag {writer.path.name}",
                                       daemon=True)
        self.thread.start()

    def put(self, item: tuple[Any, int, Any]) -> bool:
        with self.lock:
            if self.closed:
                raise RuntimeError(f"the bag {str(self.writer.path)!r} is closed")
            try:
                self.queue.put_nowait(item)
            except queue.Full:
                self.dropped += 1
                return False
        return True

    def run(self) -> None:
        while (item := self.queue.get()) is not _END:
            if self.error is not None:  # the disk failed: drain, count, never block a caller
                with self.lock:
                    self.dropped += 1
                continue
            try:
                connection, stamp, data = item
                if not isinstance(data, (bytes, bytearray, memoryview)):
                    data = data.serialize()  # (here, not on the caller's fast thread)
                self.writer.write(connection, stamp, bytes(data))
                self.written += 1
            except Exception as err:  # a full disk, say: close() reports it
                self.error = err
                with self.lock:
                    self.dropped += 1

    def close(self) -> None:
        """Write what is queued, end the thread, close the bag (``metadata.yaml``)."""
        with self.lock:
            self.closed = True
        while self.thread.is_alive():  # waits only for the room the thread is making
            try:
                self.queue.put(_END, timeout=0.1)
                break
            except queue.Full:
                continue
        self.thread.join()
        self.writer.close()
        if self.error is not None:
            raise RuntimeError(f"writing the bag {str(self.writer.path)!r} failed after "
                               f"{self.written} messages") from self.error


class BagRecorder:
    """Records ``topics`` (``{topic: ROS 2 type}``, e.g. ``{"/odom":
    "nav_msgs/msg/Odometry"}``) to a new rosbag2 bag (MCAP) at ``folder``, each with the QoS
    CogRun uses on it on ``link`` (default :class:`.link.Topics`). ``queue_size`` messages
    may wait for the writer thread; more are dropped and counted (``dropped``); ``written``
    counts those in the bag."""

    def __init__(self, folder: str | Path, topics: dict[str, str], *,
                 link: Topics | None = None, queue_size: int = 4096) -> None:
        store = typestore()
        if not topics:
            raise ValueError("a bag records at least one topic, got none")
        for topic, msgtype in topics.items():
            if not isinstance(topic, str) or not topic.startswith("/"):
                raise ValueError(f"topic names are absolute ('/odom'), got {topic!r}")
            if msgtype not in store.types:
                raise ValueError(f"unknown ROS 2 message type {msgtype!r} for {topic!r}")
        if queue_size < 1:
            raise ValueError(f"queue_size must be at least 1, got {queue_size!r}")
        link = link or Topics()
        self.folder = Path(folder)
        self.topics = dict(topics)
        writer = _open(self.folder)
        try:
            self._connections = {
                topic: writer.add_connection(topic, msgtype, typestore=store,
                                             serialization_format="cdr",
                                             offered_qos_profiles=[
                                                 offered_qos(_profile(topic, link))])
                for topic, msgtype in self.topics.items()}
        except BaseException:
            writer.abort()
            raise
        self._worker = _Worker(writer, queue_size)
        self._close = weakref.finalize(self, self._worker.close)

    @property
    def written(self) -> int:
        """Messages written to the bag so far."""
        return self._worker.written

    @property
    def dropped(self) -> int:
        """Messages dropped: the queue was full (or the disk had failed)."""
        return self._worker.dropped

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` has begun (no more messages are taken)."""
        return self._worker.closed

    def record(self, topic: str, stamp_ns: int, data: Any) -> bool:
        """Queue ``data`` (CDR bytes with their encapsulation header, or a ``cyclonedds``
        struct, serialized by the writer thread: the struct must not change after this) on
        ``topic`` at ``stamp_ns`` (ns since the epoch, the bag's log time) without waiting:
        ``True`` if queued, ``False`` if dropped (a full queue). An unknown topic is a
        ``ValueError``, a closed recorder a ``RuntimeError``."""
        connection = self._connections.get(topic)
        if connection is None:
            raise ValueError(f"topic {topic!r} is not recorded in this bag; its topics: "
                             f"{sorted(self._connections)}")
        if isinstance(stamp_ns, bool) or int(stamp_ns) != stamp_ns or stamp_ns < 0:
            raise ValueError(f"stamp_ns is integer ns >= 0, got {stamp_ns!r}")
        return self._worker.put((connection, int(stamp_ns), data))

    def close(self) -> None:
        """Write all that is queued, end the writer thread and close the bag; a second call
        does nothing. Raises ``RuntimeError`` if a write failed (the bag is closed even so)."""
        self._close()

    def __enter__(self) -> BagRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
