"""An evaluation trip: a life's learned policy driven without learning
(``RuntimeLife.trip(learn=False)``, ``cogrun eval``): no exploration noise, nothing stored, no
update, and the life's counters stay as they are."""

from __future__ import annotations

import time
from typing import Any

import torch
from torchrl.envs.utils import step_mdp

from cogrun.runtime.build import StepHook
from cogrun.runtime.trip_log import TripStats

__all__ = ["evaluation_trip"]


def evaluation_trip(base, env, actor, replay, on_step: StepHook | None = None
                    ) -> dict[str, Any]:
    """One trip of ``env`` (the coordinator over ``base``) driven by ``actor`` (a life's
    blended actor, without its noise): the trip's :class:`TripStats` row and its wall time.
    Nothing goes into ``replay`` (the life's buffers), but the experience action is ranked
    against the newest transition, as in a learning trip; ``on_step(base, td)`` is called
    after every step."""
    start = time.perf_counter()
    td = env.reset()
    stats = TripStats()
    try:
        while True:
            with torch.no_grad():
                td = actor(td)
            td = env.step(td)
            stats.add(td)
            if on_step is not None:
                on_step(base, td)
            replay.set_query(td.exclude("collector"))
            if bool(td["next", "done"]):
                break
            td = step_mdp(td)
    finally:
        replay.set_query(None)
    return {**stats.row(base, td["next"]), "wall_seconds": time.perf_counter() - start}
