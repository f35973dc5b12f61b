"""A robot life's topics, one rosbag2 bag (MCAP) per trip: ``bags/tripNNN`` in the run folder,
beside the trip's rerun recording (``recordings/tripNNN.rrd``).

:class:`TripBags` is the recorder a :class:`~cogrun.envs.ros2.Ros2Robot` is handed
(``set_recorder(bags.record)``): it forwards each message to the open trip's
:class:`~cogrun.envs.ros2.bag.BagRecorder` (messages between trips are not kept). A trip cut
short (the robot gone, Ctrl-C) still closes its bag, whole to that point; when a resumed life
drives that trip again, the old bag is moved aside as ``tripNNN.interrupted`` (``-2``, ...).
"""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Any

__all__ = ["TripBags"]


class TripBags:
    """One bag per trip under ``run_dir / "bags"`` of the link's ``topics``
    (:class:`~cogrun.envs.ros2.link.Topics`)."""

    def __init__(self, run_dir: Path, topics: Any) -> None:
        from cogrun.envs.ros2.bag import link_topics

        self.folder = Path(run_dir) / "bags"
        self._topics, self._link = link_topics(topics), topics
        self._bag = None
        self.written = self.dropped = 0

    def start_trip(self, trip: int) -> Path:
        """Opens trip ``trip``'s bag (a bag of an earlier try moved aside); returns its path."""
        from cogrun.envs.ros2.bag import BagRecorder

        self.end_trip()
        self.folder.mkdir(parents=True, exist_ok=True)
        path = self.folder / f"trip{trip:03d}"
        if path.exists():
            aside, k = path.with_name(path.name + ".interrupted"), 1
            while aside.exists():
                k += 1
                aside = path.with_name(f"{path.name}.interrupted-{k}")
            path.rename(aside)
        self._bag = BagRecorder(path, self._topics, link=self._link)
        return path

    def record(self, topic: str, stamp_ns: int, message: Any) -> None:
        """A message in or out (dropped between trips)."""
        bag = self._bag
        if bag is not None:
            with contextlib.suppress(RuntimeError):  # (closed by end_trip meanwhile)
                bag.record(topic, stamp_ns, message)

    def end_trip(self) -> None:
        """Closes the open trip's bag (everything queued written)."""
        bag, self._bag = self._bag, None
        if bag is not None:
            bag.close()
            self.written += bag.written
            self.dropped += bag.dropped

    close = end_trip
