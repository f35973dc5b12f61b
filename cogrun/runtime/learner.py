"""The learning side of a life: the replay buffers it draws from and the DDPG updates.

:func:`make_replay` builds the :class:`~cogrun.replay.DualReplayBuffer` a
:class:`~cogrun.runtime.ReplayConfig` describes; :class:`DDPGLearner` holds stock TorchRL's
``DDPGLoss`` (TD(0) estimator), ``SoftUpdate`` target networks and the two Adam optimisers, and
makes one update per call. The acting loop (:mod:`cogrun.runtime.loop`) and the learner
process (:mod:`cogrun.runtime.worker`) both build theirs from these, and both free the buffers'
semaphores as they end (:func:`release_semaphores`).

Examples:
    >>> from cogrun.envs import SafeCartPole
    >>> from cogrun.modules import make_ddpg_actor_critic
    >>> from cogrun.runtime import RunConfig
    >>> cfg = RunConfig.from_dict({"replay": {"batch_size": 8, "capacity": 100}})
    >>> env = SafeCartPole(max_steps=20)
    >>> actor, critic = make_ddpg_actor_critic(env.observation_spec, env.action_spec,
    ...                                        hidden=[16])
    >>> learner = DDPGLearner(actor, critic, cfg.agent)
    >>> replay = make_replay(cfg)
    >>> td = env.rollout(12)
    >>> _ = td.set(("next", "rational"), td["next", "terminated"].clone())
    >>> _ = replay.extend(td)
    >>> sorted(learner.update(replay))
    ['loss_actor', 'loss_value']
"""

from __future__ import annotations

import multiprocessing as mp
import threading
from multiprocessing.sharedctypes import SynchronizedBase
from multiprocessing.synchronize import SemLock
from pathlib import Path
from typing import Any

import torch
from torchrl.objectives import DDPGLoss, SoftUpdate, ValueEstimators

from cogrun.replay import BufferStorage, CognitiveSampler, DualReplayBuffer, EnergySplit
from cogrun.runtime.config import AgentConfig, RunConfig
from cogrun.safety import SafetyEnvelope

__all__ = ["DDPGLearner", "make_replay", "release_semaphores"]


#: what a life stores of each transition: what DDPGLoss and the samplers read, the routing
#: flags and the policy's own proposal (the env's events, metrics and reward terms are in
#: steps.csv and the recording, not in the buffers)
STORED_KEYS = ("observation", "action", "action_learning", ("next", "observation"),
               ("next", "reward"), ("next", "done"), ("next", "terminated"),
               ("next", "truncated"), ("next", "rational"), ("next", "rational_fraction"))


def make_replay(config: RunConfig, scratch_dir: str | Path | None = None,
                device: torch.device | str | None = None,
                envelope: SafetyEnvelope | None = None) -> DualReplayBuffer:
    """The buffers of ``config.replay`` (memmap storage under ``scratch_dir``; memory storage
    on ``device``, where the samplers then run): dual, or one buffer holding every transition
    (``buffers="single"``); rational transitions drawn or only kept (``learn_rational``); a
    fixed split or Real-DRL's energy split on ``envelope`` (the env's safety envelope, read on
    ``safety_state``)."""
    r = config.replay
    k_l, k_r = r.split()
    split = None
    if r.split_rule == "energy":
        if envelope is None:
            raise ValueError("replay.split_rule='energy' needs the env's envelope (make_replay("
                             "..., envelope=))")
        split = EnergySplit(envelope, rho1=r.rho1, rho2=r.rho2, state_key="safety_state")
    sampler = None
    if r.sampler == "cognitive":
        def sampler():
            return CognitiveSampler(num_families=r.num_families,
                                    family_criterion=r.family_criterion, decay=r.decay)
    storage = BufferStorage(r.storage, scratch_dir=scratch_dir,
                            device=None if r.storage == "memmap" else device)
    routing = None if r.buffers == "single" else (
        ("next", "rational") if r.rational_rule == "any" else ("next", "rational_fraction"))
    return DualReplayBuffer(capacity=r.capacity, k_learning=k_l, k_rational=k_r,
                            sampler=sampler, storage=storage, routing_rule=r.rational_rule,
                            draw_rational=r.learn_rational, split=split, keys=STORED_KEYS
                            ).set_keys(routing=routing)


