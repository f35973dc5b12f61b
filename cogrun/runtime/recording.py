"""Trips and metrics recorded for the rerun viewer.

:class:`EpisodeRecorder` writes each trip of a life to its own ``.rrd`` file in a folder
(``recordings/trip001.rrd``, ``trip002.rrd``, ...), each trip on its own timeline. Every file
belongs to one rerun recording (one ``recording_id`` for the life), so the viewer shows them
as one: ``rerun recordings/*.rrd``. A trip's file is finished (its footer written) when the trip
ends: a life killed mid-trip leaves only that trip's file unfinished, and a resumed life
drops it with the other trips lost since the checkpoint (:func:`drop_trips_after`), so every
file left verifies (``rerun rrd verify``) and holds a trip the life's records count.

Per trip ``n`` (timeline ``trip003``, sequence = learning step), under ``trip003/``:
``world/trees`` (the trees as points with their radii, static), ``world/goal`` (static),
``robot/position`` (every step), ``robot/path`` (the whole trajectory, at the end),
``rational`` (1 while the Rational-Agent was in control), ``eta``, ``action/{actor,experience,
applied}/<i>``, ``reward/<term>`` and, every ``camera_every`` steps when asked, ``camera``
(the env's ``render()`` frame, JPEG-compressed). ``rerun.chunk.RrdReader`` reads a file back.

What a file weighs: 1.08 kB a learning step on a 300-step forest trip, nearly all of it the
~20 scalar entities logged each step. Rerun batches what is logged into chunks every
``flush_seconds`` of wall time; its default (0.2 s, a live viewer's) cut that trip into
chunks of ~6 rows whose headers outweighed the data (3.4 kB a step). A camera frame adds
9 kB as JPEG (461 kB raw at 320 × 480).

:class:`RerunLogger` is a ``torchrl.record.loggers.Logger`` (scalars, histograms, videos,
hyper-parameters) writing into a rerun recording, its own ``.rrd`` or an
:class:`EpisodeRecorder`'s: a TorchRL training script swaps it in for ``CSVLogger``.

Examples:
    >>> import tempfile, torch
    >>> from pathlib import Path
    >>> from tensordict import TensorDict
    >>> folder = Path(tempfile.mkdtemp()) / "recordings"
    >>> rec = EpisodeRecorder(folder)
    >>> rec.start_trip(1)
    >>> td = TensorDict({"action": torch.zeros(1), "next": {"reward": torch.ones(1),
    ...                  "rational": torch.tensor([True])}}, [])
    >>> rec.log_step(0, td)
    >>> rec.end_trip()
    >>> rec.close()
    >>> [p.name for p in folder.iterdir()]
    ['trip001.rrd']
    >>> logger = RerunLogger("run", log_dir=tempfile.mkdtemp())
    >>> logger.log_scalar("loss_value", 0.5, step=1)
    >>> logger.close()
    >>> logger.path.name
    'run.rrd'
"""

from __future__ import annotations

import uuid
from collections.abc import Sequence
from datetime import timedelta
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import torch
import yaml
from tensordict import TensorDictBase
from torchrl.record.loggers import Logger

from cogrun.runtime.trip_log import reward_terms

__all__ = ["EpisodeRecorder", "RerunLogger", "drop_trips_after", "life_recording", "trip_file"]


class EpisodeRecorder:
    """Writes a life's trips, one ``.rrd`` each, into ``folder`` as they happen (see the
    module docstring).

    Args:
        folder: where the trip files go (created).
        application_id: rerun's application id.
        recording_id: the life's recording id, the same in every file (a resumed life passes
            its own, so the viewer merges its files); a new one by default.
        flush_seconds: rerun's chunk batching period (wall time).
    """

    def __init__(self, folder: str | Path, application_id: str = "cogrun", *,
                 recording_id: str | None = None, flush_seconds: float = 10.0) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.recording_id = recording_id or str(uuid.uuid4())
        config = rr.ChunkBatcherConfig(flush_tick=timedelta(seconds=flush_seconds))
        self.rec = rr.RecordingStream(application_id, recording_id=self.recording_id,
                                      batcher_config=config)
        self.path: Path | None = None  # the trip file being written
        self._trip: str | None = None
        self._path_points: list[list[float]] = []

    def start_trip(self, trip: int, world=None, origin=None) -> None:
        """Opens trip ``trip``'s file and timeline (what was logged since the last trip
        ended, such as hyper-parameters, goes into it); ``world`` (a ForestNav ``World``)
        adds its trees and goal, shifted by ``origin`` (the odometry frame's origin) to match
        the states."""
        self.path = self.folder / trip_file(trip)
        self.rec.save(self.path)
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

    def log_step(self, step: int, td: TensorDictBase, frame: np.ndarray | None = None) -> None:
        """One learning step: ``td`` as ``env.step`` returned it (root and ``next``); ``frame``
        an optional camera image (H × W × 3, uint8)."""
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
        for label, value in reward_terms(nxt).items():
            rec.log(f"{t}/reward/{label}", rr.Scalars([value]))
        if frame is not None:
            rec.log(f"{t}/camera", rr.Image(np.asarray(frame)).compress(jpeg_quality=85))

    def end_trip(self) -> None:
        """Logs the trip's whole trajectory and finishes its file."""
        if self._trip is not None and len(self._path_points) > 1:
            self.rec.log(f"{self._trip}/robot/path", rr.LineStrips3D([self._path_points]))
        self._trip = None
        if self.path is not None:
            self.rec.flush()
            self.rec.disconnect()  # the footer: the file is whole (later logs wait in memory)
            self.path = None

    def close(self) -> None:
        """Finishes the file being written, if any (a trip cut short is left as it is)."""
        if self.path is not None:
            self.rec.flush()
            self.rec.disconnect()
            self.path = None


