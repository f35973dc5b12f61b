"""Importing cogrun on a machine with no display picks MuJoCo's headless renderer itself."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

PROBE = ("import os, cogrun, mujoco; print(os.environ.get('MUJOCO_GL'))")


def _run(env: dict[str, str]) -> str:
    out = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the default is Linux's")
def test_no_display_and_no_mujoco_gl_defaults_to_egl_and_a_users_choice_stands():
    env = {k: v for k, v in os.environ.items()
           if k not in ("MUJOCO_GL", "DISPLAY", "WAYLAND_DISPLAY", "PYOPENGL_PLATFORM")}
    assert _run(env) == "egl"
    assert _run({**env, "MUJOCO_GL": "osmesa"}) == "osmesa"
    assert _run({**env, "DISPLAY": ":0"}) == "None"  # a display: MuJoCo's own default


def test_an_env_renders_offscreen_in_a_script_that_sets_nothing():
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "DISPLAY")}
    script = ("from cogrun.envs import ForestNav; e = ForestNav(robot='vehicle', seed=0, "
              "max_steps=2); e.reset(); print(e.render_depth().shape)")
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().endswith("(32, 96)")