def release_semaphores(replay: DualReplayBuffer) -> int:
    """Frees the named semaphores of ``replay``'s two buffers, which stay usable in this
    process; returns how many it freed.

    TorchRL's storages and writers count (length, cursor, writes, revisions) in
    ``multiprocessing.Value``s, each locked by a named semaphore that the resource tracker
    follows (TorchRL makes ``spawn`` the start method). Left to the interpreter's exit, an exit
    that skips multiprocessing's finalizers reports them as leaked (10 for the two buffers). A
    life's buffers never leave its process (the learner process fills its own replica from a
    queue), so each counter moves, with its value, to one locked by a thread lock: the same
    numbers and the same locking between the acting and learner threads, no semaphore.

    Examples:
        >>> from cogrun.runtime import RunConfig
        >>> replay = make_replay(RunConfig.from_dict({"replay": {"capacity": 100}}))
        >>> release_semaphores(replay), release_semaphores(replay), len(replay)
        (10, 0, 0)
    """
    freed = 0
    for buffer in (replay.learning, replay.rational):
        for part in (buffer.storage, buffer.writer):
            for name, value in list(vars(part).items()):
                if isinstance(value, SynchronizedBase) and isinstance(value.get_lock(), SemLock):
                    setattr(part, name, mp.Value(type(value.get_obj()), value.value,
                                                 lock=threading.RLock()))
                    freed += 1
    return freed


class DDPGLearner:
    """DDPG updates of ``actor`` and ``critic`` (moved to ``device``) on dual-buffer batches.

    Args:
        actor: the deterministic actor (a ``TensorDictModule`` writing ``action``); this
            learner trains it in place.
        critic: the Q-value module (``state_action_value``).
        agent: learning rates, γ and τ.
        device: where the networks and each batch live.
    """

    def __init__(self, actor, critic, agent: AgentConfig,
                 device: torch.device | str = "cpu") -> None:
        self.device = torch.device(device)
        self.loss = DDPGLoss(actor_network=actor.to(self.device),
                             value_network=critic.to(self.device))
        self.loss.make_value_estimator(ValueEstimators.TD0, gamma=agent.gamma)
        self.target_updater = SoftUpdate(self.loss, tau=agent.tau)
        self.optim_actor = torch.optim.Adam(self.loss.actor_network_params.values(True, True),
                                            lr=agent.actor_lr)
        self.optim_critic = torch.optim.Adam(self.loss.value_network_params.values(True, True),
                                             lr=agent.critic_lr)

    def update(self, replay: DualReplayBuffer) -> dict[str, float]:
        """One update on ``replay.sample()`` (cognitive ranks against the newest)."""
        batch = replay.sample()
        if batch.device != self.device:
            batch = batch.to(self.device)
        out = self.loss(batch)
        self.optim_actor.zero_grad()
        self.optim_critic.zero_grad()
        # the actor loss reads the critic (detached): both backward before either step
        (out["loss_actor"] + out["loss_value"]).backward()
        self.optim_critic.step()
        self.optim_actor.step()
        self.target_updater.step()
        return {"loss_actor": float(out["loss_actor"].detach()),
                "loss_value": float(out["loss_value"].detach())}

    def actor_vector(self) -> torch.Tensor:
        """The learned actor's parameters and buffers as one flat CPU vector (the order of
        ``loss.actor_network_params``)."""
        return torch.cat([p.detach().reshape(-1).cpu()
                          for p in self.loss.actor_network_params.values(True, True)])

    def state_dict(self) -> dict[str, Any]:
        return {"loss": self.loss.state_dict(), "optim_actor": self.optim_actor.state_dict(),
                "optim_critic": self.optim_critic.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.loss.load_state_dict(state["loss"])
        self.optim_actor.load_state_dict(state["optim_actor"])
        self.optim_critic.load_state_dict(state["optim_critic"])
