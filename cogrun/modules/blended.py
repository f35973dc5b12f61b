"""``BlendedActor``: safety-aware RL–IBL blending (eqs. 11–13)."""

from __future__ import annotations

from contextlib import nullcontext
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.data import TensorDictReplayBuffer

from cogrun.checks import check_integer, renamed_keys
from cogrun.replay.dual import DualReplayBuffer
from cogrun.safety import SafetyEnvelope

__all__ = ["BlendedActor", "BlendedActorKeys", "blend", "experience_action"]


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


@dataclass
class BlendedActorKeys:
    """The keys a :class:`BlendedActor` reads and writes, by name (:meth:`BlendedActor.set_keys`
    renames them): ``safety_state`` (η's input), ``action`` (the actor's output, replaced by the
    blend), ``action_actor`` (the actor's output, kept), ``action_experience`` and ``eta``."""

    safety_state: NestedKey = "safety_state"
    action: NestedKey = "action"
    action_actor: NestedKey = "action_actor"
    action_experience: NestedKey = "action_experience"
    eta: NestedKey = "eta"


class BlendedActor(TensorDictModuleBase):
    """The collection policy of CogRun: the actor's action blended with an instance-based
    experience action from the rational memory, weighted by a safety-aware ``η(s)``.

    ``a_experience`` is the softmax-of-rank average of the actions of the top-``k`` rational
    instances (eq. 11: a ``CognitiveSampler`` draw from ``B_R`` by the rank of eq. 5 against
    a query instance ``I_t``, eq. 4); ``η = min(sᵀPs, 1)`` on the ``safety_state`` key from the
    envelope (eq. 13); ``a_learning = (1 − η) a_actor + η a_experience`` (eq. 12), clipped to
    the action spec. With ``B_R`` empty, ``η = 0`` and the action is the actor's. Writes
    ``action``, ``action_actor`` (the network's output), ``action_experience`` and ``eta``.

    Keys. :class:`BlendedActorKeys` names the keys read (``safety_state``; ``action``, the
    actor's output, which the blend replaces) and written (``action_actor``,
    ``action_experience``, ``eta``); :meth:`set_keys` renames any of them, as TorchRL's losses
    rename theirs, and ``in_keys``/``out_keys`` follow.

    Queries. One robot (input batch size ``[]`` or ``[1]``) is ranked against the memory's
    query: a :class:`~cogrun.replay.DualReplayBuffer`'s ``query`` (the newest transition
    written, or the one given to its ``set_query``, e.g. by an evaluation that stores nothing),
    or, for a plain buffer, its sampler's own. A batched env (several robots, batch size
    ``[B]``) needs one query per env, each env's own newest transition: give them with
    :meth:`set_query` (a tensordict of batch size ``[B]``, e.g. the output of the batched
    ``env.step``), and each env gets the experience action of its own query (row ``i`` is, to
    the bit, what one robot with env ``i``'s query gets). They stay until replaced;
    ``set_query(None)`` goes back to the memory's query. Without them, a batch of more than
    one env is an error once ``B_R`` holds instances, never one robot's experience broadcast
    to all (to rank a batch of states against one instance, give ``instance.expand(B)``).
    Each query is set on the rational sampler for its draw, and the sampler then gets the
    memory's query back, all under the memory's lock (:attr:`DualReplayBuffer.lock
    <cogrun.replay.DualReplayBuffer.lock>`), so a learner thread's draw from the same memory
    never ranks against an env's query, nor moves it between the query and its draw.

    Train the pure actor: ``DDPGLoss(actor_network=blended.actor, ...)``; blending inside the
    loss would scale the actor's gradient by ``1 − η`` (docs/DESIGN.md). Exploration modules go
    after it (``TensorDictSequential(blended, AdditiveGaussianModule(spec))``).

    Args:
        actor: the deterministic actor (reads its in_keys, writes the ``action`` key).
        memory: a :class:`~cogrun.replay.DualReplayBuffer` (its rational buffer is used, ranked
            against its ``query``) or a TensorDictReplayBuffer of rational experience.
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

        Two robots, each ranked against its own newest transition:

        >>> n = 20
        >>> obs = torch.linspace(-1.0, 1.0, n).reshape(n, 1).expand(n, 3)
        >>> _ = rb.extend(TensorDict({
        ...     "observation": obs, "action": torch.linspace(0.0, 1.0, n).reshape(n, 1),
        ...     "next": {"observation": obs, "reward": torch.zeros(n, 1),
        ...              "rational": torch.ones(n, 1, dtype=torch.bool)}}, [n]))
        >>> newest = rb.rational.storage.get(torch.tensor([0, n - 1]))  # robot 0's, robot 1's
        >>> policy.set_query(newest)
        >>> far = TensorDict({"observation": torch.zeros(2, 3),
        ...                   "safety_state": torch.full((2, 1), 2.0)}, [2])   # η = 1
        >>> a = policy(far)["action_experience"]
        >>> a.shape, bool(a[0] < a[1])   # robot 0's query is near the instances of action 0
        (torch.Size([2, 1]), True)
        >>> policy.set_query(newest[1])   # robot 1 alone gets row 1
        >>> bool(torch.equal(policy(far[1])["action_experience"], a[1]))
        True
    """

    def __init__(
        self,
        actor: TensorDictModuleBase,
        memory: DualReplayBuffer | TensorDictReplayBuffer,
        envelope: SafetyEnvelope,
        *,
        k: int = 64,
        action_spec=None,
    ) -> None:
        super().__init__()
        check_integer(k, "k", 1)
        if not isinstance(memory, (DualReplayBuffer, TensorDictReplayBuffer)):
            raise TypeError(f"memory must be a DualReplayBuffer or a TensorDictReplayBuffer, "
                            f"got {type(memory).__name__}")
        self.actor = actor
        self.memory, self.envelope, self.k = memory, envelope, k
        self._keys = BlendedActorKeys()
        self._set_in_out_keys()
        low = high = None
        if action_spec is not None:
            low, high = action_spec.space.low, action_spec.space.high
        self._low, self._high = low, high
        self._queries: TensorDictBase | None = None  # one per env (set_query), or the memory's

    @property
    def tensor_keys(self) -> BlendedActorKeys:
        """The keys read and written, by name (:meth:`set_keys` renames them)."""
        return self._keys

    def set_keys(self, **keys: NestedKey) -> BlendedActor:
        """Renames keys by name (:class:`BlendedActorKeys`): ``set_keys(eta=("blend",
        "eta"))``. ``action`` must be the key the actor writes. Returns the module.

        Examples:
            >>> import torch
            >>> from tensordict.nn import TensorDictModule
            >>> from cogrun.replay import DualReplayBuffer
            >>> from cogrun.safety import SafetySet, safety_envelope
            >>> actor = TensorDictModule(torch.nn.Linear(3, 1), ["observation"], ["action"])
            >>> envelope = safety_envelope(SafetySet(torch.eye(1), [-1.0], [1.0]))
            >>> policy = BlendedActor(actor, DualReplayBuffer(10, 4, 4), envelope, k=4)
            >>> policy.set_keys(eta=("blend", "eta"), safety_state="y").in_keys
            ['observation', 'y']
            >>> policy.out_keys
            ['action', 'action_actor', 'action_experience', ('blend', 'eta')]
        """
        self._keys = renamed_keys(self._keys, "BlendedActor", **keys)
        self._set_in_out_keys()
        return self

    def _set_in_out_keys(self) -> None:
        k = self._keys
        self.in_keys = [*self.actor.in_keys, k.safety_state]
        self.out_keys = [k.action, k.action_actor, k.action_experience, k.eta]

    def _rational_memory(self) -> TensorDictReplayBuffer:
        if isinstance(self.memory, DualReplayBuffer):
            return self.memory.rational
        return self.memory

    def _memory_query(self) -> TensorDictBase | None:
        return self.memory.query if isinstance(self.memory, DualReplayBuffer) else None

    def set_query(self, instances: TensorDictBase | None) -> None:
        """Ranks each env against its own query instance: ``instances`` holds one transition
        per env (batch size that of the env, ``[B]``; ``[]`` or ``[1]`` for one robot), with
        the rational sampler's instance keys. ``None`` goes back to the memory's query."""
        if instances is None:
            self._queries = None
            return
        if not isinstance(instances, TensorDictBase):
            raise TypeError(f"set_query expects a TensorDict of one transition per env, got "
                            f"{type(instances).__name__}")
        if instances.batch_size.numel() < 1:
            raise ValueError(f"set_query got no transition (batch size "
                             f"{list(instances.batch_size)})")
        if isinstance(self.memory, DualReplayBuffer):  # ranked as stored: the applied action
            instances = self.memory.as_stored(instances)
        keys = getattr(self._rational_memory().sampler, "instance_keys", None)
        if keys is not None:  # a life's transition holds some 60 leaves, an instance four
            instances = instances.select(*keys, strict=False)
        self._queries = instances.clone()

    @property
    def query(self) -> TensorDictBase | None:
        """What the experience action is ranked against: the per-env queries of
        :meth:`set_query`, else the memory's query (``None`` for a plain buffer: its
        sampler's own)."""
        return self._queries if self._queries is not None else self._memory_query()

    def experience(self, query: TensorDictBase | None = None
                   ) -> tuple[torch.Tensor, torch.Tensor] | None:
        """``(a_experience, ranks)`` from the top-``k`` rational instances ranked against one
        ``query`` instance (default: the memory's query), or ``None`` with ``B_R`` empty."""
        with self._memory_lock():
            return self._experience(query)

    def _memory_lock(self):
        """The memory's lock (a :class:`DualReplayBuffer`'s), held from a query to its draw."""
        return self.memory.lock if isinstance(self.memory, DualReplayBuffer) else nullcontext()

    def _experience(self, query: TensorDictBase | None):
        rb = self._rational_memory()
        if len(rb) == 0:
            return None
        if query is not None:
            if query.batch_size.numel() != 1:
                raise ValueError(f"experience takes one query instance, got batch size "
                                 f"{list(query.batch_size)} (set_query takes one per env)")
            return self._experience_rows(rb, query.reshape(1))[0]
        if isinstance(self.memory, DualReplayBuffer):
            set_query = getattr(rb.sampler, "set_query", None)
            if set_query is not None:  # the robot's newest experience (or set_query's)
                set_query(self.memory.query)
        return self._draw(rb)

    def _draw(self, rb: TensorDictReplayBuffer) -> tuple[torch.Tensor, torch.Tensor]:
        batch = rb.sample(self.k)
        ranks = batch.get("rank", None)
        if ranks is None:
            raise ValueError("the rational memory must rank its instances (CognitiveSampler)")
        return experience_action(ranks, batch.get("action")), ranks

    def _experience_rows(self, rb: TensorDictReplayBuffer, queries: TensorDictBase
                         ) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """One draw per query of the flat ``queries``; the sampler's query is restored."""
        set_query = getattr(rb.sampler, "set_query", None)
        if set_query is None:
            raise TypeError(f"per-env queries need a rational sampler with set_query "
                            f"(CognitiveSampler), got {type(rb.sampler).__name__}")
        n = queries.shape[0]
        rows = []
        with self._memory_lock():
            try:
                for i in range(n):
                    try:
                        set_query(queries[i])
                    except (KeyError, ValueError) as err:
                        raise type(err)(f"the query of env {i} (of {n}): {err}") from err
                    rows.append(self._draw(rb))
            finally:
                set_query(self._memory_query())
        return rows

    def _batched_experience(self, a_actor: torch.Tensor, batch_size: torch.Size
                            ) -> torch.Tensor | None:
        """``a_experience`` for every env of the batch (shaped like ``a_actor``), or ``None``
        with ``B_R`` empty."""
        n, queries = batch_size.numel(), self._queries
        if queries is not None and queries.batch_size != batch_size and not (
                n == 1 and queries.batch_size.numel() == 1):
            raise ValueError(
                f"BlendedActor has queries for batch size {list(queries.batch_size)}, the input "
                f"has batch size {list(batch_size)}: set_query takes one transition per env")
        rb = self._rational_memory()
        if len(rb) == 0:
            return None
        if queries is None and n > 1:
            raise ValueError(
                f"BlendedActor got a batch of {n} envs (batch size {list(batch_size)}) and one "
                f"query, the memory's: give each env's own newest transition with "
                f"set_query(transitions of batch size {list(batch_size)})")
        if queries is None:
            return self.experience()[0].to(a_actor.device, a_actor.dtype).expand_as(a_actor)
        rows = self._experience_rows(rb, queries.reshape(-1))
        a_exp = torch.stack([a for a, _ in rows]).to(a_actor.device, a_actor.dtype)
        return a_exp.reshape(a_actor.shape)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        k = self._keys
        tensordict = self.actor(tensordict)
        a_actor = tensordict.get(k.action, None)
        if a_actor is None:
            raise KeyError(f"BlendedActor's actor wrote no {k.action!r} (its out_keys: "
                           f"{self.actor.out_keys}; set_keys(action=...) names the key)")
        y = tensordict.get(k.safety_state, None)
        if y is None:
            raise KeyError(f"BlendedActor needs the safety state {k.safety_state!r}")
        a_exp = self._batched_experience(a_actor, tensordict.batch_size)
        if a_exp is None:
            a_exp = a_actor.detach().clone()
            eta = torch.zeros(a_actor.shape[:-1], dtype=a_actor.dtype, device=a_actor.device)
        else:
            eta = self.envelope.eta(y).to(a_actor.dtype).clamp(0.0, 1.0)
        action = blend(a_actor, a_exp, eta)
        if self._low is not None:
            action = torch.maximum(torch.minimum(action, self._high.to(action)),
                                   self._low.to(action))
        tensordict.set(k.action_actor, a_actor)
        tensordict.set(k.action_experience, a_exp)
        tensordict.set(k.eta, eta.unsqueeze(-1))
        tensordict.set(k.action, action)
        return tensordict
