"""A cart on a rail (double integrator) that sub-steps, the shape of CogRun's MuJoCo envs:
`substeps` fast steps of `dt` per env step, `set_supervisor(fn)` called at each of them, with
tensors or (``numpy=True``, as CogRun's envs do) float64 numpy vectors."""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase


class SubstepCart(EnvBase):
    """State [x, v]; x'' = u with |u| <= u_max; reward −x²; fails (done) when |x| > fail_x."""

    def __init__(self, substeps: int = 10, dt: float = 0.005, u_max: float = 5.0,
                 fail_x: float = 2.0, init_scale: float = 0.5, seed: int = 0,
                 numpy: bool = False) -> None:
        super().__init__(batch_size=torch.Size([]))
        self.substeps, self.dt, self.u_max, self.fail_x = substeps, dt, u_max, fail_x
        self.init_scale, self.numpy = init_scale, numpy
        self.emergency_action = torch.zeros(1)
        self.supervisor = None
        self.applied_log: list[torch.Tensor] = []  # every fast action of the last env step
        self.trajectory: list[torch.Tensor] = []  # every fast state
        vec = Unbounded(shape=(2,), dtype=torch.float64)
        self.observation_spec = Composite(observation=vec.clone(), state=vec.clone(),
                                          safety_state=vec.clone())
        self.action_spec = Bounded(-u_max, u_max, shape=(1,), dtype=torch.float64)
        self.reward_spec = Unbounded(shape=(1,), dtype=torch.float64)
        self.done_spec = Composite(done=Categorical(2, shape=(1,), dtype=torch.bool),
                                   terminated=Categorical(2, shape=(1,), dtype=torch.bool))
        self._s = torch.zeros(2, dtype=torch.float64)
        self.set_seed(seed)

    def set_supervisor(self, fn) -> None:
        self.supervisor = fn

    def _obs(self) -> TensorDict:
        s = self._s.clone()
        return TensorDict({"observation": s, "state": s.clone(), "safety_state": s.clone()}, [])

    def _reset(self, tensordict: TensorDictBase | None) -> TensorDictBase:
        self._s = (torch.rand(2, generator=self.rng, dtype=torch.float64) * 2 - 1) \
            * self.init_scale
        out = self._obs()
        out.set("done", torch.zeros(1, dtype=torch.bool))
        out.set("terminated", torch.zeros(1, dtype=torch.bool))
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        a_learn = tensordict.get("action")
        self.applied_log = []
        for _ in range(self.substeps):
            a = a_learn
            if self.supervisor is not None and self.numpy:
                s = self._s.numpy()
                a = torch.as_tensor(np.asarray(self.supervisor(s, s, a_learn.numpy())))
            elif self.supervisor is not None:
                a = self.supervisor(self._s, self._s, a_learn)
            a = a.clamp(-self.u_max, self.u_max)
            self.applied_log.append(a.clone())
            x, v = self._s
            v = v + float(a[0]) * self.dt
            x = x + v * self.dt
            self._s = torch.stack([x, v])
            self.trajectory.append(self._s.clone())
        out = self._obs()
        failed = bool(self._s[0].abs() > self.fail_x)
        out.set("reward", -self._s[:1].square())
        out.set("done", torch.tensor([failed]))
        out.set("terminated", torch.tensor([failed]))
        return out

    def _set_seed(self, seed: int | None) -> None:
        self.rng = torch.Generator().manual_seed(0 if seed is None else seed)
