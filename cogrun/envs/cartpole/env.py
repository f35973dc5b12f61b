"""``SafeCartPole``: Real-DRL's cart-pole in MuJoCo, with its unknown unknowns.

The model keeps Real-DRL's parameters (docs/DESIGN.md): cart 0.94 kg, pole 0.23 kg and 0.64 m (a
uniform rod on a hinge), viscous cart friction 18 N·s/m (shifted per episode when asked), force
clipped to ±50 N, learning rate 30 Hz (the rate of Real-DRL's linear model ``A, B``). Each
learning-rate step runs ``substeps`` fast steps (300 Hz by default) of two physics steps each, and
calls the coordinator's supervisor at every fast step (``set_supervisor``).

Keys: ``state`` and ``safety_state`` are ``[x, ẋ, θ, θ̇]`` (θ = 0 upright, positive towards
+x); ``observation`` is ``[x, ẋ, sin θ, cos θ, θ̇]``. Leaving the safety set ``SAFETY_SET`` is a
failure (the episode terminates). ``env.envelope`` is the teacher's invariant envelope and gain
(LMIs on this model's own linearisation, robust over the friction range); the Coordinator should
hand over inside it: ``trigger=EnergyTrigger(env.envelope)``, or ``"set"`` on
``env.safety_set``, the switching set (``env.switching_set()``, a box inside the envelope's
level set). The env keeps the contract of :mod:`cogrun.envs.contract`. Real-DRL's learning
space ``LEARNING_SPACE`` reaches well outside the envelope, so handing over only when leaving
it does not certify recovery.

Rewards (Phy-DRL's safety-embedded form, under ``("reward_terms", name)``, summed in
``reward``): ``lyapunov = sᵀĀᵀPĀs − s′ᵀPs′`` with ``Ā = A + BF`` and an action penalty
``action = −w·a²``.
"""

from __future__ import annotations

import itertools
import math
from typing import ClassVar

import mujoco
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from cogrun.checks import check_integer
from cogrun.envs.cartpole.model import (
    _MJCF,
    ENVELOPE_BOX,
    NAMES,
    SAFETY_SET,
    UNSAFE_INITIAL_CONDITIONS,
    CartPoleModel,
    Unknowns,
    linearise,
)
from cogrun.envs.gym_adapter import TorchRLGymEnv
from cogrun.envs.random_state import RandomStateMixin
from cogrun.envs.scalars import flag, scalar
from cogrun.modules import LQRPolicy, PHYTeacher
from cogrun.safety import SafetyEnvelope, SafetySet, safety_envelope

__all__ = ["SafeCartPole", "SafeCartPoleGym"]