def trip_file(trip: int) -> str:
    """The name of trip ``trip``'s file in a recorder's folder: ``trip007.rrd``."""
    return f"trip{trip:03d}.rrd"


def drop_trips_after(folder: Path, trips: int) -> list[Path]:
    """Removes the files of ``folder``'s trips after trip ``trips`` (a resumed life's: lost
    with the process, redone); returns them."""
    dropped = []
    for path in sorted(Path(folder).glob("trip*.rrd")):
        number = path.stem[len("trip"):]
        if number.isdigit() and int(number) > trips:
            path.unlink()
            dropped.append(path)
    return dropped


class RerunLogger(Logger):
    """A TorchRL ``Logger`` that writes into a rerun recording.

    Scalars go to ``<exp_name>/<name>`` on the timeline ``timeline`` (at the ``step``
    argument; without one, a counter per name), histograms to bar charts, videos to image
    frames on the timeline ``frame``, hyper-parameters to a YAML text document ``hparams``
    (static), all under ``<exp_name>/``.

    Args:
        exp_name: the experiment; its recording is ``<log_dir>/<exp_name>.rrd``.
        log_dir: the folder of that file (created).
        recording: write into this open ``rr.RecordingStream`` instead (for instance an
            :class:`EpisodeRecorder`'s ``rec``, so one file holds trips and metrics); the
            logger then never closes it.
        timeline: the rerun timeline of the ``step`` argument.
    """

    def __init__(self, exp_name: str, log_dir: str | Path = ".", *,
                 recording: rr.RecordingStream | None = None, timeline: str = "step") -> None:
        self._external = recording
        self.timeline = timeline
        self.path = Path(log_dir) / f"{exp_name}.rrd"
        self._counters: dict[str, int] = {}
        super().__init__(exp_name=exp_name, log_dir=str(log_dir))

    def _create_experiment(self) -> rr.RecordingStream:
        if self._external is not None:
            return self._external
        self.path.parent.mkdir(parents=True, exist_ok=True)
        rec = rr.RecordingStream("cogrun")
        rec.save(self.path)
        return rec

    def _step(self, name: str, step: int | None) -> int:
        if step is None:
            step = self._counters.get(name, -1) + 1
        self._counters[name] = int(step)
        return int(step)

    def log_scalar(self, name: str, value: float, step: int | None = None) -> None:
        value = float(value.item() if isinstance(value, torch.Tensor) else value)
        self.experiment.set_time(self.timeline, sequence=self._step(name, step))
        self.experiment.log(f"{self.exp_name}/{name}", rr.Scalars([value]))

    def log_histogram(self, name: str, data: Sequence, **kwargs: Any) -> None:
        """``data`` as a bar chart of ``bins`` (default 30) bins; ``step`` as for scalars."""
        values = np.asarray(torch.as_tensor(data).detach().cpu(), dtype=np.float64).reshape(-1)
        counts, _ = np.histogram(values, bins=int(kwargs.get("bins", 30)))
        self.experiment.set_time(self.timeline, sequence=self._step(name, kwargs.get("step")))
        self.experiment.log(f"{self.exp_name}/histograms/{name}", rr.BarChart(counts))

    def log_video(self, name: str, video: torch.Tensor, step: int | None = None,
                  **kwargs: Any) -> None:
        """``video`` as ``[T, C, H, W]`` or ``[B, T, C, H, W]`` (TorchRL's layout, uint8):
        one image per frame, the first batch element."""
        frames = torch.as_tensor(video).detach().cpu()
        if frames.ndim == 5:
            frames = frames[0]
        if frames.ndim != 4:
            raise ValueError(f"RerunLogger.log_video expects [T, C, H, W] or [B, T, C, H, W], "
                             f"got shape {tuple(frames.shape)}")
        start = self._step(name, step) * len(frames)
        for i, frame in enumerate(frames.permute(0, 2, 3, 1).numpy()):
            self.experiment.set_time("frame", sequence=start + i)
            self.experiment.log(f"{self.exp_name}/videos/{name}", rr.Image(frame))

    def log_hparams(self, cfg: Any) -> None:
        data = cfg if isinstance(cfg, dict) else dict(cfg)
        text = "```yaml\n" + yaml.safe_dump(data, sort_keys=False) + "```"
        self.experiment.log(f"{self.exp_name}/hparams",
                            rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN), static=True)

    def flush(self, timeout: float | None = None) -> None:
        self.experiment.flush()

    def shutdown(self, timeout: float | None = None) -> None:
        if self._service_shutdown:
            return
        self.experiment.flush()
        if self._external is None:
            self.experiment.disconnect()
        self._service_shutdown = True

    def _checkpoint_state(self) -> dict[str, Any]:
        return {"counters": dict(self._counters)}

    def _load_checkpoint_state(self, state_dict) -> None:
        self._counters = dict(state_dict.get("counters", {}))

    def __repr__(self) -> str:
        return f"RerunLogger(exp_name={self.exp_name!r}, path={str(self.path)!r})"


def life_recording(run_dir: Path, recording_id: str
                   ) -> tuple[EpisodeRecorder, RerunLogger, RerunLogger]:
    """A life's rerun recording in ``run_dir/recordings``: the trips' recorder, and the loggers
    of the trips' metrics (timeline ``trip``) and of the learner's losses (timeline
    ``update``), all in the one recording ``recording_id``."""
    recorder = EpisodeRecorder(run_dir / "recordings", recording_id=recording_id)
    trips = RerunLogger("trips", run_dir, recording=recorder.rec, timeline="trip")
    learner = RerunLogger("learner", run_dir, recording=recorder.rec, timeline="update")
    return recorder, trips, learner
