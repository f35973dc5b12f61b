"""The DDPG actor and critic of the paper's Table (MLP [512, 256, 128], ReLU), for ``DDPGLoss``."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.data import Bounded, Composite
from torchrl.modules import MLP, TanhModule, ValueOperator

__all__ = ["PAPER_HIDDEN", "make_ddpg_actor_critic"]

PAPER_HIDDEN = (512, 256, 128)


class _Concat(nn.Module):
    """``MLP(concat(observation, action))``: the critic's body."""

    def __init__(self, mlp: nn.Module) -> None:
        super().__init__()
        self.mlp = mlp

    def forward(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.mlp(torch.cat([observation, action], -1))


def make_ddpg_actor_critic(
    observation_spec: Composite,
    action_spec: Bounded,
    *,
    hidden: Sequence[int] = PAPER_HIDDEN,
    activation: type[nn.Module] = nn.ReLU,
    observation_key: str = "observation",
    action_key: str = "action",
    device: torch.device | str | None = None,
) -> tuple[TensorDictSequential, ValueOperator]:
    """The deterministic actor ``observation → action`` (tanh-bounded to ``action_spec``) and the
    critic ``(observation, action) → state_action_value``, as ``DDPGLoss`` expects them.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded, Composite, Unbounded
        >>> from torchrl.objectives import DDPGLoss
        >>> obs = Composite(observation=Unbounded(shape=(4,)))
        >>> act = Bounded(low=-3.0, high=3.0, shape=(1,))
        >>> actor, critic = make_ddpg_actor_critic(obs, act, hidden=(32, 32))
        >>> out = actor(TensorDict({"observation": torch.randn(5, 4)}, [5]))
        >>> out["action"].shape, bool(out["action"].abs().max() <= 3.0)
        (torch.Size([5, 1]), True)
        >>> loss = DDPGLoss(actor_network=actor, value_network=critic)
    """
    obs_shape = observation_spec[observation_key].shape
    if len(obs_shape) != 1:
        raise ValueError(f"the observation must be a flat vector, got shape {list(obs_shape)}")
    if not isinstance(action_spec, Bounded):
        raise TypeError(f"the actor needs a bounded action spec, got {type(action_spec).__name__}")
    obs_dim, act_dim = obs_shape[-1], action_spec.shape[-1]
    hidden = tuple(int(h) for h in hidden)
    actor_body = MLP(in_features=obs_dim, out_features=act_dim, num_cells=hidden,
                     activation_class=activation, device=device)
    actor = TensorDictSequential(
        TensorDictModule(actor_body, in_keys=[observation_key], out_keys=["param"]),
        TanhModule(in_keys=["param"], out_keys=[action_key], spec=action_spec),
    )
    critic_body = MLP(in_features=obs_dim + act_dim, out_features=1, num_cells=hidden,
                      activation_class=activation, device=device)
    critic = ValueOperator(_Concat(critic_body), in_keys=[observation_key, action_key],
                           out_keys=["state_action_value"])
    return actor, critic