class SafeCartPole(RandomStateMixin, EnvBase):
    """Real-DRL's cart-pole in MuJoCo, sub-stepping for the coordinator's fast loop.

    Its random state (the generator of the resets and the unknown unknowns, and the episode
    counter) is :meth:`random_state` / :meth:`set_random_state`, for a checkpoint.

    Args:
        frequency: learning-rate steps per second (30, the rate of ``A_MATRIX``).
        substeps: fast steps per learning step (the coordinator's rate is
            ``frequency · substeps``); each runs ``physics_per_substep`` physics steps.
        model: the physics (:class:`~cogrun.envs.cartpole.model.CartPoleModel`: masses, pole
            length, frictions, force limit; Real-DRL's by default).
        unknowns: the unknown unknowns (:class:`~cogrun.envs.cartpole.model.Unknowns`: a cart
            friction drawn per episode, actuator noise, a disturbance on the learning action;
            none by default).
        reset_mode: ``"random"`` (inside the envelope, energy < ``reset_energy``) or
            ``"unsafe"`` (cycles through ``UNSAFE_INITIAL_CONDITIONS``).
        action_weight: ``w`` of the action penalty ``−w·a²``.
        max_steps: episode length in learning steps (truncation).
        seed: seeds the resets and the unknown unknowns.

    Examples:
        >>> env = SafeCartPole(seed=0)
        >>> td = env.rollout(3)
        >>> td["next", "state"].shape, td["next", "observation"].shape
        (torch.Size([3, 4]), torch.Size([3, 5]))
    """

    def __init__(
        self,
        *,
        frequency: float = 30.0,
        substeps: int = 10,
        physics_per_substep: int = 2,
        model: CartPoleModel | None = None,
        unknowns: Unknowns | None = None,
        reset_mode: str = "random",
        reset_energy: float = 0.5,
        action_weight: float = 1e-4,
        max_steps: int = 300,
        seed: int | None = None,
    ) -> None:
        super().__init__(batch_size=torch.Size([]))
        if not frequency > 0:
            raise ValueError(f"frequency must be > 0, got {frequency}")
        if not action_weight >= 0:
            raise ValueError(f"action_weight must be >= 0, got {action_weight}")
        check_integer(substeps, "substeps", 1)
        if reset_mode not in ("random", "unsafe"):
            raise ValueError(f"reset_mode must be 'random' or 'unsafe', got {reset_mode!r}")
        m = CartPoleModel() if model is None else model
        u = Unknowns() if unknowns is None else unknowns
        self.physics, self.unknowns = m, u
        friction_cart, friction_shift = m.friction_cart, u.friction_shift
        self.frequency, self.substeps = float(frequency), substeps
        self.physics_per_substep = int(physics_per_substep)
        dt = 1.0 / (frequency * substeps * self.physics_per_substep)
        self.xml = _MJCF.format(
            dt=dt, friction_cart=friction_cart, friction_pole=m.friction_pole,
            mass_cart=m.mass_cart, mass_pole=m.mass_pole, length=m.length_pole,
            force_limit=m.force_limit)
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        self.friction_cart, self.friction_shift = float(friction_cart), friction_shift
        self.force_limit = float(m.force_limit)
        self.actuator_noise, self.disturbance = float(u.actuator_noise), float(u.disturbance)
        self.disturbance_ab = u.disturbance_ab
        self.reset_mode, self.reset_energy = reset_mode, float(reset_energy)
        self.action_weight, self.max_steps = float(action_weight), int(max_steps)
        self.emergency_action = torch.zeros(1)
        self.activation_weight = 1.0  # ξ₄ of the coordinator's activation term
        self.supervisor = None
        # The teacher's envelope: LMIs on this model's own linearisation, robust over the
        # frictions the episodes may draw (Real-DRL's frictionless A, B do not stabilise the
        # cart with 18 N·s/m of friction: see cartpole_envelope for them).
        frictions = (friction_cart,) if friction_shift is None else (
            friction_shift[0], friction_cart, friction_shift[1])
        models = [linearise(self, f) for f in sorted(set(frictions))]
        self.linear_model = linearise(self, friction_cart)
        self.envelope = safety_envelope(ENVELOPE_BOX, A=[a for a, _ in models],
                                        B=[b for _, b in models], alpha=0.9, beta=0.0005)
        A = torch.as_tensor(self.linear_model[0])
        B = torch.as_tensor(self.linear_model[1])
        self._a_bar = A + B @ self.envelope.F  # Ā = A + BF
        self.safety_set = self.switching_set()  # S of the coordinator (the contract's)
        self._episode = -1
        self._steps = 0
        self._make_specs()
        self.set_seed(seed)

    # ------------------------------------------------------------------ specs
    def _make_specs(self) -> None:
        vec4 = Unbounded(shape=(4,), dtype=torch.float32)
        self.observation_spec = Composite(
            observation=Unbounded(shape=(5,), dtype=torch.float32),
            state=vec4.clone(),
            safety_state=vec4.clone(),
            reward_terms=Composite(lyapunov=Unbounded(shape=(1,)), action=Unbounded(shape=(1,))),
            failure=Categorical(2, shape=(1,), dtype=torch.bool),
        )
        self.action_spec = Bounded(-self.force_limit, self.force_limit, shape=(1,),
                                   dtype=torch.float32)
        self.reward_spec = Unbounded(shape=(1,), dtype=torch.float32)
        self.done_spec = Composite(
            done=Categorical(2, shape=(1,), dtype=torch.bool),
            terminated=Categorical(2, shape=(1,), dtype=torch.bool),
            truncated=Categorical(2, shape=(1,), dtype=torch.bool),
        )

    def switching_set(self, epsilon: float = 0.6) -> SafetySet:
        """A box of the learning space's shape inside the teacher's level set ``sᵀPs ≤ ε``:
        a ``"set"``-trigger coordinator on it hands over while recovery is still certified
        (the learning space itself reaches far outside the envelope)."""
        if not 0 < epsilon <= 1:
            raise ValueError(f"epsilon must be in (0, 1], got {epsilon}")
        half = torch.tensor([0.6, 0.7, 0.6, 0.7], dtype=torch.float64)
        corners = torch.tensor(list(itertools.product((-1.0, 1.0), repeat=4)),
                               dtype=torch.float64) * half
        worst = float(self.envelope.energy(corners).max())
        h = half * math.sqrt(epsilon / worst)
        return SafetySet(torch.eye(4), -h, h, names=NAMES)

    @property
    def fast_hz(self) -> float:
        """The fast loop's rate: ``substeps`` fast steps to a learning step."""
        return self.frequency * self.substeps

    def blending_envelope(self) -> SafetyEnvelope:
        """The envelope whose ``η(y) = min(yᵀPy, 1)`` weights the experience action: the
        teacher's invariant envelope, ``env.envelope``."""
        return self.envelope

    def rational_agent(self, kind: str = "lqr", chi: float = 0.3):
        """The Rational-Agent of this env: the envelope's gain as an ``LQRPolicy`` or a
        ``PHYTeacher`` (``kind="phy"``, patch centre ``chi``), inside the action spec."""
        if kind == "lqr":
            return LQRPolicy.from_envelope(self.envelope, action_spec=self.action_spec)
        if kind == "phy":
            return PHYTeacher.from_envelope(self.envelope, chi=chi, action_spec=self.action_spec)
        raise ValueError(f"kind must be 'lqr' or 'phy', got {kind!r}")

    # ------------------------------------------------------------------ the fast loop protocol
    def set_supervisor(self, fn) -> None:
        """``fn(safety_state, state, learning_action) -> applied_action`` at every fast step,
        with float64 numpy vectors (the learning action held for the env step); the action
        returned may be an array or a tensor."""
        self.supervisor = fn

    def _state(self) -> np.ndarray:
        q, v = self.data.qpos, self.data.qvel
        return np.array([q[0], v[0], q[1], v[1]])

    # ------------------------------------------------------------------ dynamics
    def _reset(self, tensordict: TensorDictBase | None) -> TensorDictBase:
        self._episode += 1
        self._steps = 0
        mujoco.mj_resetData(self.model, self.data)
        if self.friction_shift is not None:
            low, high = self.friction_shift
            self.model.dof_damping[0] = self._rng.uniform(low, high)
        else:
            self.model.dof_damping[0] = self.friction_cart
        s0 = self._initial_state()
        self.data.qpos[:] = [s0[0], s0[2]]
        self.data.qvel[:] = [s0[1], s0[3]]
        mujoco.mj_forward(self.model, self.data)
        out = self._observe(self._state())
        out.set(("reward_terms", "lyapunov"), torch.zeros(1))
        out.set(("reward_terms", "action"), torch.zeros(1))
        out.set("failure", torch.zeros(1, dtype=torch.bool))
        for key in ("done", "terminated", "truncated"):
            out.set(key, torch.zeros(1, dtype=torch.bool))
        return out

    def _initial_state(self) -> np.ndarray:
        if self.reset_mode == "unsafe":
            return np.array(UNSAFE_INITIAL_CONDITIONS[self._episode % len(
                UNSAFE_INITIAL_CONDITIONS)])
        P = self.envelope.P.numpy()
        # Real-DRL's random reset: 80% of the position bounds, 5% of the velocity bounds
        lo = np.array([-0.9, -2.0, -0.8, -2.0]) * np.array([0.8, 0.05, 0.8, 0.05])
        for _ in range(10_000):
            s = self._rng.uniform(lo, -lo)
            if s @ P @ s < self.reset_energy:
                return s
        raise RuntimeError("no random initial state found inside the envelope")

    def _observe(self, s: np.ndarray) -> TensorDict:
        st = torch.as_tensor(s, dtype=torch.float32)
        obs = torch.tensor([s[0], s[1], math.sin(s[2]), math.cos(s[2]), s[3]],
                           dtype=torch.float32)
        return TensorDict({"observation": obs, "state": st, "safety_state": st.clone()}, [])

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        s_before = self._state()
        a_learn = tensordict.get("action").detach().cpu().numpy().astype(np.float64).reshape(1)
        if self.disturbance:
            b = self._rng.beta(*self.disturbance_ab, size=2)
            a_learn = a_learn + self.disturbance * float(b[0] - b[1])
        applied_sum, limit = 0.0, self.force_limit
        for _ in range(self.substeps):
            if self.supervisor is not None:
                s = self._state()
                a = self.supervisor(s, s, a_learn)  # one robot: numpy float64 vectors
            else:
                a = a_learn
            force = float(np.asarray(a).reshape(-1)[0])
            force = min(max(force, -limit), limit)  # as np.clip: a NaN stays NaN
            if self.actuator_noise:
                force += self._rng.normal(0.0, self.actuator_noise)
            applied_sum += force
            self.data.ctrl[0] = force  # the actuator clips to its ctrlrange again
            for _ in range(self.physics_per_substep):
                mujoco.mj_step(self.model, self.data)
        self._steps += 1
        s_after = self._state()
        out = self._observe(s_after)
        P = self.envelope.P
        sb = torch.as_tensor(s_before)
        sa = torch.as_tensor(s_after)
        pred = self._a_bar @ sb
        lyapunov = float(pred @ P @ pred - sa @ P @ sa)
        mean_force = applied_sum / self.substeps
        action_term = -self.action_weight * mean_force**2
        failure = not bool(SAFETY_SET.contains(sa))
        truncated = self._steps >= self.max_steps and not failure
        out.set(("reward_terms", "lyapunov"), scalar(lyapunov))
        out.set(("reward_terms", "action"), scalar(action_term))
        out.set("reward", scalar(lyapunov + action_term))
        out.set("failure", flag(failure))
        out.set("terminated", flag(failure))
        out.set("truncated", flag(truncated))
        out.set("done", flag(failure or truncated))
        return out

    def _set_seed(self, seed: int | None) -> None:
        """Seeds the resets and the unknown unknowns, and restarts the episode sequence (so the
        unsafe initial conditions cycle from the first again)."""
        self._rng = np.random.default_rng(seed)
        self._episode = -1

    # ------------------------------------------------------------------ rendering
    def render(self, width: int = 480, height: int = 320) -> np.ndarray:
        """An RGB frame of the current state (MuJoCo offscreen, ``MUJOCO_GL=egl``)."""
        renderer = getattr(self, "_renderer", None)
        if renderer is None or renderer.width != width or renderer.height != height:
            self._renderer = renderer = mujoco.Renderer(self.model, height=height, width=width)
        camera = mujoco.MjvCamera()
        camera.lookat[:] = [0.0, 0.0, 0.3]
        camera.distance, camera.elevation, camera.azimuth = 3.0, -10.0, 90.0
        renderer.update_scene(self.data, camera=camera)
        return renderer.render()


class SafeCartPoleGym(TorchRLGymEnv):
    """``SafeCartPole`` as a gymnasium env (``gymnasium.make("cogrun/SafeCartPole-v0")``).

    Same physics and options (keyword arguments go to :class:`SafeCartPole`); the observation
    is ``[x, ẋ, sin θ, cos θ, θ̇]`` and ``info`` carries ``state``, ``safety_state``,
    ``reward_terms`` and ``failure``. The coordinator's fast loop is TorchRL-side: use
    ``SafeCartPole`` with a ``SafetyCoordinator`` for it.
    """

    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"], "render_fps": 30}
    sim_class = SafeCartPole

    def info(self, td: TensorDictBase, done: bool) -> dict:
        info = super().info(td, done)
        info["failure"] = bool(td["failure"])
        return info
