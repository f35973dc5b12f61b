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

:class:`~cogrun.envs.StallTrigger` (:mod:`.stall`) composes with any of them: it adds a
progress-aware hand-over (the robot, inside S, has not come nearer the goal for a while) to the
rule it wraps.

:class:`Trigger` is the abstract base: the coordinator calls ``bind``, ``step`` (a batch, on
tensors), ``reset``, and, for one robot where ``one_robot`` is True, ``step_single`` and
``active_single`` (plain floats: the fast loop's path).
"""

from __future__ import annotations

import abc
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from cogrun.checks import check_integer
from cogrun.safety import SafetyEnvelope, SafetySet

__all__ = ["EnergyTrigger", "NeverTrigger", "SetTrigger", "ShieldTrigger", "Trigger",
           "as_trigger"]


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


class Trigger(abc.ABC):
    """Base class: per-element ``active`` state, reset by mask. ``reads_state``: ``step`` takes
    the robot's state, not its safety state, as its first argument (the shield's model does).
    ``one_robot``: the trigger has :meth:`step_single`, the same rule for one robot on plain
    floats, which the coordinator's fast loop then calls instead of :meth:`step`."""

    reads_state = False
    one_robot = False

    @abc.abstractmethod
    def step(self, y: torch.Tensor, *, action: torch.Tensor | None = None,
             state: torch.Tensor | None = None) -> torch.Tensor:
        """One (fast) step for a batch: ``y`` the safety state (the state where
        ``reads_state``), ``action`` the learning action, ``state`` the robot's state; returns
        where the Rational-Agent is in control, a bool tensor of the batch's shape."""

    def step_single(self, y: np.ndarray, *, state: np.ndarray | torch.Tensor | None = None
                    ) -> bool:
        """:meth:`step` for one robot on numpy vectors (a trigger with ``one_robot``)."""
        raise NotImplementedError(f"{type(self).__name__} has no one-robot path (one_robot is "
                                  f"False): call step()")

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

    one_robot = True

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

    one_robot = True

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
