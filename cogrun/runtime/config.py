"""The configuration of a runtime-learning life: dataclasses, written to and read from YAML.

Defaults are the paper's Table (MLP [512, 256, 128], ReLU, batch 256, buffer 1e6, γ = 0.99).
Every field a TorchRL user would tune is here; :meth:`RunConfig.validate` names the first bad
one, and :meth:`RunConfig.from_dict` refuses keys it does not know (a typo in a YAML file is an
error, never a silently ignored setting).

Examples:
    >>> cfg = RunConfig.from_dict({"env": {"robot": "quadruped"}, "loop": {"trips": 5}})
    >>> cfg.env.robot, cfg.agent.hidden, cfg.replay.batch_size
    ('quadruped', [512, 256, 128], 256)
    >>> try:
    ...     RunConfig.from_dict({"agent": {"hiden": [64]}})
    ... except ConfigError as err:  # (a ValueError too)
    ...     print(str(err).split(';')[0])
    unknown config key 'agent.hiden'

Every mistake is a :class:`~cogrun.runtime.errors.ConfigError` (``cogrun``: one line, exit 2).
Overrides as nested dicts, and the older key names still read (``loop.episodes``):
:mod:`cogrun.runtime.overrides`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from cogrun.runtime.config_checks import _choice, _integer, _numbers, _positive
from cogrun.runtime.errors import ConfigError, MissingError
from cogrun.runtime.overrides import merge, renamed
from cogrun.runtime.ros2_config import Ros2Config

__all__ = ["AgentConfig", "CoordinatorConfig", "EnvConfig", "LoopConfig", "ReplayConfig",
           "RunConfig"]

ENVS = ("forest-nav", "cartpole", "ros2")
ROBOT_ENVS = ("forest-nav", "ros2")  # a ground robot with a goal (the forest's robots)


@dataclass
class EnvConfig:
    """Which robot in which world (``forest-nav`` or ``cartpole``)."""

    name: str = "forest-nav"
    robot: str = "vehicle"
    world: str = "stones"
    action_mode: str = "twist"
    perception: str = "rangefinder"
    max_steps: int = 2400  # learning steps per trip (20 Hz: 120 s)
    world_per_episode: bool = False  # False: one forest for the whole life
    # the non-stationary life: [[world, trips], ...] in order (the last world stays); a new
    # forest of each preset, the learner kept (empty: `world` for the whole life)
    world_schedule: list = field(default_factory=list)
    unknown_unknowns: bool = True  # cartpole: friction shift, actuator noise, disturbance
    reset_mode: str = "random"  # cartpole: "random" or "unsafe" (the fixed unsafe conditions)
    # forest-nav: rows over the robot's safety set, {name: [lower, upper]} on the safety state
    # [d_min, h, pitch_rate, roll_rate] (empty: the robot's own set, the paper's)
    safety_bounds: dict = field(default_factory=dict)

    def validate(self) -> None:
        _choice(self, "name", ENVS)
        _integer(self, "max_steps", 1)
        _choice(self, "reset_mode", ("random", "unsafe"))
        if not isinstance(self.world_schedule, list):
            raise ConfigError(f"EnvConfig.world_schedule must be a list of [world, trips], got "
                              f"{self.world_schedule!r}")
        for item in self.world_schedule:
            if (not isinstance(item, (list, tuple)) or len(item) != 2
                    or isinstance(item[1], bool) or not isinstance(item[1], int)
                    or item[1] < 1):
                raise ConfigError(f"EnvConfig.world_schedule entries must be [world, trips >= "
                                  f"1], got {item!r}")
        if self.world_schedule and self.name != "forest-nav":
            raise ConfigError("EnvConfig.world_schedule needs env.name 'forest-nav'")
        if self.name in ROBOT_ENVS:
            from cogrun.envs.forest.robots import ROBOTS
            from cogrun.envs.forest.world import PRESETS

            _choice(self, "robot", sorted(ROBOTS))
            _choice(self, "world", sorted(PRESETS))
            for world, _ in self.world_schedule:
                if world not in PRESETS:
                    raise ConfigError(f"EnvConfig.world_schedule: unknown world {world!r}; "
                                      f"worlds: {sorted(PRESETS)}")
            robot = self.name == "ros2"  # (a robot takes twists and has a laser scan)
            _choice(self, "action_mode", ("twist",) if robot else ("twist", "acceleration"))
            _choice(self, "perception", ("rangefinder",) if robot else ("rangefinder", "depth"))
            if not isinstance(self.safety_bounds, dict):
                raise ConfigError(f"EnvConfig.safety_bounds must be a mapping {{name: [lower, "
                                  f"upper]}}, got {self.safety_bounds!r}")
            try:
                ROBOTS[self.robot].with_safety_bounds(self.safety_bounds)
            except (TypeError, ValueError) as err:
                raise ConfigError(f"EnvConfig.safety_bounds: {err}") from None
        elif self.safety_bounds:
            raise ConfigError("EnvConfig.safety_bounds needs env.name 'forest-nav' or 'ros2' "
                              "(the cart-pole's sets are Real-DRL's)")


@dataclass
class AgentConfig:
    """The DDPG Learning-Agent and its blending with the rational experience."""

    hidden: list[int] = field(default_factory=lambda: [512, 256, 128])
    actor_lr: float = 1e-4
    critic_lr: float = 1e-3
    gamma: float = 0.99
    tau: float = 0.005  # target networks: θ' ← (1 − τ) θ' + τ θ
    noise_sigma: float = 0.1  # exploration, as a share of each action's half-range
    blend: bool = True  # safety-aware RL–IBL blending (BlendedActor)
    blend_k: int = 8  # rational instances blended (64 averages the situation away: measured)
    # forest-nav: η = min(sᵀPs, 1) rises from 0 to 1 within blend_band m of the d_min bound
    # (ForestNav.blending_envelope); the cart-pole's envelope is its own
    blend_band: float = 1.0
    device: str = "auto"  # the learner's: "auto" (CUDA when present), "cpu", "cuda", "cuda:1"

    def validate(self) -> None:
        if not isinstance(self.hidden, (list, tuple)) or not self.hidden or not all(
                isinstance(h, int) and h > 0 for h in self.hidden):
            raise ConfigError(f"AgentConfig.hidden must be a list of positive integers, got "
                              f"{self.hidden!r}")
        _positive(self, "actor_lr", "critic_lr", "tau")
        _numbers(self, "gamma", "noise_sigma")
        if not 0 < self.gamma < 1:
            raise ConfigError(f"AgentConfig.gamma must be in (0, 1), got {self.gamma!r}")
        if not 0 < self.tau <= 1:
            raise ConfigError(f"AgentConfig.tau must be in (0, 1], got {self.tau!r}")
        if not self.noise_sigma >= 0:
            raise ConfigError(f"AgentConfig.noise_sigma must be >= 0, got {self.noise_sigma!r}")
        _integer(self, "blend_k", 1)
        _positive(self, "blend_band")
        if not isinstance(self.device, str) or not (
                self.device in ("auto", "cpu") or self.device.split(":")[0] == "cuda"):
            raise ConfigError(f"AgentConfig.device must be 'auto', 'cpu' or 'cuda[:N]', got "
                              f"{self.device!r}")


@dataclass
class ReplayConfig:
    """The two dedicated buffers and their samplers."""

    capacity: int = 1_000_000
    batch_size: int = 256
    rational_share: float = 0.25  # K_R / (K_L + K_R)
    sampler: str = "cognitive"  # or "random" (the ablation's Random)
    num_families: int = 10  # F
    family_criterion: float = 1.0  # c
    decay: float = 0.5  # λ
    storage: str = "memory"  # or "memmap" (under the run folder)
    buffers: str = "dual"  # "single": one buffer holds every transition (the baselines)
    learn_rational: bool = True  # False: rational transitions kept in B_R, never drawn (Simplex)
    split_rule: str = "fixed"  # "energy": Real-DRL K_R = clip(⌊L(ρ₁ sᵀPs + ρ₂)⌋, 1, L − 1)
    rho1: float = 10.0
    rho2: float = 0.1
    # which learning steps are the Rational-Agent's (go to B_R), by the share of their fast
    # sub-steps it acted in: "any" (> 0), "majority" (> 1/2) or "all" (every sub-step)
    rational_rule: str = "any"

    def validate(self) -> None:
        _integer(self, "capacity", 1)
        _integer(self, "batch_size", 1)
        _numbers(self, "rational_share", "rho2")
        if not 0 <= self.rational_share <= 1:
            raise ConfigError(f"ReplayConfig.rational_share must be in [0, 1], got "
                              f"{self.rational_share!r}")
        _choice(self, "sampler", ("cognitive", "random"))
        _integer(self, "num_families", 1)
        _positive(self, "family_criterion", "decay")
        _choice(self, "storage", ("memory", "memmap"))
        _choice(self, "buffers", ("dual", "single"))
        _choice(self, "split_rule", ("fixed", "energy"))
        _choice(self, "rational_rule", ("any", "majority", "all"))
        _positive(self, "rho1")
        if not self.rho2 >= 0:
            raise ConfigError(f"ReplayConfig.rho2 must be >= 0, got {self.rho2!r}")
        if not isinstance(self.learn_rational, bool):
            raise ConfigError(f"ReplayConfig.learn_rational must be true or false, got "
                              f"{self.learn_rational!r}")
        if self.buffers == "single" and (self.split_rule != "fixed"
                                         or not self.learn_rational):
            raise ConfigError("ReplayConfig: one buffer (buffers='single') holds every "
                              "transition: split_rule='energy' and learn_rational=false need "
                              "buffers='dual'")
        if not self.learn_rational and self.split_rule != "fixed":
            raise ConfigError("ReplayConfig: learn_rational=false draws no rational items, "
                              "split_rule='energy' would draw them")

    def split(self) -> tuple[int, int]:
        """``(K_L, K_R)`` (``K_R = 0`` with one buffer or when rational transitions are not
        learned from; the energy split replaces ``K_R`` per draw)."""
        if self.buffers == "single" or not self.learn_rational:
            return self.batch_size, 0
        k_r = round(self.batch_size * self.rational_share)
        return self.batch_size - k_r, k_r


@dataclass
class CoordinatorConfig:
    """When the Rational-Agent takes over (``SafetyCoordinator``'s trigger)."""

    trigger: str = "set"  # the paper; "energy" (RLM), "shield" (MPS), "none" (unsafe DRL)
    epsilon: float = 1.0  # energy: rational once yᵀPy >= epsilon
    dwell: int = 10  # energy: for at least this many fast steps
    horizon: int = 20  # shield: model steps the backup has to reach the invariant set
    hysteresis: float = 0.0  # set: margin S is re-entered by before control is handed back
    stall: bool = False  # the progress-aware hand-over around the trigger (the stall section)

    def validate(self) -> None:
        _choice(self, "trigger", ("set", "energy", "shield", "none"))
        _positive(self, "epsilon")
        _integer(self, "dwell", 1)
        _integer(self, "horizon", 1)
        _numbers(self, "hysteresis")
        if not self.hysteresis >= 0:
            raise ConfigError(f"CoordinatorConfig.hysteresis must be >= 0, got "
                              f"{self.hysteresis!r}")
        if not isinstance(self.stall, bool):
            raise ConfigError(f"CoordinatorConfig.stall must be true or false, got "
                              f"{self.stall!r}")


@dataclass
class StallConfig:
    """The stall rule's settings (``StallTrigger``, on with ``coordinator.stall``): rational
    when the robot has not come ``progress`` m nearer the goal for ``patience`` s, until it is
    ``resume`` m nearer than the best it had reached; also at once when it is ``setback`` m
    farther than that best (null: never). The k+1-th stall hand-over of a trip hands back at
    ``resume · escalate^k`` (1: off); one that begins within ``finish`` m of the goal is kept to
    the trip's end (the Rational-Agent finishes it; null: handed back at ``resume`` like any
    other). Settled on development forests (docs/results-notes/finishing-the-task.md): with
    10 s and no setback the learner kept control while it crawled or lost ground; handed back
    the last metres, it drove past the goal again and again. (Stored configs name these
    ``coordinator.stall_patience``, ...: still read.)"""

    patience: float = 5.0
    progress: float = 0.5
    resume: float = 1.0
    setback: float | None = 0.5
    escalate: float = 1.0
    finish: float | None = 4.0

    def validate(self) -> None:
        _positive(self, "patience", "progress", "resume")
        if self.setback is not None:
            _positive(self, "setback")
        if self.finish is not None:
            _positive(self, "finish")
        if isinstance(self.escalate, bool) or not isinstance(
                self.escalate, (int, float)) or not self.escalate >= 1:
            raise ConfigError(f"StallConfig.escalate must be >= 1, got {self.escalate!r}")


@dataclass
class LoopConfig:
    """How the life runs: trips, updates, checkpoints. (``trips`` was called ``episodes``
    before; a config that says ``episodes`` is still read.)"""

    trips: int = 60
    updates_per_step: int = 1  # gradient updates per learning step
    warmup_steps: int = 256  # transitions stored before the first update
    checkpoint_every: int = 1  # trips between checkpoints (and one at the end)
    learner: str = "thread"  # beside the acting loop; "process": own core; "sync": in line
    record: bool = True  # each trip to recordings/tripNNN.rrd in the run folder (rerun)
    camera_every: int = 0  # with record: a chase-camera frame every N steps (0: none)
    torch_threads: int = 0  # torch's intra-op threads in the acting process (0: torch's choice)

    def validate(self) -> None:
        _integer(self, "trips", 1)
        _integer(self, "updates_per_step", 0)
        _integer(self, "warmup_steps", 1)
        _integer(self, "checkpoint_every", 1)
        _choice(self, "learner", ("thread", "process", "sync"))
        _integer(self, "camera_every", 0)
        _integer(self, "torch_threads", 0)


@dataclass
class RunConfig:
    """One runtime-learning life."""

    env: EnvConfig = field(default_factory=EnvConfig)
    coordinator: CoordinatorConfig = field(default_factory=CoordinatorConfig)
    stall: StallConfig = field(default_factory=StallConfig)
    agent: AgentConfig = field(default_factory=AgentConfig)
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    loop: LoopConfig = field(default_factory=LoopConfig)
    ros2: Ros2Config = field(default_factory=Ros2Config)  # env.name "ros2": the robot link
    seed: int = 0

    def validate(self) -> RunConfig:
        """Raises :class:`~cogrun.runtime.errors.ConfigError` naming the first bad field;
        returns ``self``."""
        for part in (self.env, self.coordinator, self.stall, self.agent, self.replay, self.loop,
                     self.ros2):
            part.validate()
        _integer(self, "seed", 0)
        if self.agent.blend and self.replay.buffers != "dual":
            raise ConfigError("agent.blend needs replay.buffers='dual': the experience action "
                              "is drawn from the rational buffer")
        if self.agent.blend_band != AgentConfig.blend_band and self.env.name not in ROBOT_ENVS:
            raise ConfigError("agent.blend_band is the forest's (η rises within it of the d_min "
                              "bound); the cart-pole's envelope is its own: leave it at "
                              f"{AgentConfig.blend_band}")
        if self.coordinator.stall and self.env.name not in ROBOT_ENVS:
            raise ConfigError("coordinator.stall needs a goal to make progress towards: "
                              "env.name 'forest-nav' or 'ros2'")
        if self.coordinator.trigger == "shield" and self.env.name not in ROBOT_ENVS:
            raise ConfigError("coordinator.trigger='shield' needs a model of the env: "
                              "forest-nav and ros2 have one (shield_model), cartpole not yet")
        return self

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def identity(self) -> dict[str, Any]:
        """What makes two configs the same life: everything but the life's length
        (``loop.trips``), which a resume may extend."""
        data = self.to_dict()
        del data["loop"]["trips"]
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RunConfig:
        """A validated config from nested dicts (missing keys keep their defaults)."""
        if not isinstance(data, dict):
            raise ConfigError(f"a config must be a mapping, got {type(data).__name__}")
        data = renamed(data)
        kwargs: dict[str, Any] = {}
        for f in dataclasses.fields(cls):
            if f.name not in data:
                continue
            value = data[f.name]
            sub = SECTIONS.get(f.name)
            if sub is None:
                kwargs[f.name] = value
                continue
            if not isinstance(value, dict):
                raise ConfigError(f"config section {f.name!r} must be a mapping, got {value!r}")
            known = {g.name for g in dataclasses.fields(sub)}
            for key in value:
                if key not in known:
                    raise ConfigError(f"unknown config key '{f.name}.{key}'; {f.name} keys: "
                                      f"{', '.join(sorted(known))}")
            kwargs[f.name] = sub(**value)
        unknown = set(data) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise ConfigError(f"unknown config section(s) {sorted(unknown)}; sections: "
                              f"{', '.join(SECTIONS)}, seed")
        return cls(**kwargs).validate()

    def merged(self, overrides: dict[str, Any]) -> RunConfig:
        """A new validated config: this one with ``overrides`` (nested dicts, as in a YAML
        file) written over it."""
        return RunConfig.from_dict(merge(self.to_dict(), overrides))

    def save(self, path: str | Path) -> None:
        """Writes the resolved config as YAML."""
        Path(path).write_text(yaml.safe_dump(self.to_dict(), sort_keys=False))

    @classmethod
    def load(cls, path: str | Path) -> RunConfig:
        """Reads a YAML config (see :meth:`from_dict`)."""
        if not Path(path).is_file():
            raise MissingError(f"{path} does not exist (a config is a YAML file)")
        try:
            data = yaml.safe_load(Path(path).read_text()) or {}
        except yaml.YAMLError as err:
            raise ConfigError(f"{path} is not valid YAML: {err}") from err
        return cls.from_dict(data)


SECTIONS = {"env": EnvConfig, "coordinator": CoordinatorConfig, "stall": StallConfig,
            "agent": AgentConfig, "replay": ReplayConfig, "loop": LoopConfig,
            "ros2": Ros2Config}

