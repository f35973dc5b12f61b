"""``StallTrigger``: a progress-aware hand-over around any safety trigger."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import torch

from cogrun.envs.transforms.triggers import Trigger, as_trigger
from cogrun.safety import SafetySet

__all__ = ["StallTrigger"]


class StallTrigger(Trigger):
    """Progress-aware coordination: the Rational-Agent also takes over when the robot has not
    come ``progress`` nearer the goal for ``patience`` seconds, or has gone ``setback``
    farther than the best it had reached, and hands back once it is ``resume`` nearer than
    that best (``resume · escalate^k`` on the ``k+1``-th hand-over of an episode: with
    ``escalate > 1`` a Learning-Agent that keeps losing the way is handed back less and less
    of it, so a trip costs at most a few patiences more than the Rational-Agent alone), and
    never when the hand-over began within ``finish`` of the goal (the Rational-Agent finishes
    the trip: a Learning-Agent that has not learnt the last metres circles the goal, handed
    back after each metre the Rational-Agent gains); the wrapped trigger (``inner``: a
    :class:`Trigger`, or the name of one without settings, ``"set"`` or ``"none"``) hands over
    for safety as before. ``active`` is either; ``stalled`` is the stall rule alone
    (the inner trigger not active), which the coordinator records as ``stall``.

    The clock runs whoever is in control: a Learning-Agent that drives into the safety set's
    bound, is handed back at its rim and drives in again makes no progress and is caught; one
    that turns back (or into a pocket the map then shows closed: the distance to go jumps) is
    caught at once, before it undoes what the Rational-Agent gained.
    While the stall holds, the Rational-Agent's route takes the robot on (around a gap the set
    closes, past a remembered hazard).

    Args:
        inner: the safety trigger (a name as :func:`as_trigger` reads it); the coordinator
            binds it as it binds any trigger (:meth:`Trigger.bind`).
        distance: ``state -> distance to go`` (batched tensors, or a numpy vector), e.g.
            :meth:`~cogrun.envs.ForestNav.goal_distance`.
        patience: seconds without progress before the hand-over (``T``).
        progress: metres nearer the goal that count as progress.
        resume: metres nearer than the best reached before control is handed back.
        setback: metres farther than the best reached that hand over at once (``None``: only
            the patience).
        escalate: the factor on ``resume`` after each hand-over in an episode (1: none).
        finish: metres to go within which a stall hand-over is kept to the episode's end
            (``None``: every hand-over is handed back at ``resume``).
        dt: the period of :meth:`step` (the coordinator's fast step).

    Examples:
        >>> import torch
        >>> from cogrun.envs import SetTrigger
        >>> from cogrun.safety import SafetySet
        >>> S = SafetySet(torch.eye(1), [-1.0], [1.0])
        >>> trig = StallTrigger(SetTrigger(S), lambda s: s[..., 0], patience=0.3, progress=0.5,
        ...                     resume=1.0, dt=0.1)
        >>> y = torch.zeros(1)
        >>> [bool(trig.step(y, state=torch.tensor([d]))) for d in (9.0, 8.9, 8.8, 8.7, 8.5, 7.9)]
        [False, False, False, True, True, False]
        >>> trig = StallTrigger(SetTrigger(S), lambda s: s[..., 0], patience=0.3, setback=0.5,
        ...                     dt=0.1)
        >>> [bool(trig.step(y, state=torch.tensor([d]))) for d in (9.0, 9.3, 9.6, 8.5, 7.9)]
        [False, False, True, True, False]
        >>> trig = StallTrigger(SetTrigger(S), lambda s: s[..., 0], patience=0.3, setback=0.5,
        ...                     escalate=2.0, dt=0.1)   # the second hand-over needs 2 m
        >>> [bool(trig.step(y, state=torch.tensor([d])))
        ...  for d in (9.0, 9.6, 7.9, 8.5, 6.5, 5.8)]
        [False, True, False, True, True, False]
        >>> trig = StallTrigger(SetTrigger(S), lambda s: s[..., 0], patience=0.3, setback=0.5,
        ...                     finish=3.5, dt=0.1)   # began within 3.5 m: kept
        >>> [bool(trig.step(y, state=torch.tensor([d]))) for d in (2.5, 3.1, 1.4, 1.1)]
        [False, True, True, True]
    """

    def __init__(self, inner: str | Trigger, distance: Callable, *, patience: float = 10.0,
                 progress: float = 0.5, resume: float = 1.0, setback: float | None = None,
                 escalate: float = 1.0, finish: float | None = None,
                 dt: float = 1.0 / 200.0) -> None:
        super().__init__()
        for name, value in (("patience", patience), ("progress", progress), ("resume", resume),
                            ("dt", dt), ("setback", 1.0 if setback is None else setback),
                            ("finish", 1.0 if finish is None else finish)):
            if not value > 0:
                raise ValueError(f"{name} must be > 0, got {value}")
        if not escalate >= 1.0:
            raise ValueError(f"escalate must be >= 1 (the resume distance never shrinks), got "
                             f"{escalate}")
        if isinstance(inner, StallTrigger):
            raise ValueError("a StallTrigger wraps a safety trigger, not another StallTrigger")
        self.inner = as_trigger(inner)
        self.distance = distance
        self.patience_steps = max(1, math.ceil(patience / dt - 1e-9))
        self.progress, self.resume = float(progress), float(resume)
        self.setback = math.inf if setback is None else float(setback)
        self.escalate = float(escalate)
        self.finish = None if finish is None else float(finish)
        self._spells: torch.Tensor | None = None  # hand-overs so far this episode
        self.stalled: torch.Tensor | None = None
        self._best: torch.Tensor | None = None  # distance at the last progress
        self._since: torch.Tensor | None = None  # steps since then
        self._holding: torch.Tensor | None = None
        self._target: torch.Tensor | None = None  # the distance that hands back
        self._single: dict | None = None  # step_single's state, plain numbers

    @property
    def reads_state(self) -> bool:  # what the wrapped rule reads first
        return self.inner.reads_state

    @property
    def one_robot(self) -> bool:  # a one-robot path where the wrapped rule has one
        return self.inner.one_robot

    def bind(self, safety_set: SafetySet, backup: Callable) -> StallTrigger:
        self.inner.bind(safety_set, backup)
        return self

    def reset(self, mask: torch.Tensor | None = None) -> None:
        self.inner.reset(mask)
        super().reset(mask)
        if mask is None or bool(mask.all()):
            self._single = None
        if mask is None or self._best is None:
            self._best = self._since = self._holding = self._target = self.stalled = None
            self._spells = None
            return
        m = mask.reshape(self._best.shape)
        self._best = torch.where(m, torch.full_like(self._best, math.inf), self._best)
        self._since = torch.where(m, torch.zeros_like(self._since), self._since)
        self._spells = torch.where(m, torch.zeros_like(self._spells), self._spells)
        self._holding = self._holding & ~m
        self.stalled = None if self.stalled is None else self.stalled & ~m

    def _progress(self, d: torch.Tensor) -> torch.Tensor:
        """One step of the stall rule on the distances ``d``: whether it holds control."""
        if self._best is None or self._best.shape != d.shape:
            self._best = torch.full_like(d, math.inf)
            self._since = torch.zeros(d.shape, dtype=torch.long, device=d.device)
            self._holding = torch.zeros(d.shape, dtype=torch.bool, device=d.device)
            self._target = torch.zeros_like(d)
            self._spells = torch.zeros(d.shape, dtype=torch.long, device=d.device)
        released = self._holding & (d <= self._target)
        gained = ~self._holding & (d < self._best - self.progress)
        fresh = released | gained | torch.isinf(self._best)
        self._best = torch.where(fresh, d, self._best)
        self._since = torch.where(fresh, torch.zeros_like(self._since), self._since + 1)
        self._holding = self._holding & ~released
        start = ~self._holding & ((self._since >= self.patience_steps)
                                  | (d > self._best + self.setback))
        resume = self.resume * self.escalate ** self._spells.to(d.dtype)
        target = self._best - resume
        if self.finish is not None:  # a hand-over begun within finish: kept to the end
            target = torch.where(d <= self.finish, torch.full_like(d, -math.inf), target)
        self._target = torch.where(start, target, self._target)
        self._spells = self._spells + start.long()
        self._holding = self._holding | start
        return self._holding

    def step(self, y: torch.Tensor, *, state: torch.Tensor | None = None,
             action: torch.Tensor | None = None, **_: object) -> torch.Tensor:
        if state is None:
            raise ValueError("StallTrigger needs the robot's state (state=) for its distance")
        inner = self.inner.step(y, action=action, state=state)
        d = torch.as_tensor(self.distance(state), dtype=torch.float64).reshape(inner.shape)
        holding = self._progress(d.to(inner.device))
        self.stalled = holding & ~inner
        self.active = inner | holding
        return self.active

    def step_single(self, y, *, state=None, **_: object) -> bool:
        """:meth:`step` for one robot (the inner trigger's ``step_single``; plain floats)."""
        if state is None:
            raise ValueError("StallTrigger needs the robot's state (state=) for its distance")
        inner = bool(self.inner.step_single(y))
        s = state.detach().cpu().numpy() if isinstance(state, torch.Tensor) else state
        d = float(np.asarray(self.distance(s)).reshape(-1)[0])
        one = self._single
        if one is None:
            one = self._single = {"best": math.inf, "since": 0, "holding": False,
                                  "target": 0.0, "spells": 0}
        if one["holding"] and d <= one["target"]:
            one.update(holding=False, best=d, since=0)
        elif not one["holding"] and (d < one["best"] - self.progress
                                     or math.isinf(one["best"])):
            one.update(best=d, since=0)
        else:
            one["since"] += 1
        if not one["holding"] and (one["since"] >= self.patience_steps
                                   or d > one["best"] + self.setback):
            resume = self.resume * self.escalate ** one["spells"]
            kept = self.finish is not None and d <= self.finish
            target = -math.inf if kept else one["best"] - resume
            one.update(holding=True, target=target, spells=one["spells"] + 1)
        holding = one["holding"]
        self.stalled = holding and not inner
        return self._set_single(inner or holding)
