"""One gymnasium face for CogRun's TorchRL envs (``SafeCartPoleGym``, ``ForestNavGym``)."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import torch
from gymnasium import Env, spaces
from tensordict import TensorDict, TensorDictBase

__all__ = ["TorchRLGymEnv"]


class TorchRLGymEnv(Env):
    """A gymnasium ``Env`` over a single-robot TorchRL env ``self.sim``, built from
    ``sim_class(**kwargs)`` (the subclass names it): ``observation`` is the gymnasium
    observation (an unbounded ``float32`` box), the action space is the sim's action spec,
    ``reward``, ``terminated`` and ``truncated`` map one to one, and :meth:`info` says what
    else a step carries (``state``, ``safety_state`` and ``reward_terms`` here; a subclass
    adds its own). The coordinator's fast loop is TorchRL-side: use the sim with a
    ``SafetyCoordinator`` for it.

    Examples:
        >>> from cogrun.envs.cartpole import SafeCartPoleGym
        >>> env = SafeCartPoleGym(seed=0)
        >>> obs, info = env.reset()
        >>> obs.shape, sorted(info), env.action_space.shape
        ((5,), ['failure', 'reward_terms', 'safety_state', 'state'], (1,))
    """

    sim_class: ClassVar[type | None] = None  # the TorchRL env class
    sim = None  # the TorchRL env

    def __init__(self, render_mode: str | None = None, **kwargs: Any) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if self.sim_class is None:
            raise TypeError(f"{type(self).__name__} must name its TorchRL env in sim_class")
        self.render_mode = render_mode
        self.sim = self.sim_class(**kwargs)
        n = self.sim.observation_spec["observation"].shape[-1]
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(n,), dtype=np.float32)
        space = self.sim.action_spec.space
        self.action_space = spaces.Box(space.low.numpy(), space.high.numpy(), dtype=np.float32)

    def info(self, td: TensorDictBase, done: bool) -> dict:
        """The ``info`` dict of a reset (``done=False``) or a step."""
        return {
            "state": td["state"].numpy(),
            "safety_state": td["safety_state"].numpy(),
            "reward_terms": {k: float(v) for k, v in td["reward_terms"].items()},
        }

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.sim.set_seed(seed)
        td = self.sim.reset()
        return td["observation"].numpy(), self.info(td, False)

    def step(self, action):
        action = torch.as_tensor(np.asarray(action, dtype=np.float32).reshape(-1))
        out = self.sim.step(TensorDict({"action": action}, []))["next"]
        terminated, truncated = bool(out["terminated"]), bool(out["truncated"])
        return (out["observation"].numpy(), float(out["reward"]), terminated, truncated,
                self.info(out, terminated or truncated))

    def render(self):
        return self.sim.render() if self.render_mode == "rgb_array" else None

    def close(self):
        self.sim.close(raise_if_closed=False)
