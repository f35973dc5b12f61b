"""The forest robot: :class:`ForestNav`, a quadruped or a swerve-drive vehicle crossing a
procedurally generated wild forest, in MuJoCo, with the paper's safety sets and rewards. Part of
the envs layer (layer 5 of 8: safety → replay → modules → navigation → **envs** → runtime →
experiments → cli); it builds its Rational-Agent from :mod:`cogrun.navigation` and knows
nothing of the coordinator that supervises it. Its parts have one job each: ``world`` (seeded
worlds), ``robots`` (the two robots' parameters and safety sets), ``scene`` (the trip's world in
MuJoCo), ``control`` (the low-level controller), ``sensing`` (the rangefinder and the runtime
map's feed), ``shield`` (the braking-aware d_min, the envelopes, the shield model, the
navigator's factory), ``trip`` (the keys, the trip's record and the reward), ``render`` (the
cameras) and ``env`` (``ForestNav`` composing them, and its gymnasium face ``ForestNavGym``).
"""

from cogrun.envs.forest.env import ForestNav, ForestNavGym
from cogrun.envs.forest.robots import ROBOTS, RobotConfig
from cogrun.envs.forest.settings import Rates, Sensing, WorldDraw
from cogrun.envs.forest.shield import BLEND_BAND, RETURN_MARGIN, braking_room
from cogrun.envs.forest.trip import EVENTS, REWARD_TERMS
from cogrun.envs.forest.world import PRESETS, World, WorldConfig, generate_world

__all__ = ["BLEND_BAND", "EVENTS", "PRESETS", "RETURN_MARGIN", "REWARD_TERMS", "ROBOTS",
           "ForestNav", "ForestNavGym", "Rates", "RobotConfig", "Sensing", "World", "WorldConfig",
           "WorldDraw", "braking_room", "generate_world"]
