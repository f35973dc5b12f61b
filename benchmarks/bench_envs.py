"""Simulation speed of CogRun's MuJoCo envs as real-time factors (simulated seconds per wall
second), one core, learning-rate steps with the coordinator's fast loop inside.

ForestNav rows (issue 4 targets >= 20x for the vehicle): rangefinder perception, physics 400 Hz,
fast loop 200 Hz (the coordinator checks S and the low-level controller runs at every fast
step; the CBF navigator computes there while it has control), learning steps 20 Hz, driven by
a seeded random forward-biased learning policy, so the navigator takes over near trees. The
depth-camera row gives the extra cost per learning step of rendering the feature. The
navigator row times one CBFNavigator call (median, over the calls of a trip). Cart-pole rows:
bare, with the coordinator, and with the unknown unknowns on.

    python benchmarks/bench_envs.py
"""

from __future__ import annotations

import argparse
import logging
import statistics
import time

import numpy as np
import scipy.ndimage  # noqa: F401 - imported by the navigator's first plan: a one-time cost
import torch
from torchrl.envs import TransformedEnv

from cogrun.envs import SafetyCoordinator
from cogrun.envs.cartpole import SafeCartPole, Unknowns
from cogrun.envs.forest import ForestNav, Sensing

WARMUP = 20  # untimed steps before each row

parser = argparse.ArgumentParser(description="env speed benchmark")
parser.add_argument("--steps", type=int, default=600, help="learning-rate steps per row")
parser.add_argument("--pairs", type=int, default=5,
                    help="interleaved bare/coordinated runs for the issue-17 ratios")


def real_time_factor(env, frequency: float, steps: int, policy) -> tuple[float, float, float]:
    """``(real-time factor of the steps, share of fast steps the Rational-Agent acted in,
    mean wall seconds of a reset)``: resets (a new world for ForestNav) are timed apart, as an
    episode pays one of them."""
    td = env.reset()
    for _ in range(WARMUP):  # one-time costs (a compiled kernel's load) are not a step's
        td.set("action", policy())
        td = env.step(td)["next"]
    td = env.reset()
    rational, stepping, resets, reset_time = 0.0, 0.0, 0, 0.0
    for _ in range(steps):
        td.set("action", policy())
        start = time.perf_counter()
        td = env.step(td)
        stepping += time.perf_counter() - start
        nxt = td["next"]
        if "rational_fraction" in nxt:
            rational += float(nxt["rational_fraction"])
        if bool(nxt["done"]):
            start = time.perf_counter()
            td = env.reset()
            reset_time += time.perf_counter() - start
            resets += 1
        else:
            td = nxt
    return steps / frequency / stepping, rational / steps, reset_time / max(resets, 1)


def forward_policy(dim: int, seed: int = 0):
    """A seeded random learning policy that mostly drives forward (twist) or accelerates
    forward (acceleration): it meets trees, so the coordinator has work to do."""
    rng = np.random.default_rng(seed)
    low = np.array([0.3, -0.3, -0.5] if dim == 3 else [0.0, -1.0, -0.5, -1.0, -1.0, -1.0])
    high = np.array([1.0, 0.3, 0.5] if dim == 3 else [2.0, 1.0, 0.5, 1.0, 1.0, 1.0])
    return lambda: torch.as_tensor(rng.uniform(low, high), dtype=torch.float32)


def forest(robot: str, coordinator: bool = True, **kwargs):
    base = ForestNav(robot=robot, seed=0, **kwargs)
    if not coordinator:
        return base, base
    env = TransformedEnv(base, SafetyCoordinator(base.rational_agent(), base.safety_set,
                                                 activation_weight=base.activation_weight))
    return env, base


def cartpole(coordinated: bool, **kwargs):
    """``(env, base)``: SafeCartPole from the unsafe initial conditions (``kwargs``: its
    unknown unknowns), with the coordinator on its switching set, or bare."""
    base = SafeCartPole(seed=0, reset_mode="unsafe", **kwargs)
    if not coordinated:
        return base, base
    return TransformedEnv(base, SafetyCoordinator(base.rational_agent(),
                                                  base.switching_set())), base


