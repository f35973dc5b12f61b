"""Real-DRL's cart-pole: :class:`SafeCartPole` in MuJoCo, with its unknown unknowns (friction
shifts, actuator noise, disturbances), sub-stepping for the coordinator. Part of the envs layer
(layer 5 of 8: safety → replay → modules → navigation → **envs** → runtime → experiments →
cli); its Rational-Agent is the envelope's feedback (:mod:`cogrun.modules`). ``model`` holds
Real-DRL's sets, linear model and envelope, and the settings (:class:`CartPoleModel`,
:class:`Unknowns`); ``env`` the env and its gymnasium face.
"""

from cogrun.envs.cartpole.env import SafeCartPole, SafeCartPoleGym
from cogrun.envs.cartpole.model import (
    A_MATRIX,
    B_MATRIX,
    LEARNING_SPACE,
    SAFETY_SET,
    UNSAFE_INITIAL_CONDITIONS,
    CartPoleModel,
    Unknowns,
    cartpole_envelope,
    linearise,
)

__all__ = ["A_MATRIX", "B_MATRIX", "LEARNING_SPACE", "SAFETY_SET", "UNSAFE_INITIAL_CONDITIONS",
           "CartPoleModel", "SafeCartPole", "SafeCartPoleGym", "Unknowns", "cartpole_envelope",
           "linearise"]
