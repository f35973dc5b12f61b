"""When the Rational-Agent takes over: the trigger rules of the Coordinator and its baselines.

Each trigger is a small state machine over a batch of robots: ``step(...)`` returns, per batch
element, whether the Rational-Agent is in control for this (fast) step, and ``reset(mask)``
clears the elements whose episode restarted. A trigger holds its own settings and is handed to
the ``SafetyCoordinator`` (``trigger=EnergyTrigger(envelope, epsilon=0.5)``), which completes
what it was not given (:meth:`Trigger.bind`: the safety set S, the Rational-Agent as the
shield's backup). A name stands for a trigger without settings of its own (:func:`as_trigger`):

* :class:`SetTrigger` (``"set"``, the paper's eq. 2): rational while the safety
  state is outside S, learning again once it is back inside (optionally by a margin: hysteresis).
* :class:`EnergyTrigger` (Runtime Learning Machine): rational once ``yᵀPy ≥ ε``, for at least
  ``dwell`` steps.
* :class:`ShieldTrigger` (Model Predictive Shielding): keep the learning action only if, after
  one model step with it, the backup policy rolled out with the model stays in S and reaches
  the envelope within ``horizon`` steps.
* :class:`NeverTrigger` (``"none"``, the unsafe DRL baseline): the Learning-Agent always acts
  (a non-finite or out-of-spec action is still a fault the coordinator does not apply).

:class:`StallTrigger` composes with any of them: it adds a progress-aware hand-over (the robot,
inside S, has not come nearer the goal for a while) to the rule it wraps.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from cogrun.checks import check_integer
from cogrun.safety import SafetyEnvelope, SafetySet

__all__ = ["EnergyTrigger", "NeverTrigger", "SetTrigger", "ShieldTrigger", "StallTrigger",
           "Trigger", "as_trigger"]


class _Unbound:
    """A setting the coordinator fills (:meth:`Trigger.bind`): any use before that raises an
    error naming it (the step itself pays no check for it)."""

    def __init__(self, owner: str, name: str) -> None:
        self.what = f"{owner} has no {name}: pass {name}=, or hand it to a SafetyCoordinator"

    def __getattr__(self, attr: str) -> Any:
        if attr.startswith("__") or attr == "what":
            raise AttributeError(attr)
        raise ValueError(self.what)

    def __call__(self, *_: Any, **__: Any) -> Any:
        raise ValueError(self.what)


class Trigger:
    """Base class: per-element ``active`` state, reset by mask. ``reads_state``: ``step`` takes
    the robot's state, not its safety state, as its first argument (the shield's model does)."""

    reads_state = False

    def __init__(self) -> None:
        self.active: torch.Tensor | None = None
        self._one: tuple[torch.Tensor, bool] | None = None  # one robot: (active, as a bool)

    def bind(self, safety_set: SafetySet, backup: Callable[[torch.Tensor], torch.Tensor]
             ) -> Trigger:
        """Completes the trigger from its coordinator: ``safety_set`` (S) and ``backup`` (the
        Rational-Agent's ``state -> action``) fill the settings it was built without; what it
        was given is kept. Returns the trigger."""
        return self

    def active_single(self) -> bool:
        """One robot's ``active`` as a bool (False before the first step)."""
        one = self._one
        if one is not None and one[0] is self.active:  # nothing changed it since step_single
            return one[1]
        return self.active is not None and bool(self.active)

    def _set_single(self, now: bool) -> bool:
        """Records one robot's state from ``step_single``; the ``active`` tensor is rebuilt
        only when the state changes (the fast loop calls this at every sub-step)."""
        one = self._one
        if one is None or one[0] is not self.active or one[1] is not now:
            self.active = torch.tensor(now)
            self._one = (self.active, now)
        return now

    def _state(self, batch_shape: torch.Size, device) -> torch.Tensor:
        if self.active is None or self.active.shape != batch_shape:
            self.active = torch.zeros(batch_shape, dtype=torch.bool, device=device)
        return self.active

    def reset(self, mask: torch.Tensor | None = None) -> None:
        """Forgets the state of the elements where ``mask`` is True (all when ``None``)."""
        if self.active is None:
            return
        if mask is None:
            self.active = None
        else:
            self.active = self.active & ~mask.reshape(self.active.shape)


class SetTrigger(Trigger):
    """Rational while ``y ∉ S``; hands back once ``margin(y) ≥ hysteresis`` (eq. 2).

    Args:
        safety_set: S; by default the coordinator's (``"set"`` is ``SetTrigger()``).
        hysteresis: the margin S must be re-entered by before control is handed back.

    Examples:
        >>> import torch
        >>> from cogrun.safety import SafetySet
        >>> trig = SetTrigger(SafetySet(torch.eye(1), [-1.0], [1.0]), hysteresis=0.5)
        >>> [bool(trig.step(torch.tensor([v]))) for v in (0.0, 1.2, 0.8, 0.4)]
        [False, True, True, False]
    """

    def __init__(self, safety_set: SafetySet | None = None, hysteresis: float = 0.0) -> None:
        super().__init__()
        if not hysteresis >= 0:
            raise ValueError(f"hysteresis must be >= 0, got {hysteresis}")
        self.safety_set = _Unbound("SetTrigger", "safety_set") if safety_set is None \
            else safety_set
        self.hysteresis = float(hysteresis)

    def bind(self, safety_set: SafetySet, backup: Callable) -> SetTrigger:
        if isinstance(self.safety_set, _Unbound):
            self.safety_set = safety_set
        return self

    def step(self, y: torch.Tensor, **_: object) -> torch.Tensor:
        active = self._state(y.shape[:-1], y.device)
        margin = self.safety_set.margin(y)  # >= 0 exactly inside S; NaN (never inside) fails
        outside = ~(margin >= 0)
        back = margin >= self.hysteresis
        self.active = torch.where(active, ~back, outside)
        return self.active

    def step_single(self, y, **_: object) -> bool:
        """:meth:`step` for one robot's safety state as a numpy vector (no tensor ops)."""
        margin = self.safety_set.margin_single(y)
        now = not (margin >= self.hysteresis) if self.active_single() else not (margin >= 0)
        return self._set_single(now)


class NeverTrigger(Trigger):
    """Never hands over: the unsafe baseline (DDPG with no safety layer), composed from the
    same coordinator so its transitions carry the same keys.

    Examples:
        >>> import torch
        >>> NeverTrigger().step(torch.tensor([[5.0], [0.0]])).tolist()
        [False, False]
    """

    def step(self, y: torch.Tensor, **_: object) -> torch.Tensor:
        self.active = torch.zeros(y.shape[:-1], dtype=torch.bool, device=y.device)
        return self.active

    def step_single(self, y, **_: object) -> bool:
        return False


class EnergyTrigger(Trigger):
    """Rational once ``energy(y) ≥ epsilon``, for ``dwell`` steps at least (RLM).

    Args:
        envelope: the ``P`` of the energy ``yᵀPy`` (a :class:`~cogrun.safety.SafetyEnvelope`).
        epsilon: the energy that hands over (``> 0``).
        dwell: the fewest (fast) steps the Rational-Agent then keeps control for.

    Examples:
        >>> import torch
        >>> from cogrun.safety import SafetySet, safety_envelope
        >>> env = safety_envelope(SafetySet(torch.eye(1), [-1.0], [1.0]))
        >>> trig = EnergyTrigger(env, epsilon=0.5, dwell=2)
        >>> [bool(trig.step(torch.tensor([v]))) for v in (0.1, 0.9, 0.1, 0.1, 0.1)]
        [False, True, True, False, False]
    """

    def __init__(self, envelope: SafetyEnvelope, epsilon: float = 1.0, dwell: int = 10) -> None:
        super().__init__()
        if not epsilon > 0:
            raise ValueError(f"epsilon must be > 0, got {epsilon}")
        check_integer(dwell, "dwell", 1)
        self.envelope, self.epsilon, self.dwell = envelope, float(epsilon), dwell
        self.left: torch.Tensor | None = None

    def reset(self, mask: torch.Tensor | None = None) -> None:
        super().reset(mask)
        if self.left is not None:
            self.left = None if mask is None else torch.where(
                mask.reshape(self.left.shape), torch.zeros_like(self.left), self.left)

    def step(self, y: torch.Tensor, **_: object) -> torch.Tensor:
        self._state(y.shape[:-1], y.device)
        if self.left is None or self.left.shape != y.shape[:-1]:
            self.left = torch.zeros(y.shape[:-1], dtype=torch.long, device=y.device)
        high = self.envelope.energy(y) >= self.epsilon
        start = (self.left == 0) & high
        self.left = torch.where(start, torch.full_like(self.left, self.dwell), self.left)
        self.active = self.left > 0
        self.left = (self.left - 1).clamp_min(0)
        return self.active


class ShieldTrigger(Trigger):
    """Model Predictive Shielding: the learning action is kept only if it is recoverable.

    Args:
        model: ``(state, action) -> next state`` (batched tensors), consulted at every fast
            sub-step; a step is its own ``dt`` (``ForestNav.shield_model``'s: a learning period).
        envelope: the invariant set the backup must reach (``energy ≤ 1``).

    Keyword Args:
        horizon: ``N``, the number of backup steps allowed to reach the envelope.
        safety_fn: maps a state to the safety state (identity by default).
        backup: ``state -> action``, the backup policy; by default the coordinator's
            Rational-Agent.
        safety_set: S, on ``safety_fn(state)``; by default the coordinator's.

    ``ShieldTrigger(horizon=20, **env.shield_model())`` is the shield of a
    :class:`~cogrun.envs.ForestNav` (its ``model``, ``envelope`` and ``safety_fn``).

    Examples:
        >>> import torch
        >>> from cogrun.safety import SafetySet, safety_envelope
        >>> S = SafetySet(torch.eye(1), [-1.0], [1.0])
        >>> inner = SafetySet(torch.eye(1), [-0.5], [0.5])
        >>> shield = ShieldTrigger(lambda s, a: s + a, safety_envelope(inner), horizon=3,
        ...                        backup=lambda s: -0.5 * s, safety_set=S)
        >>> shield.step(torch.tensor([[0.0], [0.0]]), action=torch.tensor([[0.3], [1.5]])).tolist()
        [False, True]
    """

    reads_state = True

    def __init__(
        self,
        model: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
        envelope: SafetyEnvelope,
        *,
        horizon: int = 20,
        safety_fn: Callable[[torch.Tensor], torch.Tensor] | None = None,
        backup: Callable[[torch.Tensor], torch.Tensor] | None = None,
        safety_set: SafetySet | None = None,
    ) -> None:
        super().__init__()
        check_integer(horizon, "horizon", 1)
        if not callable(model):
            raise ValueError(f"model must be callable (state, action) -> state, got {model!r}")
        self.model = model
        self.backup = _Unbound("ShieldTrigger", "backup") if backup is None else backup
        self.safety_set = _Unbound("ShieldTrigger", "safety_set") if safety_set is None \
            else safety_set
        self.envelope, self.horizon = envelope, horizon
        self.safety_fn = safety_fn if safety_fn is not None else (lambda s: s)

    def bind(self, safety_set: SafetySet, backup: Callable) -> ShieldTrigger:
        if isinstance(self.safety_set, _Unbound):
            self.safety_set = safety_set
        if isinstance(self.backup, _Unbound):
            self.backup = backup
        return self

    def recoverable(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Per element: one model step with ``action``, then the backup reaches the envelope
        within ``horizon`` steps without leaving S."""
        s = self.model(state, action)
        ok = self.safety_set.contains(self.safety_fn(s))
        reached = self.envelope.contains(self.safety_fn(s))
        for _ in range(self.horizon):
            if bool((reached | ~ok).all()):
                break
            s = self.model(s, self.backup(s))
            y = self.safety_fn(s)
            ok = ok & (reached | self.safety_set.contains(y))
            reached = reached | self.envelope.contains(y)
        return ok & reached

    def step(self, y: torch.Tensor, *, action: torch.Tensor | None = None,
             **_: object) -> torch.Tensor:
        """``y`` is the robot's state (``reads_state``): the model's input."""
        if action is None:
            raise ValueError("the shield needs the proposed learning action")
        self._state(y.shape[:-1], y.device)
        finite = torch.isfinite(action).reshape(*y.shape[:-1], -1).all(-1)
        safe_action = torch.where(finite.unsqueeze(-1), action, torch.zeros_like(action))
        self.active = ~(finite & self.recoverable(y, safe_action))
        return self.active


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


_NAMED: dict[str, Callable[[], Trigger]] = {"set": SetTrigger, "none": NeverTrigger}
_CONFIGURED = {"energy": "EnergyTrigger(envelope, epsilon=..., dwell=...)",
               "shield": "ShieldTrigger(model, envelope, horizon=...)"}


def as_trigger(trigger: str | Trigger) -> Trigger:
    """``trigger`` itself, or the trigger a name stands for. A name stands only for a trigger
    without settings of its own: ``"set"`` is ``SetTrigger()`` (S and no hysteresis),
    ``"none"`` is ``NeverTrigger()``; the others are built with their settings.

    Examples:
        >>> type(as_trigger("set")).__name__, as_trigger("set").hysteresis
        ('SetTrigger', 0.0)
        >>> as_trigger("energy")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        ValueError: trigger='energy' has settings of its own: pass trigger=EnergyTrigger(...
    """
    if isinstance(trigger, Trigger):
        return trigger
    if isinstance(trigger, str) and trigger in _NAMED:
        return _NAMED[trigger]()
    if isinstance(trigger, str) and trigger in _CONFIGURED:
        raise ValueError(f"trigger={trigger!r} has settings of its own: pass "
                         f"trigger={_CONFIGURED[trigger]}")
    raise ValueError(f"trigger must be a Trigger or one of {sorted(_NAMED)} (a trigger without "
                     f"settings), got {trigger!r}")
