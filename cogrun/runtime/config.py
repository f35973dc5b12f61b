"""The configuration of a runtime-learning life: dataclasses, written to and read from YAML.

Defaults are the paper's Table (MLP [512, 256, 128], ReLU, batch 256, buffer 1e6, γ = 0.99).
Every field a TorchRL user would tune is here; :meth:`RunConfig.validate` names the first bad
one, and :meth:`RunConfig.from_dict` refuses keys it does not know (a typo in a YAML file is an
error, never a silently ignored setting).

Examples:
    >>> cfg = RunConfig.from_dict({"env": {"robot": "quadruped"}, "loop": {"episodes": 5}})
    >>> cfg.env.robot, cfg.agent.hidden, cfg.replay.batch_size
    ('quadruped', [512, 256, 128], 256)
    >>> try:
    ...     RunConfig.from_dict({"agent": {"hiden": [64]}})
    ... except ValueError as err:
    ...     print(str(err).split(';')[0])
    unknown config key 'agent.hiden'
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

__all__ = ["AgentConfig", "EnvConfig", "LoopConfig", "ReplayConfig", "RunConfig"]

ENVS = ("forest-nav", "cartpole")


def _positive(obj, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
            raise ValueError(f"{type(obj).__name__}.{name} must be > 0, got {value!r}")


def _integer(obj, name: str, low: int) -> None:
    value = getattr(obj, name)
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ValueError(f"{type(obj).__name__}.{name} must be an integer >= {low}, got "
                         f"{value!r}")


def _choice(obj, name: str, choices) -> None:
    value = getattr(obj, name)
    if value not in choices:
        raise ValueError(f"{type(obj).__name__}.{name} must be one of {list(choices)}, got "
                         f"{value!r}")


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
    unknown_unknowns: bool = True  # cartpole: friction shift, actuator noise, disturbance

    def validate(self) -> None:
        _choice(self, "name", ENVS)
        _integer(self, "max_steps", 1)
        if self.name == "forest-nav":
            from cogrun.envs.forest_robots import ROBOTS
            from cogrun.envs.forest_world import PRESETS

            _choice(self, "robot", sorted(ROBOTS))
            _choice(self, "world", sorted(PRESETS))
            _choice(self, "action_mode", ("twist", "acceleration"))
            _choice(self, "perception", ("rangefinder", "depth"))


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
    device: str = "auto"  # the learner's: "auto" (CUDA when present), "cpu", "cuda", "cuda:1"

    def validate(self) -> None:
        if not self.hidden or not all(isinstance(h, int) and h > 0 for h in self.hidden):
            raise ValueError(f"AgentConfig.hidden must be a list of positive integers, got "
                             f"{self.hidden!r}")
        _positive(self, "actor_lr", "critic_lr", "tau")
        if not 0 < self.gamma < 1:
            raise ValueError(f"AgentConfig.gamma must be in (0, 1), got {self.gamma!r}")
        if not 0 < self.tau <= 1:
            raise ValueError(f"AgentConfig.tau must be in (0, 1], got {self.tau!r}")
        if not self.noise_sigma >= 0:
            raise ValueError(f"AgentConfig.noise_sigma must be >= 0, got {self.noise_sigma!r}")
        _integer(self, "blend_k", 1)
        if not isinstance(self.device, str) or not (
                self.device in ("auto", "cpu") or self.device.split(":")[0] == "cuda"):
            raise ValueError(f"AgentConfig.device must be 'auto', 'cpu' or 'cuda[:N]', got "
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

    def validate(self) -> None:
        _integer(self, "capacity", 1)
        _integer(self, "batch_size", 1)
        if not 0 <= self.rational_share <= 1:
            raise ValueError(f"ReplayConfig.rational_share must be in [0, 1], got "
                             f"{self.rational_share!r}")
        _choice(self, "sampler", ("cognitive", "random"))
        _integer(self, "num_families", 1)
        _positive(self, "family_criterion", "decay")
        _choice(self, "storage", ("memory", "memmap"))

    def split(self) -> tuple[int, int]:
        """``(K_L, K_R)``."""
        k_r = round(self.batch_size * self.rational_share)
        return self.batch_size - k_r, k_r


@dataclass
class LoopConfig:
    """How the life runs: trips, updates, checkpoints."""

    episodes: int = 60
    updates_per_step: int = 1  # gradient updates per learning step
    warmup_steps: int = 256  # transitions stored before the first update
    checkpoint_every: int = 1  # trips between checkpoints (and one at the end)
    learner: str = "thread"  # beside the acting loop; "process": own core; "sync": in line
    record: bool = True  # trips to episodes.rrd in the run folder (rerun)
    camera_every: int = 0  # with record: a chase-camera frame every N steps (0: none)
    torch_threads: int = 0  # torch's intra-op threads in the acting process (0: torch's choice)

    def validate(self) -> None:
        _integer(self, "episodes", 1)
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
    agent: AgentConfig = field(default_factory=AgentConfig)
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    loop: LoopConfig = field(default_factory=LoopConfig)
    seed: int = 0

    def validate(self) -> RunConfig:
        """Raises ``ValueError`` naming the first bad field; returns ``self``."""
        for part in (self.env, self.agent, self.replay, self.loop):
            part.validate()
        _integer(self, "seed", 0)
        return self

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def identity(self) -> dict[str, Any]:
        """What makes two configs the same life: everything but the life's length
        (``loop.episodes``), which a resume may extend."""
        data = self.to_dict()
        del data["loop"]["episodes"]
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RunConfig:
        """A validated config from nested dicts (missing keys keep their defaults)."""
        if not isinstance(data, dict):
            raise ValueError(f"a config must be a mapping, got {type(data).__name__}")
        kwargs: dict[str, Any] = {}
        for f in dataclasses.fields(cls):
            if f.name not in data:
                continue
            value = data[f.name]
            sub = {"env": EnvConfig, "agent": AgentConfig, "replay": ReplayConfig,
                   "loop": LoopConfig}.get(f.name)
            if sub is None:
                kwargs[f.name] = value
                continue
            if not isinstance(value, dict):
                raise ValueError(f"config section {f.name!r} must be a mapping, got {value!r}")
            known = {g.name for g in dataclasses.fields(sub)}
            for key in value:
                if key not in known:
                    raise ValueError(f"unknown config key '{f.name}.{key}'; {f.name} keys: "
                                     f"{', '.join(sorted(known))}")
            kwargs[f.name] = sub(**value)
        unknown = set(data) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise ValueError(f"unknown config section(s) {sorted(unknown)}; sections: env, "
                             f"agent, replay, loop, seed")
        return cls(**kwargs).validate()

    def save(self, path: str | Path) -> None:
        """Writes the resolved config as YAML."""
        Path(path).write_text(yaml.safe_dump(self.to_dict(), sort_keys=False))

    @classmethod
    def load(cls, path: str | Path) -> RunConfig:
        """Reads a YAML config (see :meth:`from_dict`)."""
        try:
            data = yaml.safe_load(Path(path).read_text()) or {}
        except yaml.YAMLError as err:
            raise ValueError(f"{path} is not valid YAML: {err}") from err
        return cls.from_dict(data)
