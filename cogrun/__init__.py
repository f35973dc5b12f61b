"""CogRun: cognitive runtime learning for safe robots, as TorchRL components.

The package is eight layers, each importing only those before it: :mod:`cogrun.safety` (the
safety set and envelope), :mod:`cogrun.replay` (the cognitive sampler and the dual buffers),
:mod:`cogrun.modules` (the blended actor, the networks, the feedback Rational-Agents),
:mod:`cogrun.navigation` (the runtime map, the route planner, the CBF navigator),
:mod:`cogrun.envs` (the coordinator transform and the robots), :mod:`cogrun.runtime` (a robot's
life of trips), :mod:`cogrun.experiments` (the paper's experiments) and :mod:`cogrun.cli`. The
names a user starts from are here too, loaded on first use (``import cogrun`` stays light and
picks MuJoCo's headless platform before anything loads MuJoCo).

Examples:
    >>> import cogrun
    >>> cogrun.CognitiveSampler.__module__, cogrun.SafetyCoordinator.__module__
    ('cogrun.replay.sampler', 'cogrun.envs.transforms.coordinator')
"""

import os as _os
import sys as _sys


def _headless_rendering() -> None:
    """MuJoCo picks its OpenGL platform when it is imported: with no display and no
    ``MUJOCO_GL`` set, offscreen rendering (the depth camera, ``render()``) would fail with
    "an OpenGL platform library has not been loaded". Default to EGL there, before anything
    imports MuJoCo (a ``MUJOCO_GL`` set by the user always wins; macOS and Windows have their
    own)."""
    if "MUJOCO_GL" in _os.environ or not _sys.platform.startswith("linux"):
        return
    if _os.environ.get("DISPLAY") or _os.environ.get("WAYLAND_DISPLAY"):
        return
    if "mujoco" in _sys.modules:  # too late to choose: MuJoCo has chosen
        return
    _os.environ["MUJOCO_GL"] = "egl"


_headless_rendering()

__version__ = "0.1.0.dev0"

# the names a user starts from, by the subpackage that exports them
_EXPORTS = {
    "cogrun.safety": ("SafetySet", "safety_envelope"),
    "cogrun.replay": ("CognitiveSampler", "DualReplayBuffer"),
    "cogrun.modules": ("BlendedActor", "LQRPolicy", "PHYTeacher", "make_ddpg_actor_critic"),
    "cogrun.navigation": ("CBFNavigator", "RoutePlanner", "RuntimeMap"),
    "cogrun.envs": ("ForestNav", "SafeCartPole", "SafetyCoordinator", "SetTrigger",
                    "StallTrigger"),
    "cogrun.runtime": ("RunConfig", "RuntimeLife"),
}
_WHERE = {name: module for module, names in _EXPORTS.items() for name in names}
__all__ = ["__version__", *sorted(_WHERE)]


def __getattr__(name: str):
    """The exported names, imported from their subpackage on first use (PEP 562)."""
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module 'cogrun' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_WHERE})