def navigator_call_us(steps: int) -> float:
    """Median wall time of one CBFNavigator call while it drives a stones world alone."""
    base = ForestNav(robot="vehicle", seed=0)
    navigator = base.rational_agent()
    times = []

    def timed(safety_state, state, action):
        t = time.perf_counter()
        out = navigator.control(state)
        times.append(time.perf_counter() - t)
        return out

    base.set_supervisor(timed)
    td = base.reset()
    for _ in range(steps):
        td.set("action", torch.zeros(3))
        td = base.step(td)["next"]
    return statistics.median(times) * 1e6


def main(argv=None) -> dict[str, float]:
    args = parser.parse_args(argv)
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    rows: dict[str, float] = {}
    notes: dict[str, str] = {}
    forest_rows = [
        ("forest vehicle bare", "vehicle", False, {}),
        ("forest vehicle + coordinator", "vehicle", True, {}),
        ("forest quadruped + coordinator", "quadruped", True, {}),
        ("forest vehicle + coordinator, acceleration", "vehicle", True,
         {"action_mode": "acceleration"}),
        ("forest vehicle + coordinator, depth camera", "vehicle", True,
         {"sensing": Sensing(perception="depth")}),
    ]
    for name, robot, coordinated, kwargs in forest_rows:
        env, base = forest(robot, coordinated, **kwargs)
        policy = forward_policy(base.action_spec.shape[-1])
        rtf, share, reset = real_time_factor(env, base.frequency, args.steps, policy)
        rows[name] = rtf
        notes[name] = (f"(20 Hz learning, 200 Hz fast loop; rational {100 * share:.0f}% of "
                       f"fast steps{f'; reset {1e3 * reset:.0f} ms' if reset else ''})")
        env.close(raise_if_closed=False)
    dt = 1000.0 / 20.0  # ms of simulated time per learning step
    depth_extra = dt / rows["forest vehicle + coordinator, depth camera"] - dt / rows[
        "forest vehicle + coordinator"]
    rows["depth camera extra ms per step"] = depth_extra
    notes["depth camera extra ms per step"] = "(render + encoder, vs the rangefinder row)"
    rows["CBF navigator call us"] = navigator_call_us(max(args.steps // 2, 10))
    notes["CBF navigator call us"] = "(median, one call: prune + closed-form QP + twist)"
    bare, _ = cartpole(False)
    zero = lambda: torch.zeros(1)  # noqa: E731 - the teacher or the passive cart does the work
    rows["cartpole bare"], _, _ = real_time_factor(bare, bare.frequency, args.steps, zero)
    notes["cartpole bare"] = "(30 Hz learning, 300 Hz fast loop)"
    for name, kwargs in (("cartpole + coordinator", {}),
                         ("cartpole + coordinator, unknown unknowns",
                          {"unknowns": Unknowns(friction_shift=(10.0, 40.0),
                                                actuator_noise=1.0, disturbance=5.0)})):
        env, base = cartpole(True, **kwargs)
        rows[name], share, _ = real_time_factor(env, base.frequency, args.steps, zero)
        notes[name] = f"(30 Hz learning, 300 Hz fast loop; rational {100 * share:.0f}% of steps)"
    # issue 17: the coordinated env against the bare one, in interleaved pairs (the machine's
    # speed drifts by tens of percent within a minute): the median of the pairs' ratios
    pairs = [("forest vehicle + coordinator / bare", 0.8, "8.0x against 14.6x",
              lambda coordinated: forest("vehicle", coordinated), lambda: forward_policy(3)),
             ("cartpole + coordinator / bare", 0.6, "8.4x against 33x", cartpole, lambda: zero)]
    for key, target, before, make, policy in pairs:
        (bare_env, bare_base), (env, base) = make(False), make(True)
        ratios = []
        for _ in range(args.pairs):
            bare_rtf, _, _ = real_time_factor(bare_env, bare_base.frequency, args.steps, policy())
            rtf, _, _ = real_time_factor(env, base.frequency, args.steps, policy())
            ratios.append(rtf / bare_rtf)
        rows[key] = statistics.median(ratios)
        notes[key] = (f"(target >= {target}; median of {args.pairs} interleaved pairs, "
                      f"{min(ratios):.2f} to {max(ratios):.2f}; before {before})")
    torch.set_num_threads(threads)
    for name, value in rows.items():
        unit = "x real time" if not name.endswith(("ms per step", "call us", "/ bare")) else ""
        print(f"{name:45s} {value:8.2f}{' ' + unit if unit else ''} {notes[name]}")
    return rows


if __name__ == "__main__":
    main()
