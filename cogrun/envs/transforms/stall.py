"""``StallTrigger``: a progress-aware hand-over around any safety trigger."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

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
        self.stalled: torch.Tensor | bool | None = None
        self._batch: _Progress | None = None  # the rule's state for a batch, tensors
        self._single: _Progress | None = None  # step_single's, plain numbers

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
        batch = self._batch
        if mask is None or batch is None:
            self._batch = self.stalled = None
            return
        m = mask.reshape(batch.best.shape)
        batch.best = torch.where(m, torch.full_like(batch.best, math.inf), batch.best)
        batch.since = torch.where(m, torch.zeros_like(batch.since), batch.since)
        batch.spells = torch.where(m, torch.zeros_like(batch.spells), batch.spells)
        batch.holding = batch.holding & ~m
        self.stalled = None if self.stalled is None else self.stalled & ~m

    def step(self, y: torch.Tensor, *, state: torch.Tensor | None = None,
             action: torch.Tensor | None = None, **_: object) -> torch.Tensor:
        if state is None:
            raise ValueError("StallTrigger needs the robot's state (state=) for its distance")
        inner = self.inner.step(y, action=action, state=state)
        d = torch.as_tensor(self.distance(state), dtype=torch.float64).reshape(inner.shape)
        d = d.to(inner.device)
        if self._batch is None or self._batch.best.shape != d.shape:
            self._batch = _Progress.zeros_like(d)
        holding = _stall_rule(self, self._batch, d, _TENSOR)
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
        if self._single is None:
            self._single = _Progress(math.inf, 0, False, 0.0, 0)
        holding = _stall_rule(self, self._single, d, _PLAIN)
        self.stalled = holding and not inner
        return self._set_single(inner or holding)


@dataclass(slots=True)
class _Progress:
    """The stall rule's state: the distance at the last progress (``best``), the steps since
    (``since``), whether it holds control (``holding``) and until which distance
    (``target``), and the hand-overs so far this episode (``spells``). Plain numbers for one
    robot, tensors for a batch."""

    best: Any
    since: Any
    holding: Any
    target: Any
    spells: Any

    @classmethod
    def zeros_like(cls, d: torch.Tensor) -> _Progress:
        def count() -> torch.Tensor:
            return torch.zeros(d.shape, dtype=torch.long, device=d.device)
        return cls(torch.full_like(d, math.inf), count(),
                   torch.zeros(d.shape, dtype=torch.bool, device=d.device), torch.zeros_like(d),
                   count())


class _Ops(NamedTuple):
    """What the rule needs of its numbers: tensors' or plain Python's."""

    where: Callable[[Any, Any, Any], Any]
    not_: Callable[[Any], Any]
    isinf: Callable[[Any], Any]
    power: Callable[[float, Any, Any], Any]  # escalate ** spells, in d's precision
    any: Callable[[Any], bool]


_TENSOR = _Ops(torch.where, torch.logical_not, torch.isinf,
               lambda base, k, d: base ** k.to(d.dtype), lambda x: bool(x.any()))
_PLAIN = _Ops(lambda c, a, b: a if c else b, lambda x: not x, math.isinf,
              lambda base, k, d: base ** k, bool)


def _stall_rule(rule: StallTrigger, m: _Progress, d: Any, ops: _Ops) -> Any:
    """One step of the stall rule on the distances to go ``d`` (updating ``m``): whether it
    holds control. Released once ``d`` reaches the target; progress is ``progress`` nearer
    than the best; a hand-over starts after ``patience`` without progress or ``setback``
    farther than the best, with the target ``resume · escalate^spells`` nearer than the best
    (none, −∞, when it starts within ``finish`` of the goal). One rule for a batch's tensors
    and one robot's numbers (``ops``)."""
    released = m.holding & (d <= m.target)
    gained = ops.not_(m.holding) & (d < m.best - rule.progress)
    fresh = released | gained | ops.isinf(m.best)
    m.best = ops.where(fresh, d, m.best)
    m.since = ops.where(fresh, 0, m.since + 1)
    m.holding = m.holding & ops.not_(released)
    start = ops.not_(m.holding) & ((m.since >= rule.patience_steps)
                                   | (d > m.best + rule.setback))
    if ops.any(start):
        target = m.best - rule.resume * ops.power(rule.escalate, m.spells, d)
        if rule.finish is not None:  # a hand-over begun within finish: kept to the end
            target = ops.where(d <= rule.finish, -math.inf, target)
        m.target = ops.where(start, target, m.target)
        m.spells = m.spells + start
        m.holding = m.holding | start
    return m.holding
