"""When the Rational-Agent takes over: the trigger rules of the Coordinator and its baselines.

Each trigger is a small state machine over a batch of robots: ``step(...)`` returns, per batch
element, whether the Rational-Agent is in control for this (fast) step, and ``reset(mask)``
clears the elements whose episode restarted. The ``SafetyCoordinator`` picks one by name:

* :class:`SetTrigger` (``"set"``, the paper's eq. terminalaction): rational while the safety
  state is outside S, learning again once it is back inside (optionally by a margin: hysteresis).
* :class:`EnergyTrigger` (``"energy"``, Runtime Learning Machine): rational once
  ``yᵀPy ≥ ε``, for at least ``dwell`` steps.
* :class:`ShieldTrigger` (``"shield"``, Model Predictive Shielding): keep the learning action
  only if, after one model step with it, the backup policy rolled out with the model stays in S
  and reaches the envelope within ``horizon`` steps.
* :class:`NeverTrigger` (``"none"``, the unsafe DRL baseline): the Learning-Agent always acts
  (a non-finite or out-of-spec action is still a fault the coordinator does not apply).
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from cogrun.safety import SafetyEnvelope, SafetySet

__all__ = ["EnergyTrigger", "NeverTrigger", "SetTrigger", "ShieldTrigger", "Trigger"]


class Trigger:
    """Base class: per-element ``active`` state, reset by mask."""

    def __init__(self) -> None:
        self.active: torch.Tensor | None = None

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
    """Rational while ``y ∉ S``; hands back once ``margin(y) ≥ hysteresis`` (eq. terminalaction).

    Examples:
        >>> import torch
        >>> from cogrun.safety import SafetySet
        >>> trig = SetTrigger(SafetySet(torch.eye(1), [-1.0], [1.0]), hysteresis=0.5)
        >>> [bool(trig.step(torch.tensor([v]))) for v in (0.0, 1.2, 0.8, 0.4)]
        [False, True, True, False]
    """

    def __init__(self, safety_set: SafetySet, hysteresis: float = 0.0) -> None:
        super().__init__()
        if hysteresis < 0:
            raise ValueError(f"hysteresis must be >= 0, got {hysteresis}")
        self.safety_set = safety_set
        self.hysteresis = float(hysteresis)

    def step(self, y: torch.Tensor, **_: object) -> torch.Tensor:
        active = self._state(y.shape[:-1], y.device)
        margin = self.safety_set.margin(y)  # >= 0 exactly inside S; NaN (never inside) fails
        outside = ~(margin >= 0)
        back = margin >= self.hysteresis
        self.active = torch.where(active, ~back, outside)
        return self.active

    def step_single(self, y) -> bool:
        """:meth:`step` for one robot's safety state as a numpy vector (no tensor ops)."""
        margin = self.safety_set.margin_single(y)
        was = self.active is not None and bool(self.active)
        now = not (margin >= self.hysteresis) if was else not (margin >= 0)
        if self.active is None or was != now or self.active.ndim:
            self.active = torch.tensor(now)
        return now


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

    def step_single(self, y) -> bool:
        return False


class EnergyTrigger(Trigger):
    """Rational once ``energy(y) ≥ epsilon``, for ``dwell`` steps at least (RLM).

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
        if isinstance(dwell, bool) or not isinstance(dwell, int) or dwell < 1:
            raise ValueError(f"dwell must be an integer >= 1, got {dwell!r}")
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
        model: ``(state, action) -> next state`` (batched tensors), the shield's model.
        backup: ``state -> action``, the backup (rational) policy.
        safety_set: S, on ``safety_fn(state)``.
        envelope: the invariant set the backup must reach (``energy ≤ 1``).
        horizon: ``N``, the number of backup steps allowed to reach the envelope.
        safety_fn: maps a state to the safety state (identity by default).

    Examples:
        >>> import torch
        >>> from cogrun.safety import SafetySet, safety_envelope
        >>> S = SafetySet(torch.eye(1), [-1.0], [1.0])
        >>> env = safety_envelope(S)
        >>> inner = SafetySet(torch.eye(1), [-0.5], [0.5])
        >>> shield = ShieldTrigger(lambda s, a: s + a, lambda s: -0.5 * s, S,
        ...                        safety_envelope(inner), horizon=3)
        >>> shield.step(torch.tensor([[0.0], [0.0]]), action=torch.tensor([[0.3], [1.5]])).tolist()
        [False, True]
    """

    def __init__(
        self,
        model: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
        backup: Callable[[torch.Tensor], torch.Tensor],
        safety_set: SafetySet,
        envelope: SafetyEnvelope,
        horizon: int = 20,
        safety_fn: Callable[[torch.Tensor], torch.Tensor] | None = None,
    ) -> None:
        super().__init__()
        if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1:
            raise ValueError(f"horizon must be an integer >= 1, got {horizon!r}")
        self.model, self.backup = model, backup
        self.safety_set, self.envelope, self.horizon = safety_set, envelope, horizon
        self.safety_fn = safety_fn if safety_fn is not None else (lambda s: s)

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

    def step(self, state: torch.Tensor, *, action: torch.Tensor | None = None,
             **_: object) -> torch.Tensor:
        if action is None:
            raise ValueError("the shield needs the proposed learning action")
        self._state(state.shape[:-1], state.device)
        finite = torch.isfinite(action).reshape(*state.shape[:-1], -1).all(-1)
        safe_action = torch.where(finite.unsqueeze(-1), action, torch.zeros_like(action))
        self.active = ~(finite & self.recoverable(state, safe_action))
        return self.active
