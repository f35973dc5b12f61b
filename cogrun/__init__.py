"""CogRun: cognitive runtime learning for safe robots, as TorchRL components."""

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
