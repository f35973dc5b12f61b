"""Trips recorded for the rerun viewer: one ``.rrd`` file, each trip on its own timeline.

Per trip ``n`` (timeline ``trip003``, sequence = learning step), under ``trip003/``:
``world/trees`` (the trees as points with their radii, static), ``world/goal`` (static),
``robot/position`` (every step), ``robot/path`` (the whole trajectory, at the end),
``rational`` (1 while the Rational-Agent was in control), ``eta``, ``action/{actor,experience,
applied}/<i>`` and ``reward/<term>``. ``rerun episodes.rrd`` opens it;
``rerun.chunk.RrdReader`` reads it back.

Examples:
    >>> import tempfile, torch
    >>> from pathlib import Path
    >>> from tensordict import TensorDict
    >>> path = Path(tempfile.mkdtemp()) / "episodes.rrd"
    >>> rec = EpisodeRecorder(path)
    >>> rec.start_trip(1)
    >>> td = TensorDict({"action": torch.zeros(1), "next": {"reward": torch.ones(1),
    ...                  "rational": torch.tensor([True])}}, [])
    >>> rec.log_step(0, td)
    >>> rec.end_trip()
    >>> rec.close()
    >>> path.exists()
    True
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr
from tensordict import TensorDictBase

__all__ = ["EpisodeRecorder"]


class EpisodeRecorder:
    """Writes trips to ``path`` (an ``.rrd``) as they happen (see the module docstring)."""

    def __init__(self, path: str | Path, application_id: str = "cogrun") -> None:
        self.path = Path(path)
        self.rec = rr.RecordingStream(application_id)
        self.rec.save(self.path)
        self._trip: str | None = None
        self._path_points: list[list[float]] = []

    def start_trip(self, trip: int, world=None, origin=None) -> None:
        """Opens trip ``trip``'s timeline; ``world`` (a ForestNav ``World``) adds its trees and
        goal, shifted by ``origin`` (the odometry frame's origin) to match the states."""
        self._trip = f"trip{trip:03d}"
        self._path_points = []
        if world is not None:
            off = np.zeros(3) if origin is None else np.asarray(origin, dtype=np.float64)
            trees = np.asarray(world.trees, dtype=np.float64).reshape(-1, 3)
            if len(trees):
                centres = np.column_stack([trees[:, :2] - off[:2], np.full(len(trees), 1.0)])
                self.rec.log(f"{self._trip}/world/trees",
                             rr.Points3D(centres, radii=trees[:, 2]), static=True)
            goal = np.asarray(world.goal, dtype=np.float64) - off[:2]
            self.rec.log(f"{self._trip}/world/goal", rr.Points3D([[*goal, 0.0]], radii=0.5),
                         static=True)

    def log_step(self, step: int, td: TensorDictBase) -> None:
        """One learning step: ``td`` as ``env.step`` returned it (root and ``next``)."""
        if self._trip is None:
            raise RuntimeError("EpisodeRecorder.log_step before start_trip")
        t, rec = self._trip, self.rec
        rec.set_time(t, sequence=step)
        nxt = td.get("next")
        state = nxt.get("state", None)
        if state is not None and state.shape[-1] >= 3:
            p = state.reshape(-1)[:3].tolist()
            self._path_points.append(p)
            rec.log(f"{t}/robot/position", rr.Points3D([p], radii=0.3))
        rational = nxt.get("rational", None)
        if rational is not None:
            rec.log(f"{t}/rational", rr.Scalars([float(rational.reshape(-1)[0])]))
        eta = td.get("eta", None)
        if eta is not None:
            rec.log(f"{t}/eta", rr.Scalars([float(eta.reshape(-1)[0])]))
        for name, key in (("actor", "action_actor"), ("experience", "action_experience"),
                          ("applied", ("next", "action_applied"))):
            value = td.get(key, None)
            if value is not None:
                for i, v in enumerate(value.reshape(-1).tolist()):
                    rec.log(f"{t}/action/{name}/{i}", rr.Scalars([v]))
        rec.log(f"{t}/reward/total", rr.Scalars([float(nxt.get("reward").reshape(-1)[0])]))
        terms = nxt.get("reward_terms", None)
        if terms is not None:
            for name, value in terms.items(True, True):
                label = name if isinstance(name, str) else "/".join(name)
                rec.log(f"{t}/reward/{label}", rr.Scalars([float(value.reshape(-1)[0])]))

    def end_trip(self) -> None:
        """Logs the trip's whole trajectory."""
        if self._trip is not None and len(self._path_points) > 1:
            self.rec.log(f"{self._trip}/robot/path", rr.LineStrips3D([self._path_points]))
        self._trip = None

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()
