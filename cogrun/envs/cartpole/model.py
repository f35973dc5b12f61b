"""The cart-pole's model: Real-DRL's sets, linear model and envelope, the fixed unsafe initial
conditions, the MuJoCo description, and the linearisation of that model."""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import mujoco
import numpy as np
import torch

from cogrun.safety import SafetyEnvelope, SafetySet, safety_envelope

__all__ = ["A_MATRIX", "B_MATRIX", "ENVELOPE_BOX", "LEARNING_SPACE", "NAMES", "SAFETY_SET",
           "UNSAFE_INITIAL_CONDITIONS", "CartPoleModel", "Unknowns", "cartpole_envelope",
           "linearise"]

NAMES = ["x", "x_dot", "theta", "theta_dot"]
# A failure is the cart leaving the rail or the pole falling (Real-DRL's failure checks x and θ
# only: the teacher's envelope bounds velocities no tighter than ~2 m/s, so docs/DESIGN.md's
# velocity bounds of ±2 would call its own recoveries failures).
SAFETY_SET = SafetySet([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]], [-1.5, -1.0], [1.5, 1.0],
                       names=["x", "theta"])
LEARNING_SPACE = SafetySet(torch.eye(4), [-0.6, -0.7, -0.6, -0.7], [0.6, 0.7, 0.6, 0.7],
                           names=NAMES)
# Real-DRL's linearisation at T = 1/30 s and its envelope box (docs/DESIGN.md).
A_MATRIX = [[1, 0.0333, 0, 0], [0, 1, -0.0565, 0], [0, 0, 1, 0.0333], [0, 0, 0.898, 1]]
B_MATRIX = [0, 0.0334, 0, -0.0783]
ENVELOPE_BOX = SafetySet(torch.eye(4), [-0.9, -100.0, -0.8, -100.0], [0.9, 100.0, 0.8, 100.0],
                         names=NAMES)
# Fixed unsafe initial conditions for comparable experiments: outside the learning space (the
# learning agent may not start there) but inside the teacher's envelope (energy < 0.7, for the
# nominal friction and for friction drawn in 10-40), where its recovery is guaranteed.
UNSAFE_INITIAL_CONDITIONS = [
    [-0.08, 0.26, 0.08, -0.85],
    [0.04, 0.49, -0.10, -0.72],
    [0.02, -0.77, 0.10, 0.53],
    [-0.06, 0.43, 0.06, -0.84],
    [0.10, 0.79, -0.37, 0.04],
    [-0.04, -0.47, 0.42, -0.76],
    [0.19, -0.60, 0.32, -0.77],
    [0.13, 0.36, -0.36, 0.89],
    [-0.05, -0.60, 0.15, 0.92],
    [-0.24, 0.75, -0.19, -0.10],
]

_MJCF = """
<mujoco model="safe_cartpole">
  <option timestep="{dt}" integrator="implicitfast" gravity="0 0 -9.8"/>
  <worldbody>
    <geom name="rail" type="box" size="3 0.02 0.02" pos="0 0 0" rgba="0.3 0.3 0.3 1"
          contype="0" conaffinity="0"/>
    <body name="cart" pos="0 0 0">
      <joint name="slider" type="slide" axis="1 0 0" damping="{friction_cart}"/>
      <geom name="cart" type="box" size="0.12 0.08 0.05" mass="{mass_cart}"
            contype="0" conaffinity="0" rgba="0.2 0.4 0.8 1"/>
      <body name="pole" pos="0 0 0">
        <joint name="hinge" type="hinge" axis="0 1 0" damping="{friction_pole}"/>
        <geom name="pole" type="capsule" fromto="0 0 0 0 0 {length}" size="0.01"
              mass="{mass_pole}" contype="0" conaffinity="0" rgba="0.8 0.6 0.4 1"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="force" joint="slider" gear="1" ctrllimited="true"
           ctrlrange="-{force_limit} {force_limit}"/>
  </actuator>
</mujoco>
"""


