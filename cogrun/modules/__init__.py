"""Modules: the TensorDict modules a policy is made of. Layer 3 of 8 (safety → replay →
**modules** → navigation → envs → runtime → experiments → cli): the :class:`BlendedActor`
(eqs. 11–13) over the replay's rational memory, the DDPG networks for stock ``DDPGLoss``, and
the feedback Rational-Agents (:class:`LQRPolicy`, :class:`PHYTeacher`), each a
:class:`StatePolicy` that reads a state key and writes its checked action; the forest's
navigator is in :mod:`cogrun.navigation`.
"""

from cogrun.modules.blended import BlendedActor, blend, experience_action
from cogrun.modules.errors import RationalPolicyError
from cogrun.modules.feedback import LQRPolicy, PHYTeacher, dlqr_gain
from cogrun.modules.networks import PAPER_HIDDEN, make_ddpg_actor_critic
from cogrun.modules.state_policy import StatePolicy

__all__ = [
    "PAPER_HIDDEN",
    "BlendedActor",
    "LQRPolicy",
    "PHYTeacher",
    "RationalPolicyError",
    "StatePolicy",
    "blend",
    "dlqr_gain",
    "experience_action",
    "make_ddpg_actor_critic",
]
