"""The env contract: what the ``SafetyCoordinator``, the Rational-Agent and the runtime rely on
in a robot env, declared once. ``ForestNav`` and ``SafeCartPole`` keep it; a robot env that
talks to real hardware keeps the same one.

Three parts, each a :class:`typing.Protocol` (structural: an env keeps it by having the
members, it need not inherit anything):

* :class:`FastLoop`, the supervisor hook. The env runs its control loop at ``fast_hz``,
  ``substeps`` fast steps to one env (learning) step, and calls the function handed to
  :meth:`FastLoop.set_supervisor` at every fast step with one robot's float64 numpy vectors,
  ``fn(safety_state, state, learning_action) -> applied_action``; it applies what comes back.
  A simulated env makes its ``substeps`` calls inside ``step()``; an env whose fast loop is a
  thread driven by the wall clock makes them from that thread, at ``fast_hz``, and returns
  from ``step()`` when the learning period has passed. Either way every call of one env step
  falls between the env receiving the step's action and its returning the step's tensordict
  (the coordinator counts that step's decisions in that window), and ``substeps`` is what a
  step holds when the clock keeps its rate. A wall-clock env says so with ``wall_clock = True``
  and differs in two ways: time does not stop between steps, so a decision made while the
  next action is computed (with the last one held) counts in the next step, the coordinator
  taking each step's decisions under the env's ``decision_lock``; and while its data is stale
  it may hold the robot with its ``emergency_action`` without asking the supervisor (a step
  with no call at all counts as one held that way).
* :class:`SafeEnv`, the safety layer the env offers: ``safety_set`` (S of eqs. 1–2: leaving
  it hands control to the Rational-Agent), :meth:`SafeEnv.blending_envelope` (the P of η,
  eqs. 13–14), :meth:`SafeEnv.rational_agent` (the verified controller, a
  :class:`RationalAgent`), ``emergency_action`` (applied when the Rational-Agent fails) and
  ``activation_weight`` (ξ₄ of eq. 18).
* :class:`Perceiving`, the perception protocol of a navigating robot: ``obstacles()`` (the
  points seen, ``[N, 2]``, odometry frame), ``goal()`` (odometry frame), ``runtime_map`` (the
  robot's :class:`~cogrun.navigation.RuntimeMap`, or ``None``) and ``goal_distance(state)``
  (the progress a :class:`~cogrun.envs.StallTrigger` watches).

:func:`missing` and :func:`check_robot_env` say, by name, what an env lacks; :func:`sub_steps`
is how the coordinator tells an env that keeps :class:`FastLoop` from one that does not (a
batched env, which forwards attributes to its workers, does not: it is looked for on the class).

Examples:
    >>> from cogrun.envs import SafeCartPole
    >>> env = SafeCartPole(seed=0)
    >>> isinstance(env, SafeEnv), isinstance(env, FastLoop), sub_steps(env)
    (True, True, True)
    >>> check_robot_env(env)   # nothing is missing
    >>> for protocol, names in missing(object()).items():
    ...     print(protocol, names)  # doctest: +ELLIPSIS
    SafeEnv ['safety_set', 'emergency_action', 'activation_weight', 'blending_envelope', ...]
    FastLoop ['substeps', 'fast_hz', 'set_supervisor']
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

import numpy as np
import torch

from cogrun.safety import SafetyEnvelope, SafetySet

__all__ = ["FastLoop", "Perceiving", "RationalAgent", "SafeEnv", "Supervisor",
           "check_robot_env", "missing", "sub_steps"]

Supervisor = Callable[[np.ndarray, np.ndarray, np.ndarray], Any]
"""``fn(safety_state, state, learning_action) -> applied_action``: one robot's float64 numpy
vectors in; a numpy array (or a tensor) out."""


@runtime_checkable
class RationalAgent(Protocol):
    """A non-learning controller the coordinator can hand control to: a TensorDict module
    reading a state key and writing an action key, with ``control(state)`` for one call
    without a tensordict (:class:`~cogrun.modules.StatePolicy` is one). ``activate(state,
    mask=None)`` and ``deactivate(mask=None)``, where present, are called on the hand-over's
    rising edge and at a reset; ``numpy_control = True`` says ``control`` takes numpy."""

    def control(self, state: Any) -> Any: ...

    def __call__(self, tensordict: Any) -> Any: ...


@runtime_checkable
class FastLoop(Protocol):
    """The supervisor hook: ``substeps`` fast steps at ``fast_hz`` to an env step, the
    supervisor called at each (module docstring)."""

    substeps: int
    fast_hz: float

    def set_supervisor(self, fn: Supervisor | None) -> None: ...


@runtime_checkable
class SafeEnv(Protocol):
    """The safety layer an env offers its coordinator (module docstring)."""

    safety_set: SafetySet
    emergency_action: torch.Tensor
    activation_weight: float

    def blending_envelope(self) -> SafetyEnvelope: ...

    def rational_agent(self) -> RationalAgent: ...


@runtime_checkable
class Perceiving(Protocol):
    """What a navigating Rational-Agent reads of its robot (module docstring)."""

    runtime_map: Any

    def obstacles(self) -> np.ndarray: ...

    def goal(self) -> np.ndarray: ...

    def goal_distance(self, state: Any) -> Any: ...


def _members(protocol: type) -> list[str]:
    names = [*getattr(protocol, "__annotations__", {})]
    names += [n for n, v in vars(protocol).items() if callable(v) and not n.startswith("_")]
    return list(dict.fromkeys(names))


def missing(env: Any) -> dict[str, list[str]]:
    """The members of :class:`SafeEnv` and :class:`FastLoop` that ``env`` lacks, by protocol
    (only the protocols it falls short of)."""
    out = {p.__name__: [n for n in _members(p) if not hasattr(env, n)]
           for p in (SafeEnv, FastLoop)}
    return {name: names for name, names in out.items() if names}


def check_robot_env(env: Any) -> None:
    """Raises a ``TypeError`` naming every member of :class:`SafeEnv` and :class:`FastLoop`
    that ``env`` lacks; returns ``None`` when it keeps both."""
    parts = [f"{', '.join(m)} ({p})" for p, m in missing(env).items()]
    if parts:
        raise TypeError(f"{type(env).__name__} does not keep CogRun's env contract: it lacks "
                        f"{'; '.join(parts)}")


def sub_steps(env: Any) -> bool:
    """Whether ``env``'s class keeps :class:`FastLoop`, so a coordinator supervises its fast
    steps (looked for on the class: a batched env forwards unknown attributes to workers whose
    sub-steps no coordinator can aggregate per robot)."""
    return env is not None and hasattr(type(env), "set_supervisor")