@lru_cache(maxsize=4)
def cartpole_envelope(alpha: float = 0.849, beta: float = 0.002) -> SafetyEnvelope:
    """Real-DRL's envelope of the cart-pole (box rows 0.9, 100, 0.8, 100; α, β) and its gain F,
    from Real-DRL's frictionless linear model ``A_MATRIX, B_MATRIX``."""
    return safety_envelope(ENVELOPE_BOX, A=A_MATRIX, B=B_MATRIX, alpha=alpha, beta=beta)


def linearise(env: Any, friction: float, eps: float = 1e-4
              ) -> tuple[np.ndarray, np.ndarray]:
    """``(A, B)`` of one learning-rate step of ``env``'s MuJoCo model at the upright
    equilibrium with cart friction ``friction`` (zero-order hold, finite differences)."""
    model = mujoco.MjModel.from_xml_string(env.xml)
    model.dof_damping[0] = friction
    data = mujoco.MjData(model)
    steps = env.substeps * env.physics_per_substep

    def step(s: np.ndarray, u: float) -> np.ndarray:
        mujoco.mj_resetData(model, data)
        data.qpos[:] = [s[0], s[2]]
        data.qvel[:] = [s[1], s[3]]
        data.ctrl[0] = u
        for _ in range(steps):
            mujoco.mj_step(model, data)
        return np.array([data.qpos[0], data.qvel[0], data.qpos[1], data.qvel[1]])

    f0 = step(np.zeros(4), 0.0)
    A = np.stack([(step(eps * np.eye(4)[i], 0.0) - f0) / eps for i in range(4)], axis=1)
    B = ((step(np.zeros(4), eps) - f0) / eps).reshape(4, 1)
    return A, B


def _check(owner: object, positive: tuple[str, ...], nonnegative: tuple[str, ...]) -> None:
    for name in positive:
        if not getattr(owner, name) > 0:
            raise ValueError(f"{name} must be > 0, got {getattr(owner, name)}")
    for name in nonnegative:
        if not getattr(owner, name) >= 0:
            raise ValueError(f"{name} must be >= 0, got {getattr(owner, name)}")


@dataclass(frozen=True)
class CartPoleModel:
    """The cart-pole's physics (Real-DRL's parameters): the masses (kg), the pole's length (m,
    a uniform rod on a hinge), the viscous frictions of the cart (N·s/m) and the pole, and the
    force limit (N).

    Examples:
        >>> CartPoleModel(mass_pole=0.0)
        Traceback (most recent call last):
        ...
        ValueError: mass_pole must be > 0, got 0.0
    """

    mass_cart: float = 0.94
    mass_pole: float = 0.23
    length_pole: float = 0.64
    friction_cart: float = 18.0
    friction_pole: float = 0.0031
    force_limit: float = 50.0

    def __post_init__(self) -> None:
        _check(self, ("mass_cart", "mass_pole", "length_pole", "force_limit"),
               ("friction_cart", "friction_pole"))


@dataclass(frozen=True)
class Unknowns:
    """The unknown unknowns (Real-DRL's): ``friction_shift``, ``(low, high)`` to draw the cart
    friction in each episode (``None`` keeps the model's); ``actuator_noise``, the σ of Gaussian
    noise on the applied force (N); ``disturbance``, the scale of a Beta-difference disturbance
    ``scale·(b₁ − b₂)``, ``b ~ Beta(disturbance_ab)``, on the learning action."""

    friction_shift: tuple[float, float] | None = None
    actuator_noise: float = 0.0
    disturbance: float = 0.0
    disturbance_ab: tuple[float, float] = (2.0, 2.0)

    def __post_init__(self) -> None:
        _check(self, (), ("actuator_noise", "disturbance"))
        shift = self.friction_shift
        if shift is not None and not 0 <= shift[0] <= shift[1]:
            raise ValueError(f"friction_shift must be (low, high) with 0 <= low <= high, got "
                             f"{shift}")
