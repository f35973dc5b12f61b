"""The saved state of :class:`~cogrun.replay.CognitiveSampler` and its schema version.

The state holds, per storage slot, the write step (int64) and the family id (int32, or one of
the codes :data:`PENDING` and :data:`UNWRITTEN`), saved up to the last slot ever touched; the
write bookkeeping; the query set by ``set_query``; and the activation tracker's state. Version
:data:`STATE_VERSION` (2) is written; version 1 (unversioned, full-length arrays, with per-slot
centred norms, a centre and two maxima) still loads.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

__all__ = [
    "PENDING",
    "STATE_FILE",
    "STATE_VERSION",
    "UNWRITTEN",
    "SamplerState",
    "load_state",
    "save_state",
]

PENDING = -1  # family id of a slot written but not yet featurised
UNWRITTEN = -2  # family id of a slot never written
STATE_FILE = "cognitive_sampler.pt"
STATE_VERSION = 2  # 1 (unversioned): also held centred norms, a centre and two maxima


@dataclass
class SamplerState:
    """A sampler's state, unpacked: per-slot arrays at full length (the storage's capacity).

    Attributes:
        config: the sampler's configuration (a state loads only into the same one).
        write_step: ``[size]`` int64 write step per slot (``-1``: never written).
        family: ``[size]`` int32 family id per slot, or :data:`PENDING` / :data:`UNWRITTEN`.
        pending: int64 slots written and not yet featurised.
        count: writes so far (the newest has step ``count − 1``).
        high: one past the largest slot ever written.
        last_index: the slot of the newest write (``-1``: none).
        n_excluded: slots excluded from sampling (non-finite values).
        query: the query set by ``set_query`` (a TensorDict, or ``{key: [1, d]}`` rows for a
            storage of tensors or pytrees), or ``None``.
        tracker: the :class:`~cogrun.replay.activation.ActivationTracker` state.

    Examples:
        >>> fill = torch.full((100,), UNWRITTEN, dtype=torch.int32)
        >>> fill[:3] = 0
        >>> state = SamplerState({"decay": 0.5}, torch.arange(100), fill,
        ...                      torch.empty(0, dtype=torch.int64), 3, 3, 2, 0, None, {})
        >>> saved = state.to_dict()
        >>> saved["version"], saved["size"], saved["family"].tolist()
        (2, 100, [0, 0, 0])
        >>> loaded = SamplerState.from_dict(saved, {"decay": 0.5}, torch.device("cpu"))
        >>> torch.equal(loaded.family, fill)
        True
    """

    config: dict[str, Any]
    write_step: torch.Tensor
    family: torch.Tensor
    pending: torch.Tensor
    count: int
    high: int
    last_index: int
    n_excluded: int
    query: TensorDictBase | dict[NestedKey, torch.Tensor] | None
    tracker: dict[str, Any]

    def to_dict(self) -> dict[str, Any]:
        """The saved form, on the CPU: the per-slot arrays up to the last slot touched
        (written, or queued by ``mark_update``), with ``size`` their full length (the slots
        above hold the unwritten fills, so a buffer a few % full saves a few % of them), and
        ``version``, the layout's schema version."""
        touched = (self.family != UNWRITTEN).nonzero()
        high = max(self.high, int(touched.max()) + 1 if touched.numel() else 0)
        return {
            "version": STATE_VERSION,
            "config": self.config,
            "size": self.write_step.numel(),
            "write_step": self.write_step[:high].cpu().clone(),
            "family": self.family[:high].cpu().clone(),
            "pending": self.pending.cpu(),
            "count": self.count,
            "high": self.high,
            "last_index": self.last_index,
            "n_excluded": self.n_excluded,
            "query": _copy(self.query, torch.device("cpu")),
            "tracker": {k: _to_cpu(v) for k, v in self.tracker.items()},
        }

    @classmethod
    def from_dict(
        cls, state_dict: dict[str, Any], config: dict[str, Any], device: torch.device
    ) -> SamplerState:
        """Checks a saved state (version 1 or 2, saved with ``config``, consistent) and
        unpacks it onto ``device``; a ``ValueError`` says what does not fit."""
        version = state_dict.get("version", 1)
        if version not in (1, STATE_VERSION):
            raise ValueError(
                f"CognitiveSampler state has schema version {version!r}; this version of "
                f"cogrun reads versions 1 and {STATE_VERSION}"
            )
        saved_config = state_dict.get("config")
        if saved_config != config:
            raise ValueError(
                f"CognitiveSampler state was saved with another configuration: saved "
                f"{saved_config}, this sampler {config}"
            )
        high = int(state_dict["high"])
        # version 1 also held per-slot centred norms ("sqnorm"): checked, then not needed
        names = ("write_step", "family") + (("sqnorm",) if version == 1 else ())
        rows = {name: state_dict[name] for name in names}
        saved = {t.numel() for t in rows.values()}
        # "size": the compact state (rows [0, high)); without it, an older full-length one
        size = int(state_dict.get("size", next(iter(saved))))
        if len(saved) != 1 or not high <= saved.pop() <= size:
            raise ValueError(
                f"CognitiveSampler state is inconsistent: per-slot arrays of "
                f"{[t.numel() for t in rows.values()]} rows for {high} slots written and a "
                f"length of {size}"
            )
        full = {}
        for name, fill in (("write_step", -1), ("family", UNWRITTEN)):
            saved_rows = rows[name]
            full[name] = torch.full((size,), fill, dtype=saved_rows.dtype, device=device)
            full[name][: saved_rows.numel()] = saved_rows.to(device)
        return cls(
            config=saved_config,
            write_step=full["write_step"],
            family=full["family"],
            pending=state_dict["pending"].to(device),
            count=int(state_dict["count"]),
            high=high,
            last_index=int(state_dict["last_index"]),
            n_excluded=int(state_dict["n_excluded"]),
            query=_copy(state_dict["query"]),
            tracker=state_dict["tracker"],
        )


def save_state(state_dict: dict[str, Any], path: str | Path) -> None:
    """Writes a sampler's state to ``path/cognitive_sampler.pt``, creating the folder.

    Examples:
        >>> import tempfile
        >>> folder = tempfile.mkdtemp()
        >>> save_state({"version": STATE_VERSION}, folder)
        >>> load_state(folder)
        {'version': 2}
    """
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    torch.save(state_dict, path / STATE_FILE)


def load_state(path: str | Path) -> dict[str, Any]:
    """Reads the state that :func:`save_state` wrote under ``path``."""
    file = Path(path) / STATE_FILE
    if not file.exists():
        raise FileNotFoundError(f"no CognitiveSampler state at {file}")
    return torch.load(file, weights_only=False)


def _copy(query: Any, device: torch.device | None = None) -> Any:
    """A copy of a query (a TensorDict or a dict of tensors; ``None``), on ``device``."""
    if query is None:
        return None
    if isinstance(query, TensorDictBase):
        return (query if device is None else query.to(device)).clone()
    return {k: (v if device is None else v.to(device)).clone() for k, v in query.items()}


def _to_cpu(value: Any) -> Any:
    if isinstance(value, torch.Tensor):
        return value.cpu()
    if isinstance(value, (list, tuple)):
        return type(value)(_to_cpu(v) for v in value)
    return value
