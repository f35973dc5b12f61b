"""How a learning step is routed to B_L or B_R, and how a batch is split between them.

:class:`DualKeys` names the keys a transition is routed and stored by; :func:`routing_flags`
reads each transition's routing key, through :data:`ROUTING_RULES` when
it holds the share of a learning step's fast sub-steps the Rational-Agent acted in; a split
rule ``(batch_size, newest_transition) -> K_R`` (:data:`SplitRule`) replaces
:class:`~cogrun.replay.DualReplayBuffer`'s fixed ``K_R``: :class:`EnergySplit` is Real-DRL's.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from cogrun.safety import SafetyEnvelope

__all__ = ["ROUTING_RULES", "DualKeys", "EnergySplit", "SplitRule", "routing_flags"]

SplitRule = Callable[[int, TensorDictBase | None], int]


@dataclass
class DualKeys:
    """The keys a :class:`DualReplayBuffer` reads in each transition, by name
    (:meth:`DualReplayBuffer.set_keys` renames them): ``routing``, what routes a transition,
    boolean (``True`` → B_R) or the share of a learning step's fast sub-steps the
    Rational-Agent acted in (``("next", "rational_fraction")``, read by ``routing_rule``;
    ``None``: one buffer, every transition in B_L, the single-buffer baselines); and
    ``applied_action``, where the applied action is (``SafetyCoordinator`` writes ``("next",
    "action_applied")``): when the data has it, the stored ``action`` is the applied action and
    the policy's proposal is kept as ``action_learning`` (docs/DESIGN.md, "What is stored");
    ``None`` stores ``action`` as it comes."""

    routing: NestedKey | None = ("next", "rational")
    applied_action: NestedKey | None = ("next", "action_applied")


class EnergySplit:
    """Real-DRL's energy-proportional teacher share of a batch of ``L`` items.

    ``n_R = clip(⌊L · (ρ₁ · sᵀPs + ρ₂)⌋, 1, L − 1)``, with ``s`` read from the newest transition
    written (``state_key``, the robot's current operating point) and ``P`` a positive
    semi-definite matrix (the learning-space or safety envelope), or a
    :class:`~cogrun.safety.SafetyEnvelope` whose ``energy`` is used (its centre and one-sided
    rows included). Use it as ``DualReplayBuffer(split=EnergySplit(P))``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> rule = EnergySplit(torch.eye(2), rho1=10.0, rho2=0.1)
        >>> rule(256, TensorDict({"state": torch.tensor([0.1, 0.0])}, []))
        51
    """

    def __init__(
        self,
        P: torch.Tensor | SafetyEnvelope,
        rho1: float = 10.0,
        rho2: float = 0.1,
        state_key: NestedKey = "state",
    ) -> None:
        self.envelope = P if isinstance(P, SafetyEnvelope) else None
        if self.envelope is not None:
            P = self.envelope.P
        P = torch.as_tensor(P, dtype=torch.float64)
        if P.ndim != 2 or P.shape[0] != P.shape[1]:
            raise ValueError(f"P must be a square matrix, got shape {list(P.shape)}")
        if not bool(torch.isfinite(P).all()):
            raise ValueError("P has non-finite entries")
        self.P = P
        self.rho1 = float(rho1)
        self.rho2 = float(rho2)
        self.state_key = state_key

    def energy(self, state: torch.Tensor) -> float:
        """``sᵀPs`` of one state."""
        s = torch.as_tensor(state, dtype=torch.float64).reshape(-1)
        if s.numel() != self.P.shape[0]:
            raise ValueError(
                f"state {self.state_key!r} has {s.numel()} entries, P is {self.P.shape[0]}x"
                f"{self.P.shape[0]}"
            )
        if self.envelope is not None:
            return float(self.envelope.energy(s))
        return float(s @ self.P @ s)

    def __call__(self, batch_size: int, latest: TensorDictBase | None) -> int:
        if batch_size < 2:
            return 0 if batch_size < 1 else int(latest is not None)
        if latest is None:
            return 1
        state = latest.get(self.state_key, None)
        if state is None:
            raise KeyError(f"EnergySplit needs {self.state_key!r} in the newest transition")
        share = math.floor(batch_size * (self.rho1 * self.energy(state) + self.rho2))
        return max(1, min(batch_size - 1, share))


#: which learning steps go to B_R, by the share of their fast sub-steps that were rational
ROUTING_RULES: dict[str, Callable[[torch.Tensor], torch.Tensor]] = {
    "any": lambda share: share > 0,
    "majority": lambda share: share > 0.5,
    "all": lambda share: share >= 1.0 - 1e-6,
}


def routing_flags(data: TensorDictBase, routing_key: NestedKey | None, rule: str) -> torch.Tensor:
    """The ``[n]`` bool flags (``True`` → B_R) of the transitions of ``data`` (batch ``[n]``):
    ``routing_key`` itself when it is bool, ``ROUTING_RULES[rule]`` of it when it is a share
    of sub-steps, all ``False`` (one buffer) when it is ``None``; a clear error for a key that
    is missing, of another dtype, out of ``[0, 1]`` or not one per transition.

    Examples:
        >>> from tensordict import TensorDict
        >>> data = TensorDict({"share": torch.tensor([0.0, 0.5, 1.0])}, [3])
        >>> routing_flags(data, "share", "majority").tolist()
        [False, False, True]
    """
    n = data.shape[0]
    if routing_key is None:  # one buffer
        flag = torch.zeros(n, dtype=torch.bool, device=data.device)
    else:
        flag = data.get(routing_key, None)
    if flag is None:
        raise KeyError(
            f"routing key {routing_key!r} is missing: DualReplayBuffer routes each "
            f"transition by it (SafetyCoordinator writes it); pass routing_key= to change it"
        )
    if flag.dtype == torch.bool:
        if rule != "any":
            raise TypeError(f"routing_rule={rule!r} reads a share of sub-steps, but routing key "
                            f"{routing_key!r} is bool (use ('next', 'rational_fraction'))")
    elif flag.is_floating_point():
        if not bool(((flag >= 0) & (flag <= 1)).all()):
            raise ValueError(f"routing key {routing_key!r} must be a share in [0, 1], "
                             f"got {flag.reshape(-1).tolist()[:8]}")
        flag = ROUTING_RULES[rule](flag)
    else:
        raise TypeError(f"routing key {routing_key!r} must be bool or a float share, "
                        f"got {flag.dtype}")
    if flag.numel() != n:
        raise ValueError(
            f"routing key {routing_key!r} must hold one flag per transition, got shape "
            f"{list(flag.shape)} for {n} transitions"
        )
    return flag.reshape(n)
