"""Trips and metrics recorded for the rerun viewer.

:class:`EpisodeRecorder` writes trips to one ``.rrd`` file, each trip on its own timeline.

Per trip ``n`` (timeline ``trip003``, sequence = learning step), under ``trip003/``:
``world/trees`` (the trees as points with their radii, static), ``world/goal`` (static),
``robot/position`` (every step), ``robot/path`` (the whole trajectory, at the end),
``rational`` (1 while the Rational-Agent was in control), ``eta``, ``action/{actor,experience,
applied}/<i>``, ``reward/<term>`` and, every ``camera_every`` steps when asked, ``camera``
(the env's ``render()`` frame). ``rerun episodes.rrd`` opens it; ``rerun.chunk.RrdReader`` reads
it back.

:class:`RerunLogger` is a ``torchrl.record.loggers.Logger`` (scalars, histograms, videos,
hyper-parameters) writing into a rerun recording, its own ``.rrd`` or an
:class:`EpisodeRecorder`'s: a TorchRL training script swaps it in for ``CSVLogger``.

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
    >>> logger = RerunLogger("run", log_dir=tempfile.mkdtemp())
    >>> logger.log_scalar("loss_value", 0.5, step=1)
    >>> logger.close()
    >>> logger.path.name
    'run.rrd'
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import torch
import yaml
from tensordict import TensorDictBase
from torchrl.record.loggers import Logger

__all__ = ["EpisodeRecorder", "RerunLogger"]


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
        terms = nxt.get("reward_terms", None)
        if terms is not None:
            for name, value in terms.items(True, True):
                label = name if isinstance(name, str) else "/".join(name)
                rec.log(f"{t}/reward/{label}", rr.Scalars([float(value.reshape(-1)[0])]))
        if frame is not None:
            rec.log(f"{t}/camera", rr.Image(np.asarray(frame)))

    def end_trip(self) -> None:
        """Logs the trip's whole trajectory."""
        if self._trip is not None and len(self._path_points) > 1:
            self.rec.log(f"{self._trip}/robot/path", rr.LineStrips3D([self._path_points]))
        self._trip = None

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()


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
