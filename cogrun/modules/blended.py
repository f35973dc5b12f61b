"""``BlendedActor``: safety-aware RL–IBL blending (eqs. 11–13)."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.data import TensorDictReplayBuffer

from cogrun.checks import check_integer
from cogrun.replay.dual import DualReplayBuffer
from cogrun.safety import SafetyEnvelope

__all__ = ["BlendedActor", "blend", "experience_action"]


def experience_action(ranks: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """``a_experience = Σ_i softmax(S_R)_i · a_i`` over retrieved instances (eq. 11).

    Examples:
        >>> import torch
        >>> experience_action(torch.tensor([0.0, 0.0]), torch.tensor([[1.0], [3.0]])).tolist()
        [2.0]
    """
    weights = torch.softmax(ranks.to(torch.float64), dim=0).to(actions.dtype)
    return (weights.unsqueeze(-1) * actions.reshape(actions.shape[0], -1)).sum(0).reshape(
        actions.shape[1:])


def blend(actor_action: torch.Tensor, experience: torch.Tensor, eta: torch.Tensor) -> torch.Tensor:
    """``a_learning = (1 − η) a_actor + η a_experience`` (eq. 12), ``η`` broadcast on the
    action's last dimension.

    Examples:
        >>> import torch
        >>> blend(torch.tensor([1.0]), torch.tensor([3.0]), torch.tensor(0.25)).tolist()
        [1.5]
    """
    eta = eta.to(actor_action.dtype).unsqueeze(-1) if eta.ndim == actor_action.ndim - 1 \
        else eta.to(actor_action.dtype)
    return (1 - eta) * actor_action + eta * experience


class BlendedActor(TensorDictModuleBase):
    """The collection policy of CogRun: the actor's action blended with an instance-based
    experience action from the rational memory, weighted by a safety-aware ``η(s)``.

    ``a_experience`` is the softmax-of-rank average of the actions of the top-``k`` rational
    instances (a ``CognitiveSampler`` draw from ``B_R`` ranked against the newest transition);
    ``η = min(sᵀPs, 1)`` on ``safety_key`` from the envelope; the result is clipped to the
    action spec. With ``B_R`` empty, ``η = 0`` and the action is the actor's. Writes ``action``,
    ``action_actor`` (the network's output), ``action_experience`` and ``eta``.

    Train the pure actor: ``DDPGLoss(actor_network=blended.actor, ...)``; blending inside the
    loss would scale the actor's gradient by ``1 − η`` (docs/design.md). Exploration modules go
    after it (``TensorDictSequential(blended, AdditiveGaussianModule(spec))``).

    Args:
        actor: the deterministic actor (reads its in_keys, writes ``action_key``).
        memory: a :class:`~cogrun.replay.DualReplayBuffer` (its rational buffer is used, ranked
            against its ``query``: the newest transition written, or the one given to
            ``set_query``, e.g. by an evaluation that stores nothing) or a
            TensorDictReplayBuffer of rational experience.
        envelope: the :class:`~cogrun.safety.SafetyEnvelope` giving ``P``.
        k: ``K_R``, the number of rational instances blended.
        action_spec: a bounded spec to clip to (default: none).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> from cogrun.replay import CognitiveSampler, DualReplayBuffer
        >>> from cogrun.safety import SafetySet, safety_envelope
        >>> actor = TensorDictModule(lambda o: torch.zeros(*o.shape[:-1], 1),
        ...                          in_keys=["observation"], out_keys=["action"])
        >>> rb = DualReplayBuffer(100, 4, 4, sampler=lambda: CognitiveSampler(10, 1.0, 0.5))
        >>> env = safety_envelope(SafetySet(torch.eye(1), [-1.0], [1.0]))
        >>> policy = BlendedActor(actor, memory=rb, envelope=env, k=8)
        >>> td = policy(TensorDict({"observation": torch.zeros(3), "safety_state": torch.ones(1)}))
        >>> float(td["eta"]), float(td["action"])   # B_R is empty: the actor's action
        (0.0, 0.0)
    """

    def __init__(
        self,
        actor: TensorDictModuleBase,
        memory: DualReplayBuffer | TensorDictReplayBuffer,
        envelope: SafetyEnvelope,
        *,
        k: int = 64,
        safety_key: NestedKey = "safety_state",
        action_key: NestedKey = "action",
        action_spec=None,
    ) -> None:
        super().__init__()
        check_integer(k, "k", 1)
        if not isinstance(memory, (DualReplayBuffer, TensorDictReplayBuffer)):
            raise TypeError(f"memory must be a DualReplayBuffer or a TensorDictReplayBuffer, "
                            f"got {type(memory).__name__}")
        self.actor = actor
        self.memory, self.envelope, self.k = memory, envelope, k
        self.safety_key, self.action_key = safety_key, action_key
        self.in_keys = [*actor.in_keys, safety_key]
        self.out_keys = [action_key, "action_actor", "action_experience", "eta"]
        low = high = None
        if action_spec is not None:
            low, high = action_spec.space.low, action_spec.space.high
        self._low, self._high = low, high

    def _rational_memory(self) -> TensorDictReplayBuffer:
        if isinstance(self.memory, DualReplayBuffer):
            return self.memory.rational
        return self.memory

    def experience(self) -> tuple[torch.Tensor, torch.Tensor] | None:
        """``(a_experience, ranks)`` from the top-``k`` rational instances, or ``None``."""
        rb = self._rational_memory()
        if len(rb) == 0:
            return None
        if isinstance(self.memory, DualReplayBuffer):
            set_query = getattr(rb.sampler, "set_query", None)
            if set_query is not None:  # the robot's newest experience (or set_query's)
                set_query(self.memory.query)
        batch = rb.sample(self.k)
        ranks = batch.get("rank", None)
        if ranks is None:
            raise ValueError("the rational memory must rank its instances (CognitiveSampler)")
        return experience_action(ranks, batch.get("action")), ranks

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict = self.actor(tensordict)
        a_actor = tensordict.get(self.action_key)
        y = tensordict.get(self.safety_key, None)
        if y is None:
            raise KeyError(f"BlendedActor needs the safety state {self.safety_key!r}")
        exp = self.experience()
        if exp is None:
            a_exp = a_actor.detach().clone()
            eta = torch.zeros(a_actor.shape[:-1], dtype=a_actor.dtype, device=a_actor.device)
        else:
            a_exp = exp[0].to(a_actor.device, a_actor.dtype).expand_as(a_actor)
            eta = self.envelope.eta(y).to(a_actor.dtype).clamp(0.0, 1.0)
        action = blend(a_actor, a_exp, eta)
        if self._low is not None:
            action = torch.maximum(torch.minimum(action, self._high.to(action)),
                                   self._low.to(action))
        tensordict.set("action_actor", a_actor)
        tensordict.set("action_experience", a_exp)
        tensordict.set("eta", eta.unsqueeze(-1))
        tensordict.set(self.action_key, action)
        return tensordict
