"""One gymnasium face for CogRun's TorchRL envs (``SafeCartPoleGym``, ``ForestNavGym``)."""

from __future__ import annotations

import numpy as np
import torch
from gymnasium import Env
from tensordict import TensorDict, TensorDictBase

__all__ = ["TorchRLGymEnv"]


class TorchRLGymEnv(Env):
    """A gymnasium ``Env`` over a single-robot TorchRL env ``self.sim`` (built by the
    subclass): ``observation`` is the gymnasium observation, ``reward``, ``terminated`` and
    ``truncated`` map one to one, and :meth:`info` says what else a step carries."""

    sim = None  # the TorchRL env

    def __init__(self, render_mode: str | None = None) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode

    def info(self, td: TensorDictBase, done: bool) -> dict:
        """The ``info`` dict of a reset (``done=False``) or a step."""
        raise NotImplementedError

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
