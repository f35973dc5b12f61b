"""The methods compared in the paper, as named configurations of CogRun's own parts.

A preset fixes what makes a method that method (the coordinator's trigger, the buffers and how
they are drawn from, the blending) and nothing else: the env, the networks and the life's
length come from the config it is applied to. Every baseline runs through the same
``RuntimeLife``, the same ``SafetyCoordinator``, the same ``DualReplayBuffer`` and the same
``DDPGLoss``; no method has a code path of its own.

=============== ================ ============================================= ========
name            trigger          buffers / sampling                            blending
=============== ================ ============================================= ========
ddpg            none             one buffer, uniform                           no
simplex         set              dual, rational transitions kept, not drawn    no
real-drl        set              dual, energy split (ρ₁ = 10, ρ₂ = 0.1),       no
                                 uniform within each
rlm             energy ε=1, τ=10 one buffer, uniform                           no
mps             shield           one buffer, uniform                           no
random          set              dual, uniform                                 no
cognition       set              dual, CognitiveSampler                        no
cogrun          set + stall      dual, CognitiveSampler                        yes
cogrun-no-stall set              dual, CognitiveSampler                        yes
=============== ================ ============================================= ========

Where a learning step's fast sub-steps were driven partly by each agent, ``random``,
``cognition`` and the two ``cogrun`` presets store it in B_L (``replay.rational_rule`` "all":
B_R holds only what the Rational-Agent did, what the paper's B_R holds); the baselines keep
"any" (B_R: every step the Rational-Agent touched): only CogRun's rule was measured on
development forests (docs/results-notes/finishing-the-task.md).

"+ stall" is the progress-aware hand-over (:class:`~cogrun.envs.StallTrigger`): none of
the baselines' papers has it, so only CogRun's preset does; ``cogrun-no-stall`` is CogRun
without it, so the difference can be measured. Every method shares the Rational-Agent (the
route-planning CBF navigator on the runtime map) and the remembered hazards in ``d_min``: they
belong to the robot, not to a method.

A user adds a method the same way:
:func:`register_preset` with the overrides, or a YAML file of them passed where a preset name
goes (``cogrun train --preset my_method.yaml``).

Examples:
    >>> cfg = apply_preset(RunConfig.from_dict({"env": {"robot": "quadruped"}}), "real-drl")
    >>> cfg.coordinator.trigger, cfg.replay.split_rule, cfg.replay.sampler, cfg.agent.blend
    ('set', 'energy', 'random', False)
    >>> cfg.env.robot
    'quadruped'
    >>> sorted(PRESETS)[:4]
    ['cognition', 'cogrun', 'cogrun-no-stall', 'ddpg']
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import yaml

from cogrun.runtime.config import RunConfig
from cogrun.runtime.errors import ConfigError, MissingError

__all__ = ["PRESETS", "apply_preset", "preset", "register_preset"]


def _method(trigger: str, *, buffers: str = "dual", sampler: str = "random",
            learn_rational: bool = True, split_rule: str = "fixed", rational_rule: str = "any",
            blend: bool = False, stall: bool = False, **coordinator: Any) -> dict[str, Any]:
    """Every field that defines a method, so applying a preset leaves none to the base
    config."""
    return {"coordinator": {"trigger": trigger, "stall": stall, **coordinator},
            "replay": {"buffers": buffers, "sampler": sampler, "learn_rational": learn_rational,
                       "split_rule": split_rule, "rational_rule": rational_rule},
            "agent": {"blend": blend}}


PRESETS: dict[str, dict[str, Any]] = {
    # unsafe deep RL: the actor drives alone (the failures that make a safety layer necessary)
    "ddpg": _method("none", buffers="single"),
    # runtime assurance / neural Simplex: switch on S; learn from the learner's own actions
    "simplex": _method("set", learn_rational=False),
    # Real-DRL: teacher on S; dual buffers with the energy-proportional teacher share
    "real-drl": _method("set", split_rule="energy"),
    # Runtime Learning Machine: teacher once yᵀPy >= ε = 1, for a dwell of τ = 10 fast steps
    "rlm": _method("energy", buffers="single", epsilon=1.0, dwell=10),
    # Model Predictive Shielding: the learned action only if the backup (the Rational-Agent),
    # rolled out with the model, recovers from where it leads
    "mps": _method("shield", buffers="single"),
    # CogRun's ablation: dual buffers, uniform; then cognitive; then cognitive + blending. B_R
    # holds only what the Rational-Agent drove throughout (rule "all"; the baselines keep "any")
    "random": _method("set", rational_rule="all"),
    "cognition": _method("set", sampler="cognitive", rational_rule="all"),
    "cogrun": _method("set", sampler="cognitive", rational_rule="all", blend=True, stall=True),
    "cogrun-no-stall": _method("set", sampler="cognitive", rational_rule="all", blend=True),
}


def register_preset(name: str, overrides: dict[str, Any], *, replace: bool = False) -> None:
    """Adds a named method (config overrides, as in a YAML file); checked against the
    default config now, so a bad preset fails where it is defined."""
    if not isinstance(name, str) or not name:
        raise ConfigError(f"a preset name must be a non-empty string, got {name!r}")
    if name in PRESETS and not replace:
        raise ConfigError(f"preset {name!r} exists; pass replace=True to redefine it")
    RunConfig().merged(overrides)  # raises ConfigError naming the bad key or value
    PRESETS[name] = copy.deepcopy(overrides)


def preset(name: str | Path) -> dict[str, Any]:
    """The overrides of a preset: a registered name, or a YAML file of overrides."""
    if isinstance(name, str) and name in PRESETS:
        return copy.deepcopy(PRESETS[name])
    path = Path(name)
    if path.suffix in (".yaml", ".yml"):
        if not path.exists():
            raise MissingError(f"preset file {path} does not exist")
        try:
            data = yaml.safe_load(path.read_text()) or {}
        except yaml.YAMLError as err:
            raise ConfigError(f"preset file {path} is not valid YAML: {err}") from None
        if not isinstance(data, dict):
            raise ConfigError(f"preset file {path} must hold a mapping of config sections")
        return data
    raise ConfigError(f"unknown preset {str(name)!r}; presets: {', '.join(sorted(PRESETS))} "
                      f"(or a .yaml file of config overrides)")


def apply_preset(config: RunConfig, name: str | Path) -> RunConfig:
    """``config`` with the preset's fields written over it (a new, validated config)."""
    return config.merged(preset(name))
